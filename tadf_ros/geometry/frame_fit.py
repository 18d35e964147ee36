"""The live estimator: each frame's deformation fitted to that frame's own observations.

The displacement of the reference points is a smooth field: translations of a control grid of
nodes over the reference image, interpolated bilinearly to each point (an embedded deformation
grid whose nodes carry translations only; their rotation is what neighbouring translations
differ by). Each frame the nodes are solved for by iteratively reweighted least squares:

- the track: the point, moved, projects onto its tracked pixel (image residual, px; Cauchy);
- the depth: its depth is frame t's depth at the tracked pixel, or where the last solution
  puts it for a point without a track (metres; Cauchy; its scale widened by the depth's
  stated error where the depth states one, as stereo does);
- smoothness: neighbouring nodes move alike (a membrane that loosens where two nodes bend
  apart, so that tissue a grasp tents steeply is not flattened);
- a temporal prior: the nodes stay near the previous frame's solution (warm start too).

A point without an observation (no depth at its tracked pixel, its track lost, under an
instrument) is moved by its nodes, which its neighbours' observations place; an observation
that disagrees with its neighbours' (their mean residual) loses its weight, while many that
agree keep theirs even where the fit still lags. Reference points without measured depth start
on a surface: the model's where one is given, else the grid fitted to the reference depth.

After each frame a well-observed point's depth at its tracked pixel, taken back through the
frame's displacement, is averaged robustly into its canonical depth (``fusion_frames``), a
depth that states a larger error weighing less: whole millimetres, stereo blobs and noise
average out, and a point the reference depth missed gets its depth from the frames that see it
(from its completed surface, which counts as one frame; the published ``canonical`` positions
hold that surface as one frame against a measured point's fused depth too). Each point's ``sigma``
(geometry/fit_sigma.py), its expected 3D position error (m), comes from the residuals around
it, the curvature of its nodes and what it lacks; tissue hidden near an instrument's tip, which its
jaws may be pulling where no frame shows it, gets a sigma of millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.control_grid import BandedNormal, ControlGrid
from tadf_ros.geometry.direct import depth_at
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.fit_sigma import fit_sigma
from tadf_ros.geometry.instrument_tips import instrument_tips
from tadf_ros.geometry.pinhole import backproject, nearest_pixel, project
from tadf_ros.geometry.stereo import stated_error_at


@dataclass(frozen=True)
class FitResult:
    delta: np.ndarray  # (N, 3) metres, NaN only for points that are not tissue
    sigma: np.ndarray  # (N,) metres, NaN where delta is
    observed: np.ndarray  # (N,) bool: the point's own track was used


# the surface completed through the measured reference points counts as this many frames'
# measurements: in the canonical depth of a point the reference did not measure (a first
# measurement that its depth states as poor, a stereo mismatch metres away, then moves it
# little) and in the published canonical position of one it measured
SURFACE_PRIOR_FRAMES = 1.0


def _cauchy(residual: np.ndarray) -> np.ndarray:
    """IRLS weight of a residual in units of its scale."""
    return 1.0 / (1.0 + residual**2)


class FrameFitter:
    """The fit of one reference: built when the reference starts, then one ``fit`` per frame
    (warm-started from the last)."""

    def __init__(
        self,
        uv: np.ndarray,
        x_ref: np.ndarray,
        excluded_points: np.ndarray,
        intrinsics: CameraIntrinsics,
        config: FitConfig | None = None,
        reference_depth_error_m: np.ndarray | None = None,
    ) -> None:
        """``x_ref`` (N, 3) NaN where the reference has no depth; ``excluded_points`` (N,) the
        points on an excluded pixel of the reference frame (never estimated);
        ``reference_depth_error_m`` (H, W) the reference depth's stated error, where it states
        one (stereo): a measured reference depth counts as much as a fused frame of its
        quality."""
        self.config = config = config or FitConfig()
        self.uv = np.asarray(uv, np.float64)
        self.intrinsics = intrinsics
        self.excluded_points = np.asarray(excluded_points, bool)
        # no finer than every other point column: a node without points of its own would be
        # held by the priors alone
        columns = min(config.node_columns, max(2, len(np.unique(self.uv[:, 0])) // 2 + 1))
        self.grid = ControlGrid(
            intrinsics.width, intrinsics.height, (intrinsics.width - 1) / (columns - 1)
        )
        self.basis = self.grid.basis(self.uv)
        self.basis_t = self.basis.T.tocsr()  # B^T, built once: a frame applies it ~10 times
        self.measured_reference = np.isfinite(x_ref).all(axis=1)
        # how many frames' measurements each canonical depth holds (the reference frame's: 1,
        # or its quality where its depth states an error)
        self.fused_frames = self.measured_reference.astype(np.float64)
        if reference_depth_error_m is not None:
            stated = stated_error_at(reference_depth_error_m, self.uv)
            self.fused_frames *= (config.depth_m / np.hypot(config.depth_m, stated)) ** 2
        self.x_ref = self._complete_reference(np.asarray(x_ref, np.float64))
        self._canonical: tuple[np.ndarray, np.ndarray] | None = None  # (its x_ref, it)
        self.nodes = np.zeros((self.grid.size, 3))
        self._banded = BandedNormal(self.grid, self.uv)

    def _complete_reference(self, x_ref: np.ndarray) -> np.ndarray:
        """x_ref with the tissue points without depth on the grid's fit of the reference
        depth (a smooth surface through the measured points, each weighed by its quality:
        stereo's poor matches at the edge of the strip the right camera does not see would
        bend the surface continued into that strip)."""
        known, config = self.measured_reference & ~self.excluded_points, self.config
        self._surface_depth = np.full(len(self.uv), np.nan)
        self.surface_spread = np.zeros(len(self.uv))
        if not known.any():
            return x_ref
        depth = x_ref[known, 2]
        offset = float(np.median(depth))
        plate, levelled = self.grid.smooth_fields(
            self.basis[known],
            depth - offset,
            self.fused_frames[known],
            config.depth_m,
            config.smoothness_m,
        )
        self._surface_depth = self.basis @ plate + offset
        # how far that surface is from one that levels off beyond the measured points: large
        # where it continues a slope far into a strip without depth
        self.surface_spread = np.abs(self.basis @ (plate - levelled))
        missing = ~self.measured_reference & ~self.excluded_points
        filled = x_ref.copy()
        filled[missing] = backproject(
            self.uv[missing], self._surface_depth[missing], self.intrinsics
        )
        return filled

    @property
    def canonical(self) -> np.ndarray:
        """(N, 3) the canonical positions as published (``_held_canonical``), computed once
        for each x_ref."""
        if self._canonical is None or self._canonical[0] is not self.x_ref:
            self._canonical = (self.x_ref, self._held_canonical())
        return self._canonical[1]

    def _held_canonical(self) -> np.ndarray:
        """(N, 3) the canonical positions as published: x_ref, the depth of each point the
        reference measured held against the completed surface as SURFACE_PRIOR_FRAMES frames
        (a point stereo measures poorly, at the edge of the strip the right camera does not
        see, leans on its neighbours' surface; one measured well over many frames keeps its
        own). The fit itself works from x_ref (the measurements' mean): fitting from this
        one, its displacement would carry the surface into the measurements."""
        blend = self.measured_reference & ~self.excluded_points
        if self.config.fusion_frames == 0 or not blend.any():
            return self.x_ref.copy()
        held = self.fused_frames[blend]
        depth = (
            held * self.x_ref[blend, 2] + SURFACE_PRIOR_FRAMES * self._surface_depth[blend]
        ) / (held + SURFACE_PRIOR_FRAMES)
        canonical = self.x_ref.copy()
        canonical[blend] = backproject(self.uv[blend], depth, self.intrinsics)
        return canonical

    def use_surface(self, x_ref: np.ndarray) -> None:
        """Take reference positions from elsewhere (the model's surface) for the points
        without measured depth where ``x_ref`` has them."""
        take = ~self.measured_reference & ~self.excluded_points & np.isfinite(x_ref).all(axis=1)
        self.x_ref = self.x_ref.copy()  # a new array: estimates already returned keep theirs
        self.x_ref[take] = x_ref[take]

    def fit(
        self,
        tracks_px: np.ndarray,
        depth_m: np.ndarray,
        excluded: np.ndarray | None = None,
        depth_error_m: np.ndarray | None = None,
    ) -> FitResult:
        """Frame t's estimate from P̂_t at the points' reference pixels (N, 2, NaN unknown), depth
        (H, W, NaN invalid), excluded pixels (H, W) bool and the depth's stated error (H, W,
        m; stereo's), which widens each depth sample's scale beyond depth_m."""
        config, intrinsics = self.config, self.intrinsics
        tissue = ~self.excluded_points
        moved = self.uv + tracks_px
        tracked = tissue & np.isfinite(moved).all(axis=1)
        inside = (
            (moved[:, 0] >= 0)
            & (moved[:, 0] <= intrinsics.width - 1)
            & (moved[:, 1] >= 0)
            & (moved[:, 1] <= intrinsics.height - 1)
        )
        tracked &= inside
        if excluded is not None and excluded.any():
            column, row = nearest_pixel(
                np.where(tracked[:, None], moved, 0.0), intrinsics.width, intrinsics.height
            )
            tracked &= ~excluded[row, column]
            depth_m = np.where(excluded, np.nan, depth_m)
        # a point without a track is still seen by the depth where it is predicted to be
        # (its position in the last frame's solution): tissue beside an instrument, whose key
        # points the instrument hides, keeps its depth
        untracked = tissue & ~tracked
        depth_pixel = moved.copy()
        if untracked.any():
            depth_pixel[untracked] = project(
                self.x_ref[untracked] + (self.basis @ self.nodes)[untracked], intrinsics
            )
        sampled = tissue & np.isfinite(depth_pixel).all(axis=1)
        sampled &= (
            (depth_pixel[:, 0] >= 0)
            & (depth_pixel[:, 0] <= intrinsics.width - 1)
            & (depth_pixel[:, 1] >= 0)
            & (depth_pixel[:, 1] <= intrinsics.height - 1)
        )
        observed_depth = np.full(len(self.uv), np.nan)
        if sampled.any():
            observed_depth[sampled] = depth_at(
                depth_m, depth_pixel[sampled], radius_px=config.depth_radius_px
            )
        has_depth = sampled & np.isfinite(observed_depth)
        depth_scale = np.full(len(self.uv), config.depth_m)
        if depth_error_m is not None and has_depth.any():
            stated = stated_error_at(depth_error_m, depth_pixel[has_depth])
            depth_scale[has_depth] = np.hypot(config.depth_m, stated)
        a = np.where(tracked, (moved[:, 0] - intrinsics.cx) / intrinsics.fx, 0.0)
        b = np.where(tracked, (moved[:, 1] - intrinsics.cy) / intrinsics.fy, 0.0)
        x_ref = np.where(tissue[:, None], self.x_ref, 0.0)
        basis, basis_t = self.basis, self.basis_t
        previous = self.nodes
        nodes = previous.copy()
        observed = np.nan_to_num(observed_depth)
        # the residuals at g = 0: ru ∝ x - a z, rv ∝ y - b z, rz = z - depth
        cu = x_ref[:, 0] - a * x_ref[:, 2]
        cv = x_ref[:, 1] - b * x_ref[:, 2]
        cz = np.where(has_depth, x_ref[:, 2] - observed, 0.0)
        track_weight, depth_weight = tracked.astype(np.float64), has_depth.astype(np.float64)
        low, high = self.grid.edges[:, 0], self.grid.edges[:, 1]
        for _ in range(config.iterations):
            position = x_ref + basis @ nodes
            z = np.maximum(position[:, 2], 1e-4)
            # image residuals (px) of the linearised projection, and the depth residual (m)
            su, sv = intrinsics.fx / z, intrinsics.fy / z
            ru = su * (position[:, 0] - a * position[:, 2])
            rv = sv * (position[:, 1] - b * position[:, 2])
            rz = np.where(has_depth, position[:, 2] - observed, 0.0)
            # an observation is an outlier where it disagrees with its neighbours' (their
            # weighted mean residual), not where the fit lags behind all of them
            lu, lv = self.local_mean(ru, track_weight), self.local_mean(rv, track_weight)
            lz = self.local_mean(rz, depth_weight)
            track_weight = tracked * _cauchy(np.hypot(ru - lu, rv - lv) / config.track_px)
            track_weight *= _cauchy(np.hypot(ru, rv) / (config.consensus_share * config.track_px))
            depth_weight = has_depth * _cauchy((rz - lz) / depth_scale)
            depth_weight *= _cauchy(rz / (config.consensus_share * depth_scale))
            # a steep, real deformation (tissue tented by a grasp) loosens the membrane there
            bend = np.linalg.norm(nodes[low] - nodes[high], axis=1)
            edge_weights = _cauchy(bend / (config.bend_share * config.smoothness_m))
            wu = track_weight * su**2 / config.track_px**2
            wv = track_weight * sv**2 / config.track_px**2
            wz = depth_weight / depth_scale**2
            # over y = x_ref + B g: the per-point 3 x 3 normal blocks, and minus the
            # residuals at g = 0
            blocks = {
                (0, 0): wu,
                (1, 1): wv,
                (2, 0): -wu * a,
                (2, 1): -wv * b,
                (2, 2): wu * a * a + wv * b * b + wz,
            }
            rhs = np.stack(
                [
                    -(basis_t @ (wu * cu)),
                    -(basis_t @ (wv * cv)),
                    basis_t @ (wu * a * cu + wv * b * cv - wz * cz),
                ],
                1,
            )
            rhs += previous / config.temporal_m**2
            nodes = self._banded.solve(
                blocks, rhs, 1.0 / config.temporal_m**2, edge_weights / config.smoothness_m**2
            )
        self.nodes = nodes
        delta = basis @ nodes
        tips = instrument_tips(excluded) if excluded is not None and excluded.any() else None
        sigma = fit_sigma(self, x_ref + delta, moved, observed_depth, tracked, has_depth, tips)
        if config.fusion_frames > 0:
            well_observed = (track_weight > 0.5) & (depth_weight > 0.5)
            self._fuse(observed_depth, depth_scale, delta, well_observed & tissue)
        if depth_error_m is not None:
            # the fit follows a stereo depth's errors (coherent blobs): its residuals cannot
            # show them, the error the depth states at the point's pixel can
            pixels = project(self.x_ref + delta, intrinsics)
            sigma = np.hypot(sigma, stated_error_at(depth_error_m, pixels))
        delta[self.excluded_points] = np.nan
        sigma[self.excluded_points] = np.nan
        return FitResult(delta, sigma, tracked & (track_weight > 0.5))

    def _fuse(
        self, depth: np.ndarray, depth_scale: np.ndarray, delta: np.ndarray, use: np.ndarray
    ) -> None:
        """Each well-observed point's depth at its tracked pixel, taken back through this
        frame's displacement, is a measurement of its canonical depth (along its reference
        pixel's ray): averaged into it, robustly (a Cauchy weight on its difference from the
        canonical depth, scale consensus_share x depth_m) and by its quality ((depth_m / its
        scale)², below 1 where the depth states a larger error), up to fusion_frames frames;
        a point the reference did not measure starts from its completed surface, held as
        SURFACE_PRIOR_FRAMES frames."""
        if not use.any():
            return
        config = self.config
        measured = depth[use] - delta[use, 2]
        current = self.x_ref[use, 2]
        held = self.fused_frames[use]
        prior = np.where(self.measured_reference[use], held, np.maximum(held, SURFACE_PRIOR_FRAMES))
        weight = (
            np.where(
                prior > 0,
                _cauchy((measured - current) / (config.consensus_share * config.depth_m)),
                1.0,
            )
            * (config.depth_m / depth_scale[use]) ** 2
        )
        fused = (prior * current + weight * measured) / np.maximum(prior + weight, 1e-12)
        self.fused_frames[use] = np.minimum(held + weight, config.fusion_frames)
        x_ref = self.x_ref.copy()  # a new array: estimates already returned keep theirs
        x_ref[use] = backproject(self.uv[use], fused, self.intrinsics)
        self.x_ref = x_ref

    @property
    def surface_share(self) -> np.ndarray:
        """(N,) about how much of each canonical depth is the completed surface rather than
        measurements: 1 for a point no frame has measured, 0 for one the reference measured."""
        return np.where(
            self.measured_reference,
            0.0,
            SURFACE_PRIOR_FRAMES / (SURFACE_PRIOR_FRAMES + self.fused_frames),
        )

    def local_mean(self, residual: np.ndarray, weight: np.ndarray) -> np.ndarray:
        """Each point's weighted mean of the residuals of the points its nodes carry."""
        total = self.basis_t @ weight
        node_mean = (self.basis_t @ (weight * residual)) / np.maximum(total, 1e-12)
        return self.basis @ node_mean
