"""Depth from a rectified stereo pair by OpenCV semi-global matching, refined to sub-pixel
disparities by one Lucas-Kanade step along the rows."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.described import described
from tadf_ros.errors import ConfigError, InputError
from tadf_ros.geometry.pinhole import nearest_pixel

# a matched disparity's stated error is this many times its Lucas-Kanade standard error
# (`disparity_error_px`, over a (2 STATED_ERROR_RADIUS_PX + 1)² window): what sigma adds for
# stereo depth, since the fit follows a stereo depth's coherent errors and the canonical
# positions keep them, so the residuals cannot show them; chosen on the stereo phantoms of
# `bench/bench_fit.py --family 15` (docs/RESULTS.md)
DISPARITY_ERROR_SCALE = 3.0
STATED_ERROR_RADIUS_PX = 7
# a point whose pixel has no matched depth is stated this percentile of the frame's errors
# (matching fails where it is hard; chosen with the scale)
UNMATCHED_ERROR_PERCENTILE = 90
# a refinement step longer than this (px) is outside the linearisation: the pixel keeps
# SGBM's disparity
REFINE_MAX_STEP_PX = 0.5
# the smoothing of the 3 x 3 Sobel gradient, along and across it: the refinement's residual is
# smoothed by it too, so that its step linearises the image whose gradient it takes (with the
# raw residual the step overshoots: docs/RESULTS.md, "Stereo disparities")
SOBEL_SMOOTHING = np.array([1, 2, 1], np.float32) / 4
# a window whose summed squared gradient (grey levels² / px²) is below this has no texture to
# refine or state a disparity by
TEXTURE_MIN = 1e-3
# SGBM's widest disparity range here (its cost and memory grow with it)
MAX_DISPARITIES = 512


@dataclass(frozen=True)
class StereoConfig:
    min_depth_m: float = described(
        0.03,
        'the nearest tissue the stereo matcher must find; its disparity '
        '(fx x baseline / depth) sets the SGBM disparity range (m)',
        0.005,
        1.0,
    )
    block_size: int = described(5, 'SGBM block size (odd)', 1, 31)
    uniqueness_ratio: int = 10
    refine_radius_px: int = described(
        7,
        "half-width of the window in which SGBM's disparities are refined to sub-pixel by one "
        'Lucas-Kanade step along the rows (px; 0: not refined)',
        0,
        31,
    )

    def __post_init__(self) -> None:
        if not self.min_depth_m > 0:
            raise ConfigError(f'min_depth_m must be positive, got {self.min_depth_m}')
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ConfigError(f'block_size must be odd, got {self.block_size}')
        if self.refine_radius_px < 0:
            raise ConfigError(f'refine_radius_px must be >= 0, got {self.refine_radius_px}')

    def num_disparities(self, left: CameraIntrinsics, baseline_m: float) -> int:
        """SGBM's disparity range for this camera pair: up to the disparity of min_depth_m,
        rounded up to a multiple of 16."""
        largest = left.fx * baseline_m / self.min_depth_m
        disparities = 16 * max(1, int(np.ceil(largest / 16)))
        if disparities > MAX_DISPARITIES:
            raise ConfigError(
                f'tissue at {self.min_depth_m} m is {largest:.0f} px of disparity away with '
                f'fx {left.fx:g} px and a {baseline_m} m baseline (at most {MAX_DISPARITIES}): '
                'raise stereo.min_depth_m'
            )
        return disparities


@dataclass(frozen=True)
class StereoDepth:
    depth_m: np.ndarray  # (H, W) float32 metres of the left view, NaN where matching failed
    # (H, W) float32 metres: each depth's stated error (DISPARITY_ERROR_SCALE x its disparity's
    # standard error, as depth), NaN where depth_m is and where its window has no texture
    error_m: np.ndarray


def stereo_depth(
    left_rgb: np.ndarray,
    right_rgb: np.ndarray,
    left: CameraIntrinsics,
    baseline_m: float,
    config: StereoConfig | None = None,
) -> StereoDepth:
    """The left view's depth matched from the pair, and its stated error."""
    if baseline_m <= 0:
        raise InputError(
            'camera_info',
            f'stereo depth needs a positive baseline, got '
            f'{baseline_m} m (right camera_info p[3] = -fx * baseline)',
        )
    if left_rgb.shape != right_rgb.shape:
        raise InputError(
            'size_mismatch', f'left image is {left_rgb.shape}, right image {right_rgb.shape}'
        )
    config = config or StereoConfig()
    disparity = stereo_disparity(
        left_rgb, right_rgb, config.num_disparities(left, baseline_m), config
    )
    depth = np.full(disparity.shape, np.nan, np.float32)
    valid = np.isfinite(disparity)
    depth[valid] = left.fx * baseline_m / disparity[valid]
    error_px = disparity_error_px(left_rgb, right_rgb, disparity, STATED_ERROR_RADIUS_PX)
    # dz = z² dd / (fx b)
    error = DISPARITY_ERROR_SCALE * error_px * np.square(depth) / (left.fx * baseline_m)
    return StereoDepth(depth, error.astype(np.float32))


