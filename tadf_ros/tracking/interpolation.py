"""Grid tracks -> dense displacement fields, and filling of invisible key points.

Densification follows TADF: the Hg x Wg grid of displacements is sampled bilinearly on a
normalised [-1, 1] grid (corners of the key-point grid at -1 and 1, as grid_sample with
align_corners=True), with the same sampling grid for every frame. Pixels in the margin outside
the key-point grid (|x| > 1) are extrapolated linearly from the border cells, so that an affine
motion is reproduced exactly everywhere.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tadf_ros.geometry.pinhole import bilinear_from

# the dense field is interpolated from the visible key points alone (their weights
# renormalised), and unknown where their interpolation weight is under this
MIN_SEEN_WEIGHT = 0.5


def interpolation_weights(
    positions: np.ndarray, samples: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation on a uniform sample axis: each position's lower sample (int) and
    the weight of the one after it (outside the axis, below 0 or above 1: extrapolated)."""
    count = len(samples)
    normalised = 2 * (positions - samples[0]) / (samples[-1] - samples[0]) - 1
    index = (normalised + 1) / 2 * (count - 1)
    low = np.clip(np.floor(index), 0, count - 2).astype(int)
    return low, index - low


def interpolation_matrix(low: np.ndarray, weight: np.ndarray, samples: int) -> np.ndarray:
    """(len(low), samples) the matrix of ``interpolation_weights``' interpolation."""
    matrix = np.zeros((len(low), samples))
    rows = np.arange(len(low))
    matrix[rows, low] = 1 - weight
    matrix[rows, low + 1] += weight
    return matrix


class Densifier:
    """Bilinear upsampling of (rows, cols, C) grid values to (H, W, C) for fixed grid axes."""

    def __init__(self, grid_u: np.ndarray, grid_v: np.ndarray, width: int, height: int) -> None:
        # per pixel column (row): its lower grid column (row) and the next one's weight, for
        # the pixels one at a time; as matrices, for whole planes
        self.low_u, weight_u = interpolation_weights(np.arange(width, dtype=np.float64), grid_u)
        self.low_v, weight_v = interpolation_weights(np.arange(height, dtype=np.float64), grid_v)
        self.weight_u, self.weight_v = weight_u.astype(np.float32), weight_v.astype(np.float32)
        along_u = interpolation_matrix(self.low_u, weight_u, len(grid_u))
        self.along_u_t_f32 = np.ascontiguousarray(along_u.T, dtype=np.float32)
        self.along_v_f32 = interpolation_matrix(self.low_v, weight_v, len(grid_v)).astype(
            np.float32
        )

    def plane(self, grid_values: np.ndarray) -> np.ndarray:
        """(rows, cols) -> (H, W) float32."""
        return self.along_v_f32 @ np.asarray(grid_values, np.float32) @ self.along_u_t_f32

    def __call__(self, grid_values: np.ndarray) -> np.ndarray:
        grid_values = np.asarray(grid_values, dtype=np.float32)
        return np.stack([self.plane(grid_values[..., k]) for k in range(grid_values.shape[2])], -1)


def densify(
    grid_values: np.ndarray, grid_u: np.ndarray, grid_v: np.ndarray, width: int, height: int
) -> np.ndarray:
    """One-off form of Densifier: (rows, cols, C) -> (height, width, C) float32."""
    return Densifier(grid_u, grid_v, width, height)(grid_values)


def visible_field(
    densifier: Densifier, displacement: np.ndarray, visible: np.ndarray
) -> np.ndarray:
    """(H, W, 2) float32: the displacement (rows, cols, 2) of the key points ``visible``
    (rows, cols) interpolated (a hidden key point's value is a guess, not an observation), NaN
    where less than MIN_SEEN_WEIGHT of a pixel's interpolation weight is on visible ones."""
    return GridTrackField(densifier, displacement, visible).dense


