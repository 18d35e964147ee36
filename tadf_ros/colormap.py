"""The viridis colour map (OpenCV's table) and per-frame normalised colouring."""

from __future__ import annotations

import cv2
import numpy as np

VIRIDIS = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None],
                            cv2.COLORMAP_VIRIDIS)[:, 0, ::-1].copy()  # (256, 3) RGB


def viridis(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """uint8 RGB (..., 3) of ``values`` normalised to [0, vmax] (default: their finite max).

    Non-finite values get the colour of 0.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    if vmax is None:
        vmax = float(values[finite].max()) if finite.any() else 0.0
    scaled = np.where(finite, values, 0.0) / vmax if vmax > 0 else np.zeros_like(values)
    index = np.clip(np.rint(scaled * 255), 0, 255).astype(np.uint8)
    return VIRIDIS[index]


def heatmap_overlay(rgb: np.ndarray, magnitude: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    """The frame with ``magnitude`` drawn over it in viridis (per-frame normalised).

    Pixels with no value (NaN) show the frame alone.
    """
    colours = viridis(magnitude).astype(np.float32)
    known = np.isfinite(magnitude)[..., None]
    blended = np.where(known, (1 - alpha) * rgb + alpha * colours, rgb)
    return np.clip(blended + 0.5, 0, 255).astype(np.uint8)
