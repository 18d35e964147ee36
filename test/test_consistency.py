import cv2
import numpy as np
import pytest

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.evaluation.consistency import (
    consistency_scores,
    independent_depth_scores,
    patches,
    textured_points,
)
from tadf_ros.geometry.pinhole import backproject, regular_query_grid

INTRINSICS = CameraIntrinsics.pinhole(160, 128, 200.0, 200.0, 79.5, 63.5)
DEPTH_M = 0.05


def _texture(shift_px: float) -> np.ndarray:
    noise = np.random.default_rng(0).uniform(0, 255, (128, 200)).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), 1.5)
    moved = cv2.warpAffine(
        noise, np.float32([[1, 0, shift_px], [0, 1, 0]]), (200, 128), flags=cv2.INTER_LINEAR
    )[:, :160]
    grey = np.clip((moved - moved.mean()) * 4 + 128, 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=-1)


def test_patches_sample_at_subpixel_centres_and_refuse_points_outside():
    image = np.tile(np.arange(20, dtype=np.float32), (10, 1))
    sampled = patches(image, np.array([[5.5, 4.0], [25.0, 4.0]]), size=3)
    np.testing.assert_allclose(sampled[0], np.tile([4.5, 5.5, 6.5], 3))
    assert np.isnan(sampled[1]).all()


def test_the_true_motion_is_consistent_and_zero_motion_is_not():
    shift = 4.0
    frames = [_texture(0.0), _texture(shift), _texture(2 * shift)]
    uv = regular_query_grid(160, 128, 8)
    uv = uv[(uv[:, 0] > 20) & (uv[:, 0] < 120)]
    x_ref = backproject(uv, np.full(len(uv), DEPTH_M), INTRINSICS)
    true = np.zeros((3, len(uv), 3))
    true[1, :, 0] = shift * DEPTH_M / INTRINSICS.fx
    true[2, :, 0] = 2 * shift * DEPTH_M / INTRINSICS.fx
    depths = [np.full((128, 160), DEPTH_M, np.float32)] * 3
    scored = textured_points(frames[0], uv, np.zeros((128, 160), bool))
    assert scored.mean() > 0.9
    scores = consistency_scores(frames[0], frames, depths, uv, x_ref, true, INTRINSICS, scored)
    assert scores.photometric_error < 0.05 and scores.good_share > 0.95
    assert scores.zero_motion_error > 0.5 and scores.coverage == 1.0
    assert scores.depth_error_median_mm == pytest.approx(0.0, abs=1e-6)
    half = true.copy()
    half[:, ::2] = np.nan
    partial = consistency_scores(frames[0], frames, depths, uv, x_ref, half, INTRINSICS, scored)
    assert partial.coverage == pytest.approx(0.5, abs=0.02)
    assert partial.photometric_error_estimated < 0.05
    assert partial.photometric_error == pytest.approx(0.5, abs=0.05)


def test_the_depth_change_is_scored_against_the_other_source_not_the_absolute_depth():
    uv = regular_query_grid(160, 128, 16)
    # the other source sees the surface 2 mm deeper everywhere (a bias of its own) and it
    # comes 1 mm closer in frame 1, 3 mm in frame 2
    other = [
        np.full((128, 160), DEPTH_M + 0.002, np.float32) - change for change in (0.0, 0.001, 0.003)
    ]
    x_ref = backproject(uv, np.full(len(uv), DEPTH_M), INTRINSICS)
    true = np.zeros((3, len(uv), 3))
    true[1, :, 2], true[2, :, 2] = -0.001, -0.003
    scored = np.ones(len(uv), bool)
    exact = independent_depth_scores(uv, x_ref, true, INTRINSICS, other, scored, 'stereo')
    assert exact.depth_change_error_median_mm < 1e-3 and exact.samples == 2 * len(uv)
    off = true.copy()
    off[2, :, 2] += 0.0005
    off[1, : len(uv) // 2] = np.nan  # not estimated: not scored
    worse = independent_depth_scores(uv, x_ref, off, INTRINSICS, other, scored, 'stereo')
    assert worse.samples == 2 * len(uv) - len(uv) // 2
    assert worse.depth_change_error_p90_mm == pytest.approx(0.5, abs=1e-3)
    other[2][:, :80] = np.nan  # where the other source has no depth: not scored
    holes = independent_depth_scores(uv, x_ref, true, INTRINSICS, other, scored, 'stereo')
    assert holes.samples < exact.samples and holes.source == 'stereo'
