"""The non-learned `direct` method: tracked pixels back-projected with the depth of frame t."""

from __future__ import annotations

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.depth_smoothing import (
    CENTRE_RADIUS_PX,
    local_median,
    median_and_robust_depth,
    nan_median,
    robust_local_depth,
)
from tadf_ros.geometry.pinhole import backproject, nearest_pixel, sample_bilinear


def reference_points(
    uv: np.ndarray,
    reference_depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    speckle_fraction: float = 0.1,
    depth_radius_px: int = 0,
) -> np.ndarray:
    """x_o of reference pixels: (N, 3) metres, NaN where the reference depth is invalid or a
    speckle (see direct_deformation)."""
    return backproject(
        uv, depth_at(reference_depth_m, uv, speckle_fraction, depth_radius_px), intrinsics
    )


def depth_at(
    depth_m: np.ndarray, uv: np.ndarray, speckle_fraction: float = 0.1, radius_px: int = 0
) -> np.ndarray:
    """Bilinear depth at ``uv``, NaN where it differs from the median of the valid depths of
    its nearest pixel's 5 x 5 neighbourhood by more than ``speckle_fraction`` of it (a stereo
    speckle would throw the point far) or where fewer than half of those are valid; with
    ``radius_px``, where it is valid, the robust mean of the depths within that of its
    nearest pixel instead."""
    depth = sample_bilinear(depth_m, uv)
    column, row = nearest_pixel(uv, depth_m.shape[1], depth_m.shape[0])
    if radius_px >= CENTRE_RADIUS_PX:
        local, smoothed = median_and_robust_depth(depth_m, row, column, radius_px)
    else:
        local = local_median(depth_m, row, column)
        smoothed = robust_local_depth(depth_m, row, column, radius_px) if radius_px else depth
    with np.errstate(invalid='ignore'):
        depth[~(np.abs(depth - local) <= speckle_fraction * local)] = np.nan
    return np.where(np.isfinite(depth), smoothed, np.nan)


def direct_deformation(
    uv: np.ndarray,
    x_reference: np.ndarray,
    tracks_px: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    excluded: np.ndarray | None = None,
    speckle_fraction: float = 0.1,
    depth_radius_px: int = 0,
) -> np.ndarray:
    """Δx (N, 3) metres: back-project uv + P̂_t(uv) with depth_t, minus x_reference.

    ``tracks_px`` is P̂_t at ``uv`` (N, 2). NaN where any input is unknown, and
    where the tracked pixel falls on ``excluded`` pixels of frame t (the tool hides it: its
    depth is the tool's), and where the depth there differs from its neighbourhood's median by
    more than ``speckle_fraction``. With ``depth_radius_px`` the depth is the robust mean of
    the depths around the tracked pixel (see depth_smoothing), not its own.
    """
    moved_uv = uv + tracks_px
    depth = depth_m
    if excluded is not None:
        depth = np.where(excluded, np.nan, depth_m)
    moved_depth = depth_at(depth, moved_uv, speckle_fraction, depth_radius_px)
    if excluded is not None:
        height, width = excluded.shape
        column, row = nearest_pixel(moved_uv, width, height)
        moved_depth[excluded[row, column]] = np.nan
    return backproject(moved_uv, moved_depth, intrinsics) - x_reference


class NeighbourhoodCheck:
    """Refuses a point's Δx that differs from the median Δx of its ``neighbours`` nearest
    reference points by more than ``max_difference_m`` (0: off), or that fewer than
    ``min_known`` of them share. Tissue moves smoothly, so a point alone far from its
    neighbours was tracked or depth-sampled across an edge (onto the background, a highlight),
    and so was, on real stereo depth, most of a point without known neighbours."""

    def __init__(
        self, uv: np.ndarray, max_difference_m: float, neighbours: int = 8, min_known: int = 2
    ) -> None:
        self.max_difference_m = max_difference_m
        self.min_known = min_known
        self._around: np.ndarray | None = None
        if max_difference_m > 0 and len(uv) > neighbours:
            from scipy.spatial import cKDTree

            _, nearest = cKDTree(np.asarray(uv, np.float64)).query(uv, k=neighbours + 1)
            self._around = nearest[:, 1:]

    def __call__(self, delta: np.ndarray) -> np.ndarray:
        """``delta`` (N, 3) with the refused points set to NaN (a copy)."""
        if self._around is None:
            return delta
        around = delta[self._around]
        with np.errstate(invalid='ignore'):
            far = np.linalg.norm(delta - nan_median(around, axis=1), axis=1) > self.max_difference_m
        alone = np.isfinite(around).all(axis=2).sum(axis=1) < self.min_known
        checked = delta.copy()
        checked[far | alone] = np.nan
        return checked
