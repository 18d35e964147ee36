"""The non-learned `direct` method: tracked pixels back-projected with the depth of frame t."""

from __future__ import annotations

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.pinhole import backproject, nearest_pixel, sample_bilinear


def reference_points(uv: np.ndarray, reference_depth_m: np.ndarray,
                     intrinsics: CameraIntrinsics) -> np.ndarray:
    """x_o of reference pixels: (N, 3) metres, NaN where the reference depth is invalid."""
    return backproject(uv, sample_bilinear(reference_depth_m, uv), intrinsics)


def direct_deformation(uv: np.ndarray, x_reference: np.ndarray, displacement_px: np.ndarray,
                       depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                       excluded: np.ndarray | None = None) -> np.ndarray:
    """Δx (N, 3) metres: back-project uv + P̂_t(uv) with depth_t, minus x_reference.

    ``displacement_px`` is the dense field P̂_t (H, W, 2). NaN where any input is unknown, and
    where the tracked pixel falls on ``excluded`` pixels of frame t (the tool hides it: its
    depth is the tool's).
    """
    moved_uv = uv + sample_bilinear(displacement_px, uv)
    depth = depth_m
    if excluded is not None:
        depth = np.where(excluded, np.nan, depth_m)
    moved_depth = sample_bilinear(depth, moved_uv)
    if excluded is not None:
        height, width = excluded.shape
        column, row = nearest_pixel(moved_uv, width, height)
        moved_depth[excluded[row, column]] = np.nan
    return backproject(moved_uv, moved_depth, intrinsics) - x_reference