@dataclass(frozen=True)
class GridTrackField:
    """The TrackField of a key-point grid's displacement as ``visible_field`` interpolates it,
    at only the pixels asked for."""

    densifier: Densifier
    displacement: np.ndarray  # (rows, cols, 2) px
    visible: np.ndarray  # (rows, cols) bool

    def at(self, uv: np.ndarray) -> np.ndarray:
        shape = len(self.densifier.low_v), len(self.densifier.low_u)
        return bilinear_from(self._pixels, shape, uv)

    def on_lattice(self, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
        along_v = self.densifier.along_v_f32[rows]
        along_u_t = self.densifier.along_u_t_f32[:, columns]
        return self._interpolated(lambda grid: along_v @ grid @ along_u_t)

    @functools.cached_property
    def dense(self) -> np.ndarray:
        return self._interpolated(self.densifier.plane)

    def _pixels(self, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """(N, 2) float32 at the whole pixels (rows, columns)."""
        densifier = self.densifier
        low_v, weight_v = densifier.low_v[rows], densifier.weight_v[rows]
        low_u, weight_u = densifier.low_u[columns], densifier.weight_u[columns]

        def plane(grid: np.ndarray) -> np.ndarray:
            top = grid[low_v, low_u] * (1 - weight_u) + grid[low_v, low_u + 1] * weight_u
            bottom = grid[low_v + 1, low_u] * (1 - weight_u) + grid[low_v + 1, low_u + 1] * weight_u
            return top * (1 - weight_v) + bottom * weight_v

        return self._interpolated(plane)

    def _interpolated(self, plane: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The visible key points' displacement through ``plane`` (float32 grid values (rows,
        cols) to the pixels'), NaN where less than MIN_SEEN_WEIGHT of a pixel's weight is on
        visible key points; the last axis: u, v."""
        displacement = np.asarray(self.displacement, np.float32)
        if self.visible.all():
            return np.stack([plane(displacement[..., k]) for k in range(2)], -1)
        weight = plane(self.visible.astype(np.float32))
        with np.errstate(divide='ignore'):
            scale = np.where(weight >= MIN_SEEN_WEIGHT, np.reciprocal(weight), np.float32(np.nan))
        # one contiguous plane per axis, stacked once (writing into a strided (H, W, 2) costs 2 x)
        return np.stack(
            [plane(np.where(self.visible, displacement[..., k], 0.0)) * scale for k in range(2)],
            -1,
        )


def keypoint_field(
    reference_points: np.ndarray,
    points: np.ndarray,
    visible: np.ndarray,
    width: int,
    height: int,
) -> GridTrackField:
    """The field of a key-point grid's tracks (the layout of tracking/keypoints: (N, 2)
    reference and current positions of a uniform grid, row-major, and (N,) visibility) as the
    tracker interpolates it, for an image of ``width`` x ``height``; ValueError where the
    reference points are no such grid."""
    reference_points = np.asarray(reference_points, np.float32)
    count = len(reference_points)
    if count < 4 or reference_points.shape != (count, 2):
        raise ValueError(f'{count} key points are no grid')
    cols = int(np.argmax(reference_points[:, 1] != reference_points[0, 1])) or count
    rows = count // cols
    if rows < 2 or cols < 2 or rows * cols != count:
        raise ValueError(f'{count} key points are no row-major uniform grid')
    grid = reference_points.reshape(rows, cols, 2)
    u_axis, v_axis = grid[0, :, 0].astype(np.float64), grid[:, 0, 1].astype(np.float64)
    if (
        not (grid[:, :, 0] == grid[:1, :, 0]).all()
        or not (grid[:, :, 1] == grid[:, :1, 1]).all()
        or not _uniform(u_axis)
        or not _uniform(v_axis)
    ):
        raise ValueError(f'{count} key points are no row-major uniform grid')
    densifier = _grid_densifier(u_axis.tobytes(), v_axis.tobytes(), width, height)
    displacement = (np.asarray(points, np.float32) - reference_points).reshape(rows, cols, 2)
    return GridTrackField(densifier, displacement, np.asarray(visible, bool).reshape(rows, cols))


@functools.lru_cache(maxsize=4)
def _grid_densifier(u_axis: bytes, v_axis: bytes, width: int, height: int) -> Densifier:
    """The Densifier of a key-point grid, kept: every frame of a reference has the same."""
    return Densifier(np.frombuffer(u_axis), np.frombuffer(v_axis), width, height)


def _uniform(axis: np.ndarray) -> bool:
    """Rising with one spacing (to float32 rounding): what Densifier's interpolation assumes."""
    steps = np.diff(axis)
    return bool((steps > 0).all() and np.allclose(steps, steps.mean(), rtol=0, atol=1e-3))


def fill_invisible(
    values: np.ndarray, visible: np.ndarray, sigma: float = 1.5
) -> tuple[np.ndarray, np.ndarray]:
    """Replace values of invisible grid cells by a Gaussian-weighted mean of visible neighbours.

    ``values`` (rows, cols, C), ``visible`` (rows, cols). Returns the filled values and the
    support (rows, cols) in [0, 1]: 1 for visible cells, less the farther the nearest visible
    neighbours are; 0 (and values 0) when no cell is visible.
    """
    values = np.asarray(values, dtype=np.float64)
    weight = visible.astype(np.float64)
    filled = values.copy()
    support = weight.copy()
    if not visible.any():
        return np.zeros_like(values), np.zeros(visible.shape)
    missing = ~visible
    current_sigma = sigma
    while missing.any():
        blurred_weight = ndimage.gaussian_filter(weight, current_sigma, mode='nearest')
        reachable = missing & (blurred_weight > 1e-6)
        for channel in range(values.shape[2]):
            blurred = ndimage.gaussian_filter(
                values[..., channel] * weight, current_sigma, mode='nearest'
            )
            filled[..., channel][reachable] = blurred[reachable] / blurred_weight[reachable]
        support[reachable] = np.clip(blurred_weight[reachable], 0, 1) * sigma / current_sigma
        missing &= ~reachable
        current_sigma *= 2
    return filled, support
