import cv2
import numpy as np
import pytest

from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import load_ground_truth
from tadf_ros.data.phantom import render, write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig, PhantomScene

EXACT = PhantomConfig(frames=10, width=160, height=128, seed=5, lighting=False)


@pytest.fixture(scope='module')
def exact_phantom(tmp_path_factory):
    root = write_phantom(tmp_path_factory.mktemp('exact') / 'seq', EXACT)
    return root, EndoNerfSequence(root), load_ground_truth(root)


def _sample(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    map_x, map_y = points[..., 0].astype(np.float32), points[..., 1].astype(np.float32)
    return cv2.remap(image.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)


def test_ground_truth_tracks_land_on_the_rendered_texture(exact_phantom):
    _, sequence, gt = exact_phantom
    reference = sequence.frame(0).rgb.astype(np.float32)
    for t in (4, 6, 9):
        image = sequence.frame(t).rgb
        visible = np.array(gt['visible'][t])
        visible[:3], visible[-3:], visible[:, :3], visible[:, -3:] = False, False, False, False
        at_track = _sample(image, np.asarray(gt['tracks'][t]))
        moved_error = np.abs(at_track - reference).mean(axis=2)[visible]
        standing_error = np.abs(image.astype(np.float32) - reference).mean(axis=2)[visible]
        assert np.median(moved_error) < 2.0
        assert np.median(moved_error) < 0.3 * np.median(standing_error)


def test_ground_truth_agrees_with_depth_and_intrinsics(exact_phantom):
    _, sequence, gt = exact_phantom
    k = sequence.intrinsics
    v, u = np.mgrid[0 : EXACT.height, 0 : EXACT.width]
    depth0 = sequence.frame(0).depth_m
    reference = np.stack([(u - k.cx) / k.fx * depth0, (v - k.cy) / k.fy * depth0, depth0], -1)
    for t in (5, 9):
        moved = reference + gt['deformation'][t]
        projected = np.stack(
            [
                k.fx * moved[..., 0] / moved[..., 2] + k.cx,
                k.fy * moved[..., 1] / moved[..., 2] + k.cy,
            ],
            -1,
        )
        visible = np.asarray(gt['visible'][t])
        # depth PNGs are rounded to 1 mm, which moves a back-projected point by < 0.01 px here
        assert np.abs(projected - gt['tracks'][t])[visible].max() < 0.05
        depth_t = _sample(sequence.frame(t).depth_m, np.asarray(gt['tracks'][t]))
        inner = visible & (u > 2) & (u < EXACT.width - 3) & (v > 2) & (v < EXACT.height - 3)
        assert np.median(np.abs(depth_t - moved[..., 2])[inner]) < 0.0007


def test_the_tool_grasps_and_pulls_tissue_by_several_millimetres(exact_phantom):
    _, sequence, gt = exact_phantom
    masks = np.array([sequence.frame(t).excluded.mean() for t in range(len(sequence))])
    assert masks[0] == 0 and masks.max() > 0.01
    magnitude = np.linalg.norm(gt['deformation'][6], axis=-1)
    assert 0.003 < np.nanmax(magnitude) < 0.012
    assert not np.asarray(gt['visible'][6]).all()
    depth = sequence.frame(0).depth_m
    assert np.nanmin(depth) > 0.04 and np.nanmax(depth) < 0.12


def test_same_seed_same_scene_other_seed_other_scene():
    config = PhantomConfig(frames=3, width=48, height=40, seed=1)
    first, again = render(PhantomScene(config), 2), render(PhantomScene(config), 2)
    other = render(PhantomScene(PhantomConfig(frames=3, width=48, height=40, seed=2)), 2)
    np.testing.assert_array_equal(first.rgb, again.rgb)
    assert np.abs(first.rgb.astype(int) - other.rgb).mean() > 5


def test_noise_highlights_and_texture_poor_options_change_the_output():
    base = PhantomConfig(frames=2, width=64, height=48, seed=1)
    plain = render(PhantomScene(base), 1)
    shiny = render(
        PhantomScene(PhantomConfig(frames=2, width=64, height=48, seed=1, highlights=True)), 1
    )
    poor = render(
        PhantomScene(PhantomConfig(frames=2, width=64, height=48, seed=1, texture_poor=True)), 1
    )
    assert (shiny.rgb.astype(int) - plain.rgb >= 0).all()
    assert not np.array_equal(poor.rgb, plain.rgb)


def test_bad_configurations_are_rejected():
    with pytest.raises(ValueError, match='2 frames'):
        PhantomConfig(frames=1)
    with pytest.raises(ValueError, match='32 x 32'):
        PhantomConfig(width=16)
    with pytest.raises(ValueError, match='tool_entry'):
        PhantomConfig(tool_entry='above')
    with pytest.raises(ValueError, match='pull_radius_m'):
        PhantomConfig(pull_radius_m=0.0)


@pytest.mark.parametrize('entry', ['left', 'bottom-right', 'top'])
def test_the_tool_comes_in_over_the_side_or_corner_it_is_given(entry):
    config = PhantomConfig(frames=20, width=96, height=80, tool_entry=entry, grasp_at=(0.0, 0.0))
    scene = PhantomScene(config)
    tool = render(scene, scene.grasp_frame).tool_mask
    borders = {
        'left': tool[:, 0].any(),
        'right': tool[:, -1].any(),
        'top': tool[0].any(),
        'bottom': tool[-1].any(),
    }
    wanted = set(entry.split('-'))
    opposite = {'left': 'right', 'right': 'left', 'top': 'bottom', 'bottom': 'top'}
    touched = {side for side, hit in borders.items() if hit}
    assert touched & wanted and not touched & {opposite[side] for side in wanted}, touched
    middle = (config.height // 2, config.width // 2)
    assert tool[middle[0] - 3 : middle[0] + 4, middle[1] - 3 : middle[1] + 4].any()  # the grasp


def test_a_narrow_steep_pull_renders_and_its_ground_truth_reaches_the_pull():
    config = PhantomConfig(
        frames=10, width=96, height=80, pull_m=0.007, pull_radius_m=0.002, grasp_at=(-0.2, 0.1)
    )
    scene = PhantomScene(config)
    a, b = scene.grasp
    assert np.linalg.norm(scene.displacement(a, b, scene.pulled_frame)) > 0.0065
    render(scene, scene.pulled_frame)  # the ray solve converges on the tent
