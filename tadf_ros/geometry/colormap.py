"""The viridis colour map (OpenCV's table) and per-frame normalised colouring."""

from __future__ import annotations

import cv2
import numpy as np

VIRIDIS = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[
    :, 0, ::-1
].copy()  # (256, 3) RGB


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
    """The frame with ``magnitude`` drawn over it in viridis (per-frame normalised).

    Pixels with no value (NaN) show the frame alone.
    """
    index = viridis_index(magnitude)
    colours = cv2.cvtColor(cv2.applyColorMap(index, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    blended = cv2.addWeighted(np.ascontiguousarray(rgb), 1 - alpha, colours, alpha, 0.0)
    unknown = ~np.isfinite(magnitude)
    if unknown.any():
        blended[unknown] = rgb[unknown]
    return blended
