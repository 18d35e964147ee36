"""Quality without ground truth: does a reference point moved by the estimated Δx land, in
frame t, on the tissue it was on in the reference frame (patch correlation), and at the depth
that frame measures there?"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.pinhole import nearest_pixel, project

PATCH_PX = 11
GOOD_NCC = 0.8
# A reference patch whose grey-level standard deviation (0..1) is below this has too little
# texture for its correlation to say anything; such points are not scored.
MIN_TEXTURE_STD = 0.02


def grey(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def patches(image: np.ndarray, uv: np.ndarray, size: int = PATCH_PX) -> np.ndarray:
    """(N, size * size) bilinear patches of a grey image centred on ``uv`` (N, 2); rows of
    points outside the image are NaN (border pixels are replicated for patches that reach
    over the edge)."""
    offsets = np.arange(size, dtype=np.float32) - (size - 1) / 2
    du, dv = np.meshgrid(offsets, offsets)
    uv = np.asarray(uv, np.float32)
    map_u = (uv[:, :1] + du.reshape(1, -1)).astype(np.float32)
    map_v = (uv[:, 1:] + dv.reshape(1, -1)).astype(np.float32)
    sampled = cv2.remap(
        image,
        np.nan_to_num(map_u, nan=-1e4),
        np.nan_to_num(map_v, nan=-1e4),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    height, width = image.shape
    inside = (
        (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= width - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= height - 0.5)
    )
    sampled[~inside] = np.nan
    return sampled


def ncc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise normalised cross-correlation of (N, P) patches (NaN for flat or NaN rows)."""
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    denominator = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(denominator > 1e-12, (a * b).sum(axis=1) / denominator, np.nan)


def textured_points(
    reference_rgb: np.ndarray,
    uv: np.ndarray,
    excluded: np.ndarray,
    min_std: float = MIN_TEXTURE_STD,
) -> np.ndarray:
    """(N,) bool: reference points on tissue (not ``excluded``) with texture to correlate."""
    column, row = nearest_pixel(uv, excluded.shape[1], excluded.shape[0])
    return (np.nanstd(patches(grey(reference_rgb), uv), axis=1) >= min_std) & ~excluded[row, column]


@dataclass(frozen=True)
class ConsistencyScores:
    """Over the scored points of frames 1.. (a point not estimated counts as error 1)."""

    photometric_error: float  # mean of 1 - NCC
    photometric_error_estimated: float  # the same over estimated points only
    zero_motion_error: float  # mean 1 - NCC of every point left at its reference pixel
    zero_motion_error_estimated: float  # zero motion on the points this method estimated
    good_share: float  # share with NCC > GOOD_NCC
    coverage: float  # share estimated
    depth_error_median_mm: float  # |z - measured depth| where frame t has depth there
    points: int  # scored reference points

    def as_dict(self) -> dict:
        return asdict(self)


