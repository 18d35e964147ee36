import numpy as np
import pytest

from tadf_ros.data.phantom import render
from tadf_ros.data.phantom_scene import PhantomConfig, PhantomScene
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.geometry.stereo import (
    StereoConfig,
    stereo_depth,
    stereo_disparity,
)
from tadf_ros.tracking import GridSpec


def _phantom_stereo_depth():
    """(phantom config, its left view, the depth stereo finds from the pair)."""
    config = PhantomConfig(frames=3, width=320, height=256, seed=4)
    scene = PhantomScene(config)
    left, right = render(scene, 1), render(scene, 1, camera_x=config.baseline_m)
    matched = stereo_depth(left.rgb, right.rgb, config.intrinsics, config.baseline_m)
    return config, left, matched


def test_stereo_depth_matches_the_phantom_depth():
    _, left, matched = _phantom_stereo_depth()
    depth = matched.depth_m
    valid = np.isfinite(depth)
    assert valid.mean() > 0.7
    error = np.abs(depth - left.depth_m)[valid]
    assert np.median(error) < 0.001


def test_the_stated_stereo_depth_error_follows_the_phantoms():
    """sigma adds each stereo depth's stated error (its disparity's Lucas-Kanade standard
    error, scaled), the part of the depth's error the fit's residuals cannot show: of the
    order of the depth's own error, and larger where the depth is worse."""
    _, left, matched = _phantom_stereo_depth()
    assert np.isnan(matched.error_m[~np.isfinite(matched.depth_m)]).all()
    valid = np.isfinite(matched.depth_m) & ~left.tool_mask
    assert np.isfinite(matched.error_m[valid]).mean() > 0.99  # NaN: a window without texture
    valid &= np.isfinite(matched.error_m)
    error = np.abs(matched.depth_m - left.depth_m)[valid]
    stated = matched.error_m[valid]
    ratio = np.sqrt(np.mean(stated**2)) / np.sqrt(np.mean(error**2))
    assert 0.3 < ratio < 3, ratio
    order = np.argsort(stated)
    lowest, highest = order[: len(order) // 10], order[-len(order) // 10 :]
    worse = np.sqrt(np.mean(error[highest] ** 2)) / np.sqrt(np.mean(error[lowest] ** 2))
    assert worse > 2, worse


def test_refinement_brings_the_disparities_closer_to_sub_pixel_truth():
    """SGBM's disparities lean toward whole pixels; one refining step along the rows halves
    the median error, also with a brightness offset between the cameras."""
    config = PhantomConfig(frames=3, width=320, height=256, seed=4)
    scene = PhantomScene(config)
    left, right = render(scene, 1), render(scene, 1, camera_x=config.baseline_m)
    truth = config.intrinsics.fx * config.baseline_m / left.depth_m
    for offset in (0, 25):
        brighter = np.clip(right.rgb.astype(int) + offset, 0, 255).astype(np.uint8)
        errors = []
        for radius in (0, 7):
            stereo = StereoConfig(refine_radius_px=radius)
            disparity = stereo_disparity(left.rgb, brighter, 48, stereo)
            matched = np.isfinite(disparity) & ~left.tool_mask
            assert matched.mean() > 0.85
            errors.append(np.abs(disparity - truth)[matched])
        unrefined, refined = errors
        # median 0.112 -> 0.035 px (offset 25: 0.146 -> 0.089); > 1 px: 0.01 % (1.3 -> 0.9 %)
        assert np.median(refined) < 0.75 * np.median(unrefined), offset
        assert (refined > 1).mean() <= (unrefined > 1).mean() + 0.002, offset


def test_stereo_matches_the_left_border_as_far_as_the_right_camera_sees():
    config, left, matched = _phantom_stereo_depth()
    depth = matched.depth_m
    smallest = np.min(config.intrinsics.fx * config.baseline_m / left.depth_m)  # 16 px
    seen = depth[:, int(smallest) + 10 : 48]  # within the disparity range, seen by both cameras
    assert np.isfinite(seen).mean() > 0.9
    assert np.nanmedian(np.abs(seen - left.depth_m[:, int(smallest) + 10 : 48])) < 0.001
    assert np.isnan(depth[:, : int(smallest) - 2]).all()  # the right camera sees none of these


def test_stereo_needs_a_baseline_and_matching_sizes():
    image = np.zeros((32, 48, 3), np.uint8)
    intrinsics = PhantomConfig(width=48, height=32).intrinsics
    with pytest.raises(ValueError, match='baseline'):
        stereo_depth(image, image, intrinsics, 0.0)
    with pytest.raises(ValueError, match='right image'):
        stereo_depth(image, image[:16], intrinsics, 0.005)
    with pytest.raises(ValueError, match='multiple of 16'):
        stereo_disparity(image, image, 20)
    with pytest.raises(ValueError, match='min_depth_m'):
        StereoConfig(min_depth_m=0.0)
    with pytest.raises(ValueError, match='raise stereo.min_depth_m'):
        stereo_depth(image, image, intrinsics, 0.005, StereoConfig(min_depth_m=0.0001))


def test_the_disparity_range_follows_the_camera_and_the_nearest_tissue():
    """A real stereo endoscope sees tissue at 40-50 mm 70-90 px apart (the Hamlyn clip): the
    range comes from fx x baseline over stereo.min_depth_m, so the default matches it; a
    range it exceeds (64 disparities, the default before) matches the wrong texture."""
    config = PhantomConfig(
        frames=3, width=320, height=256, seed=5, distance_m=0.04, baseline_m=0.01
    )
    scene = PhantomScene(config)
    left, right = render(scene, 1), render(scene, 1, camera_x=config.baseline_m)
    tissue = ~left.tool_mask
    assert (config.intrinsics.fx * config.baseline_m / left.depth_m)[tissue].max() > 80
    errors = {}
    for nearest in (StereoConfig.min_depth_m, 0.045):
        stereo = StereoConfig(min_depth_m=nearest)
        depth = stereo_depth(
            left.rgb, right.rgb, config.intrinsics, config.baseline_m, stereo
        ).depth_m
        matched = np.isfinite(depth) & tissue
        errors[stereo.num_disparities(config.intrinsics, config.baseline_m)] = (
            matched.mean(),
            np.median(np.abs(depth - left.depth_m)[matched]),
        )
    assert set(errors) == {96, 64}
    assert errors[96][0] > 0.6 and errors[96][1] < 0.0005  # 0.74, 0.04 mm
    assert errors[64][1] > 0.01  # 133 mm


def test_offline_evaluation_can_take_its_depth_from_stereo(small_phantom):
    files = SequenceData.load(small_phantom, GridSpec(rows=8, cols=8))
    stereo = SequenceData.load(small_phantom, GridSpec(rows=8, cols=8), depth_source='stereo')
    assert (files.depth_source, stereo.depth_source) == ('files', 'stereo')
    for matched, measured in zip(stereo.frames, files.frames, strict=True):
        both = np.isfinite(matched.depth_m) & np.isfinite(measured.depth_m)
        assert both.mean() > 0.5
        ratio = np.median(matched.depth_m[both] / measured.depth_m[both])
        assert abs(ratio - 1) < 0.03  # the baseline and focal length of calibration.yaml
        assert np.isnan(matched.depth_m[matched.excluded]).all()
