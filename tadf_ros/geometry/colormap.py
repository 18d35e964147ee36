"""The viridis colour map (OpenCV's table) and per-frame normalised colouring."""

from __future__ import annotations

import cv2
import numpy as np

VIRIDIS = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[
    :, 0, ::-1
].copy()  # (256, 3) RGB


_VIRIDIS_LUT = np.ascontiguousarray(VIRIDIS[:, None, :])  # cv2.applyColorMap's user table, RGB


def viridis_index(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """uint8 indices 0..255 of ``values`` normalised to [0, vmax] (default: their finite
    max); non-finite values get index 0."""
    values = np.asarray(values, dtype=np.float32)
    finite = np.isfinite(values)
    if vmax is None:
        vmax = float(values[finite].max()) if finite.any() else 0.0
    if vmax <= 0:
        return np.zeros(values.shape, np.uint8)
    scaled = np.where(finite, values, 0.0) * np.float32(255.0 / vmax) + np.float32(0.5)
    return np.clip(scaled, 0, 255).astype(np.uint8)


def viridis(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """uint8 RGB (..., 3) of ``values`` normalised to [0, vmax] (default: their finite max).

    Non-finite values get the colour of 0.
    """
    return VIRIDIS[viridis_index(values, vmax)]


def heatmap_overlay(rgb: np.ndarray, magnitude: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    """The frame with ``magnitude`` (>= 0, float32) drawn over it in viridis (per-frame
    normalised, as ``viridis_index``). Pixels with no value (NaN) show the frame alone."""
    unknown = np.isnan(magnitude)
    vmax = float(np.nanmax(magnitude)) if not unknown.all() else 0.0
    if vmax > 0:  # OpenCV's passes: half the time of numpy's for a 640 x 512 frame
        index = cv2.convertScaleAbs(magnitude, alpha=255.0 / vmax)
    else:
        index = np.zeros(magnitude.shape, np.uint8)
    colours = cv2.applyColorMap(index, _VIRIDIS_LUT)
    blended = cv2.addWeighted(np.ascontiguousarray(rgb), 1 - alpha, colours, alpha, 0.0)
    if unknown.any():
        blended[unknown] = rgb[unknown]
    return blended
