"""The non-learned `direct` method: tracked pixels back-projected with the depth of frame t."""

from __future__ import annotations

import numpy as np

from msg_adapters.camera_info import CameraIntrinsics
from tadf_ros.geometry import backproject, sample_bilinear


def reference_points(uv: np.ndarray, reference_depth_m: np.ndarray,
                     intrinsics: CameraIntrinsics) -> np.ndarray:
    """x_o of reference pixels: (N, 3) metres, NaN where the reference depth is invalid."""
    return backproject(uv, sample_bilinear(reference_depth_m, uv), intrinsics)


def direct_deformation(uv: np.ndarray, x_reference: np.ndarray, displacement_px: np.ndarray,
                       depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Δx (N, 3) metres: back-project uv + P̂_t(uv) with depth_t, minus x_reference.

    ``displacement_px`` is the dense field P̂_t (H, W, 2); NaN where any input is unknown.
    """
    moved_uv = uv + sample_bilinear(displacement_px, uv)
    moved = backproject(moved_uv, sample_bilinear(depth_m, moved_uv), intrinsics)
    return moved - x_reference
