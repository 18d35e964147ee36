"""The non-learned `direct` method: tracked pixels back-projected with the depth of frame t."""

from __future__ import annotations

import cv2
import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.pinhole import backproject, nearest_pixel, sample_bilinear


def reference_points(uv: np.ndarray, reference_depth_m: np.ndarray,
                     intrinsics: CameraIntrinsics, speckle_fraction: float = 0.1) -> np.ndarray:
    """x_o of reference pixels: (N, 3) metres, NaN where the reference depth is invalid or a
    speckle (see direct_deformation)."""
    return backproject(uv, _depth_at(reference_depth_m, uv, speckle_fraction), intrinsics)


def _depth_at(depth_m: np.ndarray, uv: np.ndarray, speckle_fraction: float) -> np.ndarray:
    """Bilinear depth at ``uv``, NaN where it differs from its 5 x 5 neighbourhood's median by
    more than ``speckle_fraction`` of it (a stereo speckle would throw the point far)."""
    depth = sample_bilinear(depth_m, uv)
    local = sample_bilinear(_local_median(depth_m), uv)
    with np.errstate(invalid='ignore'):
        depth[~(np.abs(depth - local) <= speckle_fraction * local)] = np.nan
    return depth


def _local_median(depth_m: np.ndarray) -> np.ndarray:
    """5 x 5 median of the valid depths (NaN where fewer than half of them are valid)."""
    valid = np.isfinite(depth_m)
    filled = np.where(valid, depth_m, 0.0).astype(np.float32)
    median = cv2.medianBlur(filled, 5)
    share = cv2.blur(valid.astype(np.float32), (5, 5))
    return np.where((share >= 0.5) & (median > 0), median, np.nan)


def direct_deformation(uv: np.ndarray, x_reference: np.ndarray, displacement_px: np.ndarray,
                       depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                       excluded: np.ndarray | None = None,
                       speckle_fraction: float = 0.1) -> np.ndarray:
    """Δx (N, 3) metres: back-project uv + P̂_t(uv) with depth_t, minus x_reference.

    ``displacement_px`` is the dense field P̂_t (H, W, 2). NaN where any input is unknown, and
    where the tracked pixel falls on ``excluded`` pixels of frame t (the tool hides it: its
    depth is the tool's), and where the depth there differs from its neighbourhood's median by
    more than ``speckle_fraction``.
    """
    moved_uv = uv + sample_bilinear(displacement_px, uv)
    depth = depth_m
    if excluded is not None:
        depth = np.where(excluded, np.nan, depth_m)
    moved_depth = _depth_at(depth, moved_uv, speckle_fraction)
    if excluded is not None:
        height, width = excluded.shape
        column, row = nearest_pixel(moved_uv, width, height)
        moved_depth[excluded[row, column]] = np.nan
    return backproject(moved_uv, moved_depth, intrinsics) - x_reference
