import numpy as np
import pytest

from tadf_ros.data.phantom import PhantomConfig, PhantomScene, render
from tadf_ros.evaluation.offline import SequenceData
from tadf_ros.geometry.stereo import (
    StereoConfig,
    stereo_depth,
    stereo_depth_error_m,
    stereo_disparity,
)
from tadf_ros.tracking import GridSpec


def _phantom_stereo_depth():
    """(phantom config, its left view, the depth stereo finds from the pair)."""
    config = PhantomConfig(frames=3, width=320, height=256, seed=4)
    scene = PhantomScene(config)
    left, right = render(scene, 1), render(scene, 1, camera_x=config.baseline_m)
    depth = stereo_depth(
        left.rgb, right.rgb, config.intrinsics, config.baseline_m, StereoConfig(num_disparities=48)
    )
    return config, left, depth


def test_stereo_depth_matches_the_phantom_depth():
    _, left, depth = _phantom_stereo_depth()
    valid = np.isfinite(depth)
    assert valid.mean() > 0.7
    error = np.abs(depth - left.depth_m)[valid]
    assert np.median(error) < 0.001


def test_the_stated_stereo_depth_error_is_a_part_of_the_phantoms():
    """sigma adds stereo_depth_error_m for stereo depth, the part of the depth's error the
    fit's residuals cannot show (calibrated on the positions of another family's phantoms):
    less than the depth's own error, not negligible beside it."""
    config, left, depth = _phantom_stereo_depth()
    valid = np.isfinite(depth)
    measured = np.sqrt(np.mean((depth - left.depth_m)[valid] ** 2))
    stated = np.sqrt(
        np.mean(
            stereo_depth_error_m(left.depth_m[valid], config.intrinsics, config.baseline_m) ** 2
        )
    )
    assert 0.15 < stated / measured < 1, (measured, stated)  # 0.32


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
            stereo = StereoConfig(num_disparities=48, refine_radius_px=radius)
            disparity = stereo_disparity(left.rgb, brighter, stereo)
            matched = np.isfinite(disparity) & ~left.tool_mask
            assert matched.mean() > 0.85
            errors.append(np.abs(disparity - truth)[matched])
        unrefined, refined = errors
        # median 0.112 -> 0.044 px (offset 25: 0.146 -> 0.091); > 1 px: 0.01 % (1.3 -> 0.9 %)
        assert np.median(refined) < 0.75 * np.median(unrefined), offset
        assert (refined > 1).mean() <= (unrefined > 1).mean() + 0.002, offset


def test_stereo_matches_the_left_border_as_far_as_the_right_camera_sees():
    config, left, depth = _phantom_stereo_depth()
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
        StereoConfig(num_disparities=20)


def test_offline_evaluation_can_take_its_depth_from_stereo(small_phantom):
    files = SequenceData.load(small_phantom, GridSpec(rows=8, cols=8))
    stereo = SequenceData.load(small_phantom, GridSpec(rows=8, cols=8), depth_source='stereo')
    assert (files.depth_source, stereo.depth_source) == ('files', 'stereo')
    for matched, measured in zip(stereo.frames, files.frames, strict=True):
        both = np.isfinite(matched.depth_m) & np.isfinite(measured.depth_m)
        assert both.mean() > 0.5
        ratio = np.median(matched.depth_m[both] / measured.depth_m[both])
        assert abs(ratio - 1) < 0.03  # the baseline and focal length of calibration.yaml
        assert np.isnan(matched.depth_m[matched.tool_mask]).all()