def consistency_scores(
    reference_rgb: np.ndarray,
    frames_rgb: list[np.ndarray],
    depths_m: Sequence[np.ndarray | None],
    uv: np.ndarray,
    x_ref: np.ndarray,
    delta: np.ndarray,
    intrinsics: CameraIntrinsics,
    scored: np.ndarray,
) -> ConsistencyScores:
    """Scores of ``delta`` (T, N, 3; frame 0 is the reference) for the ``scored`` (N,) points;
    ``frames_rgb`` and ``depths_m`` hold frames 0..T-1 (a depth may be None)."""
    if not scored.any() or len(frames_rgb) < 2:
        nan = float('nan')
        return ConsistencyScores(nan, nan, nan, nan, nan, nan, nan, int(scored.sum()))
    uv = np.asarray(uv, np.float32)[scored]
    x_ref = np.asarray(x_ref, np.float64)[scored]
    reference = patches(grey(reference_rgb), uv)
    errors, zero_errors, depth_errors = [], [], []
    for index in range(1, len(frames_rgb)):
        image = grey(frames_rgb[index])
        moved = x_ref + np.asarray(delta[index], np.float64)[scored]
        estimated = np.isfinite(moved).all(axis=1)
        now = project(np.where(estimated[:, None], moved, 1.0), intrinsics)
        error = 1.0 - ncc(reference, patches(image, now))
        error = np.where(np.isnan(error), 1.0, error)
        errors.append(np.where(estimated, error, np.nan))
        zero = 1.0 - ncc(reference, patches(image, uv))
        zero_errors.append(np.where(np.isnan(zero), 1.0, zero))
        depth = depths_m[index] if index < len(depths_m) else None
        if depth is not None:
            column, row = nearest_pixel(now, depth.shape[1], depth.shape[0])
            measured = np.where(estimated, depth[row, column], np.nan)
            depth_errors.append(np.abs(moved[:, 2] - measured)[np.isfinite(measured)])
    error, zero = np.stack(errors), np.stack(zero_errors)
    estimated = np.isfinite(error)
    depth_error = np.concatenate(depth_errors) if depth_errors else np.zeros(0)
    return ConsistencyScores(
        photometric_error=float(np.where(estimated, error, 1.0).mean()),
        photometric_error_estimated=float(error[estimated].mean())
        if estimated.any()
        else float('nan'),
        zero_motion_error=float(zero.mean()),
        zero_motion_error_estimated=float(zero[estimated].mean())
        if estimated.any()
        else float('nan'),
        good_share=float((estimated & (1.0 - np.nan_to_num(error, nan=1.0) > GOOD_NCC)).mean()),
        coverage=float(estimated.mean()),
        depth_error_median_mm=float(np.median(depth_error) * 1e3)
        if len(depth_error)
        else float('nan'),
        points=int(scored.sum()),
    )


@dataclass(frozen=True)
class IndependentDepthScores:
    """How the estimated depth change agrees with that of a depth source the estimate did not
    use (the other of `depth/` and stereo matching), where that source has depth."""

    source: str  # 'stereo' or 'files'
    depth_change_error_median_mm: float  # median |Δz - (z'_t(u_t) - z'_ref(u_ref))|
    depth_change_error_p90_mm: float
    samples: int  # (point, frame) pairs scored

    def as_dict(self) -> dict:
        return asdict(self)


def independent_depth_scores(
    uv: np.ndarray,
    x_ref: np.ndarray,
    delta: np.ndarray,
    intrinsics: CameraIntrinsics,
    depths_m: list[np.ndarray],
    scored: np.ndarray,
    source: str,
) -> IndependentDepthScores:
    """Δz of ``delta`` (T, N, 3) against an independent source's depth ``depths_m`` (frames
    0..T-1): at the reference pixel in frame 0, where x_ref + Δx_t projects in frame t.

    A method's absolute z carries one depth error either way (``direct``'s frame t measures
    it, a model's x_ref does); its displacement is what a better estimate improves, and an
    independent source's errors do not favour the method that read its own depth files."""
    column, row = nearest_pixel(
        np.asarray(uv, np.float64)[scored], intrinsics.width, intrinsics.height
    )
    reference_z = depths_m[0][row, column]
    x_ref = np.asarray(x_ref, np.float64)[scored]
    errors = []
    for index in range(1, len(delta)):
        change = np.asarray(delta[index], np.float64)[scored]
        moved = x_ref + change
        known = np.isfinite(moved).all(axis=1) & np.isfinite(reference_z)
        column, row = nearest_pixel(
            project(np.where(known[:, None], moved, 1.0), intrinsics),
            intrinsics.width,
            intrinsics.height,
        )
        other = depths_m[index][row, column] - reference_z
        known &= np.isfinite(other)
        errors.append(np.abs(change[known, 2] - other[known]))
    error = np.concatenate(errors) if errors else np.zeros(0)
    if not len(error):
        nan = float('nan')
        return IndependentDepthScores(source, nan, nan, 0)
    return IndependentDepthScores(
        source, float(np.median(error) * 1e3), float(np.percentile(error, 90) * 1e3), len(error)
    )
