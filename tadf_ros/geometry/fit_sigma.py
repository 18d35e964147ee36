"""Each fitted point's sigma: its expected 3D position error (m), from the residuals of the
observations its nodes carry, the curvature of its nodes, what it lacks (a track, a depth, a
measured canonical depth) and whether it lies hidden near an instrument's tip."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.control_grid import ControlGrid
from tadf_ros.geometry.pinhole import project

# sigma's terms, calibrated on the sixteen 90-frame 320 x 256 phantoms of `bench/bench_fit.py
# --family 26` and `--family 27` (tenths of points by sigma whose measured RMSE is within
# 0.67-1.5 x their mean sigma: 147 of 160 there; the reporting families are others,
# docs/RESULTS.md)
SIGMA_LOCAL_SHARE = 0.09
SIGMA_FLOOR_M = 2.0e-5
SIGMA_UNTRACKED_M2 = 5e-10
SIGMA_NO_DEPTH_M2 = 2.8e-9
# a point whose canonical depth no frame has measured sits on the grid's surface through the
# measured ones, extrapolated (a stereo hole, the strip the right camera never sees); chosen
# on the four stereo members of `bench/bench_fit.py --family 17` and `--family 20`
SIGMA_UNMEASURED_M2 = 2e-7
# and the squared spread between that surface and one that levels off beyond the measured
# points (``surface_spread``): where the two disagree, neither is known (where the tissue curves
# into a corner that the strip reaches, both miss it by up to 1.8 x their spread:
# `bench/bench_fit.py` families 45-47, docs/RESULTS.md "Stereo disparities")
# share of the squared curvature at the point (its nodes' difference from their neighbours'
# mean): the smooth field follows a steep slope but rounds a sharp bend (tented tissue); and,
# where the point has no track of its own (under an instrument), of the squared slope (its
# nodes' largest difference from a neighbour), which the field there extrapolates (chosen on
# `--family 28`: positions > 1 mm off by > 3 sigma 15 -> 2 of 1869 sampled, tenths unchanged)
SIGMA_CURVATURE_SHARE = 0.5
SIGMA_SLOPE_SHARE_UNTRACKED = 0.03
# tissue that no observation reaches near an instrument's tip may be held by its jaws and
# pulled (no frame shows how far): up to this, from half a node step inside the unobserved
# region, falling off with the tissue's distance from the tip (a Gaussian of SIGMA_TIP_REACH_M:
# a pull spreads over millimetres of tissue, whatever the image's resolution); chosen on
# `bench/bench_fit.py --family 15` (positions more than 1 mm off by more than 3 sigma: 1166 ->
# 9 of 3157 outside its two stereo members), the reach on families 33 and 34
SIGMA_AT_TIP_M = 2.5e-3
SIGMA_TIP_REACH_M = 0.010


class FittedGrid(Protocol):
    """What sigma reads of a frame's fit (geometry/frame_fit.py's FrameFitter)."""

    intrinsics: CameraIntrinsics
    grid: ControlGrid
    basis: scipy.sparse.csr_matrix  # (N, nodes) the points' interpolation weights
    basis_t: scipy.sparse.csr_matrix
    nodes: np.ndarray  # (nodes, 3) the frame's solution
    surface_spread: np.ndarray  # (N,) m, between the completed surface and a levelled one

    @property
    def surface_share(self) -> np.ndarray:
        """(N,) how much of each canonical depth is the completed surface."""

    def local_mean(self, residual: np.ndarray, weight: np.ndarray) -> np.ndarray: ...


def fit_sigma(
    fit: FittedGrid,
    position: np.ndarray,
    moved: np.ndarray,
    observed_depth: np.ndarray,
    tracked: np.ndarray,
    has_depth: np.ndarray,
    tips: np.ndarray | None,
) -> np.ndarray:
    """Expected 3D error per point (m): shares of the mean squared residual of the
    observed points its nodes carry and of the squared curvature of its nodes (and slope,
    without a track), a floor, a term for each of a track, a depth and a measured canonical
    depth it lacks, and one for unobserved tissue near an instrument's tip (``tips`` (K, 2)
    px)."""
    intrinsics = fit.intrinsics
    z = np.maximum(position[:, 2], 1e-4)
    projected = project(np.column_stack([position[:, :2], z]), intrinsics)
    lateral = np.where(tracked, np.linalg.norm(projected - moved, axis=1) * z / intrinsics.fx, 0.0)
    along = np.where(has_depth, np.abs(position[:, 2] - np.nan_to_num(observed_depth)), 0.0)
    observed = (tracked & has_depth).astype(np.float64)
    nodes, basis = fit.nodes, fit.basis
    node_curvature = np.linalg.norm(nodes - fit.grid.neighbour_mean @ nodes, axis=1)
    low, high = fit.grid.edges[:, 0], fit.grid.edges[:, 1]
    edge_slope = np.linalg.norm(nodes[low] - nodes[high], axis=1)
    node_slope = np.zeros(fit.grid.size)
    np.maximum.at(node_slope, low, edge_slope)
    np.maximum.at(node_slope, high, edge_slope)
    variance = (
        SIGMA_LOCAL_SHARE * fit.local_mean(lateral**2 + along**2, observed)
        + SIGMA_FLOOR_M**2
        + SIGMA_UNTRACKED_M2 * ~tracked
        + SIGMA_NO_DEPTH_M2 * ~has_depth
        + (SIGMA_UNMEASURED_M2 + fit.surface_spread**2) * fit.surface_share
        + SIGMA_CURVATURE_SHARE * (basis @ node_curvature) ** 2
        + SIGMA_SLOPE_SHARE_UNTRACKED * ~tracked * (basis @ node_slope) ** 2
    )
    if tips is not None and len(tips):
        variance += _at_tip(fit, projected, z, observed, tips) ** 2
    return np.sqrt(variance)


def _at_tip(
    fit: FittedGrid, pixels: np.ndarray, depth: np.ndarray, observed: np.ndarray, tips: np.ndarray
) -> np.ndarray:
    """Per point at ``pixels`` and ``depth`` (m): SIGMA_AT_TIP_M where its nodes are half a
    step or more inside the region of nodes most of whose points are not observed, less
    nearer the observed tissue and away from the tips; 0 where it is observed."""
    basis_t = fit.basis_t
    seen = basis_t @ observed > 0.5 * (basis_t @ np.ones(len(observed)))
    steps = fit.basis @ _steps_from_observed(fit, seen)
    from_tip_px = np.min(np.linalg.norm(pixels[:, None] - tips[None], axis=2), axis=1)
    from_tip = from_tip_px * depth / fit.intrinsics.fx
    falloff = np.exp(-0.5 * (from_tip / SIGMA_TIP_REACH_M) ** 2)
    return SIGMA_AT_TIP_M * np.minimum(2.0 * steps, 1.0) * falloff


def _steps_from_observed(fit: FittedGrid, seen: np.ndarray) -> np.ndarray:
    """Per node: how many grid edges from the nearest node ``seen`` (0 without any)."""
    steps = np.where(seen, 0.0, np.inf)
    if not seen.any():
        return np.zeros(len(seen))
    sources = np.concatenate([fit.grid.edges[:, 0], fit.grid.edges[:, 1]])
    targets = np.concatenate([fit.grid.edges[:, 1], fit.grid.edges[:, 0]])
    level = 0.0
    while True:
        frontier = np.isfinite(steps[sources]) & np.isinf(steps[targets])
        if not frontier.any():
            break
        level += 1.0
        steps[targets[frontier]] = level
    return np.where(np.isfinite(steps), steps, 0.0)
