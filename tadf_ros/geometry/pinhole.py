"""Pinhole geometry in the left camera optical frame (REP-103: z forward, x right, y down)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import ConfigError


def backproject(uv: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N, 2) pixels with (N,) depths -> (N, 3) points in metres (NaN where depth is NaN)."""
    uv = np.asarray(uv, dtype=np.float64)
    z = np.asarray(depth_m, dtype=np.float64)
    x = (uv[:, 0] - intrinsics.cx) / intrinsics.fx * z
    y = (uv[:, 1] - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=-1)


def project(points: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N, 3) points in metres -> (N, 2) pixels (NaN for points not in front of the camera)."""
    points = np.asarray(points, dtype=np.float64)
    z = np.where(points[:, 2] > 0, points[:, 2], np.nan)
    return np.stack(
        [
            points[:, 0] / z * intrinsics.fx + intrinsics.cx,
            points[:, 1] / z * intrinsics.fy + intrinsics.cy,
        ],
        axis=-1,
    )


def nearest_pixel(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(column, row) int arrays of the pixels nearest to ``uv`` (..., 2), clipped into the
    image; non-finite coordinates map to pixel 0."""
    uv = np.nan_to_num(np.asarray(uv, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    column = np.clip(np.rint(uv[..., 0]), 0, width - 1).astype(int)
    row = np.clip(np.rint(uv[..., 1]), 0, height - 1).astype(int)
    return column, row


def depth_to_points(
    depth_m: np.ndarray, intrinsics: CameraIntrinsics, stride: int = 1
) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) points (NaN where invalid); with ``stride``, only every
    ``stride``-th pixel of every ``stride``-th row, (ceil(H / stride), ceil(W / stride), 3)."""
    return sampled_depth_to_points(depth_m[::stride, ::stride], intrinsics, stride)


def sampled_depth_to_points(
    sampled_depth_m: np.ndarray, intrinsics: CameraIntrinsics, stride: int
) -> np.ndarray:
    """(rows, cols) depths of every ``stride``-th pixel of every ``stride``-th row ->
    (rows, cols, 3) points."""
    rows, cols = sampled_depth_m.shape
    v, u = np.mgrid[0:rows, 0:cols] * stride
    uv = np.stack([u.reshape(-1), v.reshape(-1)], axis=-1)
    return backproject(uv, sampled_depth_m.reshape(-1), intrinsics).reshape(rows, cols, 3)


def bilinear_corners(
    shape: tuple[int, int], uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where bilinear samples of an image of ``shape`` (H, W) at (N, 2) pixels read:
    (inside, u0, v0, fu, fv), the top-left neighbour (int) and the fractions toward the
    other three; the neighbours of a sample outside the image are pixel 0."""
    height, width = shape
    u, v = np.asarray(uv[:, 0], np.float64), np.asarray(uv[:, 1], np.float64)
    inside = (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1) & np.isfinite(u + v)
    u0 = np.clip(np.floor(np.where(inside, u, 0)), 0, max(width - 2, 0)).astype(int)
    v0 = np.clip(np.floor(np.where(inside, v, 0)), 0, max(height - 2, 0)).astype(int)
    return inside, u0, v0, np.where(inside, u, 0) - u0, np.where(inside, v, 0) - v0


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples (float64) of (H, W) or (H, W, C) at (N, 2) pixels, ignoring NaN
    neighbours.

    A sample is NaN when it falls outside the image or all four neighbours are NaN.
    """
    image = np.asarray(image)
    planar = image.ndim == 2
    values = image[..., None] if planar else image
    result = bilinear_from(lambda rows, columns: values[rows, columns], values.shape[:2], uv)
    return result[:, 0] if planar else result


def bilinear_from(
    read: Callable[[np.ndarray, np.ndarray], np.ndarray], shape: tuple[int, int], uv: np.ndarray
) -> np.ndarray:
    """``sample_bilinear`` (N, C) of an image of ``shape`` (H, W) whose pixels ``read(rows,
    columns)`` gives ((N, C)), reading only the pixels the samples need."""
    height, width = shape
    inside, u0, v0, fu, fv = bilinear_corners(shape, uv)
    if not (fu.any() or fv.any()):  # whole pixels: each sample is its pixel's value
        result = np.asarray(read(v0, u0), np.float64)
        result[~(inside[:, None] & np.isfinite(result))] = np.nan
        return result
    total = weight_sum = np.zeros((len(u0), 1))  # (N, C) once the first corner is added
    for du, dv, weight in (
        (0, 0, (1 - fu) * (1 - fv)),
        (1, 0, fu * (1 - fv)),
        (0, 1, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        sample = np.asarray(
            read(np.minimum(v0 + dv, height - 1), np.minimum(u0 + du, width - 1)), np.float64
        )
        valid = np.isfinite(sample)
        total = total + np.where(valid, sample, 0.0) * weight[:, None]
        weight_sum = weight_sum + valid * weight[:, None]
    result = np.where(weight_sum > 1e-9, total / np.maximum(weight_sum, 1e-12), np.nan)
    result[~inside] = np.nan
    return result


def regular_query_grid(width: int, height: int, stride_px: int) -> np.ndarray:
    """(N, 2) float32 reference pixels every ``stride_px``, centred in the image."""
    if stride_px < 1:
        raise ConfigError(f'stride must be at least 1 px, got {stride_px}')
    u = np.arange((width - 1) % stride_px // 2, width, stride_px)
    v = np.arange((height - 1) % stride_px // 2, height, stride_px)
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.reshape(-1), vv.reshape(-1)], axis=-1).astype(np.float32)