def stated_error_at(error_m: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N,) the stated depth error (m) at each pixel (nearest; N x 2 px, NaN allowed); where it
    has none (no match there, or no pixel), UNMATCHED_ERROR_PERCENTILE of the frame's."""
    height, width = error_m.shape
    known = np.isfinite(error_m)
    fallback = (
        float(np.percentile(error_m[known], UNMATCHED_ERROR_PERCENTILE)) if known.any() else 0.0
    )
    inside = np.isfinite(pixels).all(axis=1)
    column, row = nearest_pixel(np.where(inside[:, None], pixels, 0.0), width, height)
    sampled = np.where(inside, error_m[row, column], np.nan)
    return np.where(np.isfinite(sampled), sampled, fallback)


def stereo_disparity(
    left_rgb: np.ndarray,
    right_rgb: np.ndarray,
    num_disparities: int,
    config: StereoConfig | None = None,
) -> np.ndarray:
    """Disparity (H, W) float32 pixels of the left view in 0..``num_disparities`` (a multiple
    of 16), NaN where matching failed.

    SGBM leaves the first ``num_disparities`` columns unmatched, although the right camera
    sees every left pixel whose disparity is smaller than its column. Both images are padded
    on the left by that many columns, so those pixels are matched too; a match that falls in
    the padding, or left of the frame's smallest disparities (its 5th percentile: what the
    right camera cannot see), is refused. The matches are then refined (``refine_disparity``)
    within ``refine_radius_px``."""
    if num_disparities <= 0 or num_disparities % 16:
        raise ConfigError(
            f'num_disparities must be a positive multiple of 16, got {num_disparities}'
        )
    config = config or StereoConfig()
    channels, pad = 3, num_disparities
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num_disparities,
        blockSize=config.block_size,
        P1=8 * channels * config.block_size**2,
        P2=32 * channels * config.block_size**2,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=100,
        speckleRange=2,
        disp12MaxDiff=1,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    left, right = (
        cv2.copyMakeBorder(image, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        for image in (left_rgb, right_rgb)
    )
    disparity = matcher.compute(left, right)[:, pad:].astype(np.float32) / 16.0
    column = np.arange(disparity.shape[1], dtype=np.float32)
    disparity = np.where((disparity > 0.5) & (disparity <= column), disparity, np.nan)
    if config.refine_radius_px > 0:
        disparity = refine_disparity(left_rgb, right_rgb, disparity, config.refine_radius_px)
    found = np.isfinite(disparity)
    if found.any():
        disparity[:, : int(np.percentile(disparity[found], 5))] = np.nan
    return disparity.astype(np.float32)


def _zero_mean(image: np.ndarray, window: tuple[int, int]) -> np.ndarray:
    """``image`` less its mean over ``window`` (a brightness offset between the cameras
    cancels)."""
    return image - cv2.boxFilter(image, -1, window)


def _shifted_window_terms(
    left_rgb: np.ndarray, right_rgb: np.ndarray, disparity: np.ndarray, radius_px: int
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The zero-mean difference between the left image and the right image shifted by
    ``disparity`` (H, W, NaN unmatched: not shifted), the zero-mean right gradient along the
    rows there, and the (2 radius + 1)² window both are taken over."""
    left, right = (
        cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        if image.ndim == 3
        else image.astype(np.float32)
        for image in (left_rgb, right_rgb)
    )
    height, width = left.shape
    window = (2 * radius_px + 1, 2 * radius_px + 1)
    shift = np.where(np.isfinite(disparity), disparity, 0.0).astype(np.float32)
    columns = np.arange(width, dtype=np.float32)[None, :] - shift
    rows = np.broadcast_to(np.arange(height, dtype=np.float32)[:, None], (height, width))
    gradient = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    # the right image at x - d, and its gradient there
    shifted, shifted_gradient = (
        cv2.remap(
            image,
            columns,
            np.ascontiguousarray(rows),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        for image in (right, gradient)
    )
    residual = _zero_mean(left, window) - _zero_mean(shifted, window)
    return residual, _zero_mean(shifted_gradient, window), window


def refine_disparity(
    left_rgb: np.ndarray, right_rgb: np.ndarray, disparity: np.ndarray, radius_px: int
) -> np.ndarray:
    """``disparity`` (H, W, NaN unmatched) moved by one Gauss-Newton step of the zero-mean
    difference between the left image and the right image shifted by it (both smoothed as the
    gradient is), summed over a (2 radius + 1)² window: SGBM's disparities lean toward whole
    pixels (its parabola fit of the matching cost), which this step undoes. Pixels without
    texture, or whose step exceeds REFINE_MAX_STEP_PX, keep their disparity."""
    residual, slope, window = _shifted_window_terms(left_rgb, right_rgb, disparity, radius_px)
    residual = cv2.sepFilter2D(residual, -1, SOBEL_SMOOTHING, SOBEL_SMOOTHING)
    # L(x) = R(x - d - s) ~ R(x - d) - R'(x - d) s: the least-squares s over the window
    numerator = cv2.boxFilter(slope * residual, -1, window, normalize=False)
    denominator = cv2.boxFilter(slope * slope, -1, window, normalize=False)
    textured = denominator > TEXTURE_MIN
    step = np.where(textured, -numerator / np.where(textured, denominator, 1.0), 0.0)
    step = np.where(np.abs(step) <= REFINE_MAX_STEP_PX, step, 0.0)
    return np.where(np.isfinite(disparity), disparity + step, np.nan).astype(np.float32)


def disparity_error_px(
    left_rgb: np.ndarray, right_rgb: np.ndarray, disparity: np.ndarray, radius_px: int
) -> np.ndarray:
    """(H, W) the standard error (px) of each matched disparity as a Lucas-Kanade step along
    the rows sees it: the zero-mean difference left by the right image shifted by it, over the
    (2 radius + 1)² window, per pixel and over the window's squared gradient (large where the
    window lacks texture or the cameras see it differently, as a highlight); NaN unmatched
    and where the window has no texture."""
    residual, slope, window = _shifted_window_terms(left_rgb, right_rgb, disparity, radius_px)
    residual_power = cv2.boxFilter(residual * residual, -1, window)
    gradient_sum = cv2.boxFilter(slope * slope, -1, window, normalize=False)
    # a window without texture states nothing (its match is SGBM's smoothing)
    textured = np.isfinite(disparity) & (gradient_sum > TEXTURE_MIN)
    error = np.sqrt(np.maximum(residual_power, 0.0) / np.where(textured, gradient_sum, 1.0))
    return np.where(textured, error, np.nan).astype(np.float32)
