"""Instruments and specular highlights found from colour alone, for streams without a tool
mask: both are grey (low saturation) where tissue, lit by the endoscope, is red."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from tadf_ros.errors import ConfigError

# When to look for instruments: never, only for frames without a tool mask, or always (the
# detection is added to a given mask).
DETECTION_MODES = ('never', 'when_no_mask', 'always')


@dataclass(frozen=True)
class InstrumentDetector:
    """Pixels whose saturation (HSV, 0..1, after a 5 x 5 blur) is below ``max_saturation``,
    without specks smaller than an ``opening_px`` disc, grown by ``dilation_px``."""

    max_saturation: float = 0.27
    opening_px: int = 2
    dilation_px: int = 3

    def __post_init__(self) -> None:
        if not 0.0 < self.max_saturation < 1.0:
            raise ConfigError(f'max_saturation must be in (0, 1), got {self.max_saturation}')
        if self.opening_px < 0 or self.dilation_px < 0:
            raise ConfigError('opening_px and dilation_px must be >= 0')

    def excluded(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W) bool, True = instrument or highlight, for an (H, W, 3) uint8 RGB image."""
        saturation = cv2.cvtColor(cv2.GaussianBlur(rgb, (5, 5), 0), cv2.COLOR_RGB2HSV)[..., 1]
        found = (saturation < round(self.max_saturation * 255)).astype(np.uint8)
        if self.opening_px:
            found = cv2.morphologyEx(found, cv2.MORPH_OPEN, _disc(self.opening_px))
        if self.dilation_px:
            found = cv2.dilate(found, _disc(self.dilation_px))
        return found.astype(bool)


def specular_highlights(rgb: np.ndarray, level: float, opening_px: int = 2) -> np.ndarray:
    """(H, W) bool, True where every colour channel of an (H, W, 3) uint8 RGB image (or the
    value of a grey one) is above ``level`` (0..1), without specks smaller than an
    ``opening_px`` disc: glints that small do not lead a tracking window."""
    channels = cv2.split(rgb) if rgb.ndim == 3 else [rgb]
    darkest = functools.reduce(cv2.min, channels)
    found = (darkest > round(level * 255)).astype(np.uint8)
    if opening_px and found.any():
        found = cv2.morphologyEx(found, cv2.MORPH_OPEN, _disc(opening_px))
    return found.astype(bool)


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def detects(mode: str, has_mask: bool) -> bool:
    """Whether ``mode`` (one of DETECTION_MODES) looks for instruments in a frame."""
    if mode not in DETECTION_MODES:
        raise ConfigError(
            f'instrument detection must be one of {", ".join(DETECTION_MODES)}, got {mode!r}'
        )
    return mode == 'always' or (mode == 'when_no_mask' and not has_mask)
