"""Depth at a pixel from its neighbourhood: the robust mean of the valid depths around it.

Depth in whole millimetres (16UC1, the EndoNeRF and SCARED files) comes in terraces of 1 mm and
stereo depth is noisy; a single pixel's value carries that error into a point, a mean over the
neighbourhood does not. Depths far from the neighbourhood's median (the other side of an
occlusion edge, a stereo speckle) are left out of the mean.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

MAX_DEPTH_RADIUS_PX = 16  # the largest radius a node or tadf-eval accepts
CENTRE_RADIUS_PX = 2  # the robust mean keeps the depths near the median of this square
# the nodes' and tadf-eval's radius for direct and the reference points (docs/RESULTS.md,
# "Which depth radius": better against ground truth on both phantoms and the SCARED frame)
DEFAULT_DEPTH_RADIUS_PX = 4
MAX_DEVIATION = 0.05  # the robust mean's: depths this share off the centre median left out


def nan_median(values: np.ndarray, axis: int) -> np.ndarray:
    """Median along ``axis`` ignoring NaN (NaN where all are), that axis removed: np.nanmedian's
    result, several times faster for short axes and without its warning for all-NaN slices."""
    ordered = np.sort(values, axis=axis)  # NaN last
    count = np.isfinite(ordered).sum(axis=axis, keepdims=True)
    low = np.take_along_axis(ordered, np.maximum(count - 1, 0) // 2, axis=axis)
    high = np.take_along_axis(ordered, count // 2 - (count == 0), axis=axis)
    return np.squeeze(np.where(count > 0, 0.5 * (low + high), np.nan), axis=axis)


def _windows(
    depth_m: np.ndarray,
    rows: np.ndarray,
    columns: np.ndarray,
    radius_px: int,
    replicate_border: bool = False,
) -> np.ndarray:
    """(pixels, (2 r + 1)²) the depths of each pixel's square of radius ``radius_px``; outside
    the image NaN, or the nearest border pixel's with ``replicate_border`` (read at clipped
    indices)."""
    rows, columns = np.asarray(rows).reshape(-1), np.asarray(columns).reshape(-1)
    if replicate_border:
        height, width = depth_m.shape
        offsets = np.arange(-radius_px, radius_px + 1)
        near_rows = np.clip(rows[:, None, None] + offsets[:, None], 0, height - 1)
        near_columns = np.clip(columns[:, None, None] + offsets, 0, width - 1)
        return depth_m.ravel().take(near_rows * width + near_columns).reshape(len(rows), -1)
    side = 2 * radius_px + 1
    padded = np.pad(depth_m, radius_px, constant_values=np.nan)
    return sliding_window_view(padded, (side, side))[rows, columns].reshape(-1, side**2)


def local_median(
    depth_m: np.ndarray, rows: np.ndarray, columns: np.ndarray, radius_px: int = CENTRE_RADIUS_PX
) -> np.ndarray:
    """Per pixel (rows, columns: int arrays of one shape) the median of the valid depths within
    ``radius_px`` (a square, the image's border pixels repeated beyond it), NaN where fewer
    than half of them are valid."""
    values = _windows(depth_m, rows, columns, radius_px, replicate_border=True)
    return _median_of_enough(values).reshape(np.shape(rows))


def _median_of_enough(values: np.ndarray) -> np.ndarray:
    """(pixels,) the median of each row's valid values, NaN where fewer than half are valid."""
    enough = 2 * np.isfinite(values).sum(axis=-1) >= values.shape[1]
    return np.where(enough, nan_median(values, axis=-1), np.nan)


def _centre(values: np.ndarray, radius_px: int, centre_px: int) -> np.ndarray:
    """(pixels, (2 c + 1)²) the centre squares of radius ``centre_px`` of ``_windows``'s."""
    side = 2 * radius_px + 1
    inner = values.reshape(-1, side, side)[
        :,
        radius_px - centre_px : radius_px + centre_px + 1,
        radius_px - centre_px : radius_px + centre_px + 1,
    ]
    return inner.reshape(len(values), -1)


def _robust_mean(
    depth_m: np.ndarray,
    rows: np.ndarray,
    columns: np.ndarray,
    values: np.ndarray,
    centre_median: np.ndarray,
    max_deviation: float,
) -> np.ndarray:
    median = np.asarray(centre_median).reshape(-1, 1)
    near = np.abs(values - median) <= max_deviation * median  # False for NaN
    mean = values.sum(axis=-1, where=near) / np.maximum(near.sum(axis=-1), 1)
    own = depth_m[rows, columns].reshape(-1)
    return np.where(np.isfinite(own), mean, np.nan).reshape(np.shape(rows))


def robust_local_depth(
    depth_m: np.ndarray,
    rows: np.ndarray,
    columns: np.ndarray,
    radius_px: int,
    max_deviation: float = MAX_DEVIATION,
) -> np.ndarray:
    """Per pixel (rows, columns: int arrays of one shape) the mean of the valid depths within
    ``radius_px`` (a square) that lie within ``max_deviation`` of the median of the smaller
    square within ``CENTRE_RADIUS_PX`` (the whole square's median would sort (2 r + 1)² values
    per pixel); NaN where the pixel's own depth is NaN."""
    values = _windows(depth_m, rows, columns, radius_px)
    centre = nan_median(_centre(values, radius_px, min(radius_px, CENTRE_RADIUS_PX)), axis=-1)
    return _robust_mean(depth_m, rows, columns, values, centre, max_deviation)


def median_and_robust_depth(
    depth_m: np.ndarray, rows: np.ndarray, columns: np.ndarray, radius_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """``local_median`` and, centred on it, ``robust_local_depth`` (``radius_px`` at least
    ``CENTRE_RADIUS_PX``) of the same pixels from one gather of their squares."""
    values = _windows(depth_m, rows, columns, radius_px)
    inner = _centre(values, radius_px, CENTRE_RADIUS_PX)
    height, width = depth_m.shape
    flat_rows, flat_columns = np.asarray(rows).reshape(-1), np.asarray(columns).reshape(-1)
    border = (np.minimum(flat_rows, height - 1 - flat_rows) < CENTRE_RADIUS_PX) | (
        np.minimum(flat_columns, width - 1 - flat_columns) < CENTRE_RADIUS_PX
    )
    if border.any():  # local_median repeats the image's border pixels beyond it
        inner = inner.copy()
        inner[border] = _windows(
            depth_m,
            flat_rows[border],
            flat_columns[border],
            CENTRE_RADIUS_PX,
            replicate_border=True,
        )
    local = _median_of_enough(inner)
    smoothed = _robust_mean(depth_m, rows, columns, values, local, MAX_DEVIATION)
    return local.reshape(np.shape(rows)), smoothed
