"""Depth from a rectified stereo pair by OpenCV semi-global matching."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import ConfigError, InputError

# the expected error of a matched disparity (px), what a stereo depth's error follows:
# calibrated in sigma on `bench/bench_fit.py --family 1`'s stereo phantom (docs/RESULTS.md)
DISPARITY_ERROR_PX = 0.12


def stereo_depth_error_m(
    depth_m: np.ndarray, left: CameraIntrinsics, baseline_m: float
) -> np.ndarray:
    """The expected error (m) of stereo depths ``depth_m``: z² dd / (fx b) for a disparity
    error dd of DISPARITY_ERROR_PX."""
    return DISPARITY_ERROR_PX * np.square(depth_m) / (left.fx * baseline_m)


@dataclass(frozen=True)
class StereoConfig:
    num_disparities: int = 64  # multiple of 16
    block_size: int = 5
    uniqueness_ratio: int = 10

    def __post_init__(self) -> None:
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ConfigError(
                f'num_disparities must be a positive multiple of 16, got {self.num_disparities}'
            )
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ConfigError(f'block_size must be odd, got {self.block_size}')


def stereo_depth(
    left_rgb: np.ndarray,
    right_rgb: np.ndarray,
    left: CameraIntrinsics,
    baseline_m: float,
    config: StereoConfig | None = None,
) -> np.ndarray:
    """Depth (H, W) float32 metres of the left view, NaN where matching failed."""
    if baseline_m <= 0:
        raise InputError(
            'camera_info',
            f'stereo depth needs a positive baseline, got '
            f'{baseline_m} m (right camera_info p[3] = -fx * baseline)',
        )
    if left_rgb.shape != right_rgb.shape:
        raise InputError(
            'size_mismatch', f'left image is {left_rgb.shape}, right image {right_rgb.shape}'
        )
    disparity = stereo_disparity(left_rgb, right_rgb, config)
    depth = np.full(disparity.shape, np.nan, np.float32)
    valid = np.isfinite(disparity)
    depth[valid] = left.fx * baseline_m / disparity[valid]
    return depth


def stereo_disparity(
    left_rgb: np.ndarray, right_rgb: np.ndarray, config: StereoConfig | None = None
) -> np.ndarray:
    """Disparity (H, W) float32 pixels of the left view, NaN where matching failed.

    SGBM leaves the first ``num_disparities`` columns unmatched, although the right camera
    sees every left pixel whose disparity is smaller than its column. Both images are padded
    on the left by that many columns, so those pixels are matched too; a match that falls in
    the padding, or left of the frame's smallest disparities (its 5th percentile: what the
    right camera cannot see), is refused."""
    config = config or StereoConfig()
    channels, pad = 3, config.num_disparities
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=config.num_disparities,
        blockSize=config.block_size,
        P1=8 * channels * config.block_size**2,
        P2=32 * channels * config.block_size**2,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=100,
        speckleRange=2,
        disp12MaxDiff=1,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    left, right = (
        cv2.copyMakeBorder(image, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        for image in (left_rgb, right_rgb)
    )
    disparity = matcher.compute(left, right)[:, pad:].astype(np.float32) / 16.0
    column = np.arange(disparity.shape[1], dtype=np.float32)
    disparity = np.where((disparity > 0.5) & (disparity <= column), disparity, np.nan)
    found = np.isfinite(disparity)
    if found.any():
        disparity[:, : int(np.percentile(disparity[found], 5))] = np.nan
    return disparity.astype(np.float32)
