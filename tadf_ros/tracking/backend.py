"""The interface every tracking backend implements: one frame in, key-point states out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class TrackState:
    """Key points of one frame: positions (N, 2) (u, v) px, visibility (N,) and confidence."""

    points: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray


class TrackerBackend(Protocol):
    #: frames a result lags behind its input (0 for a frame-by-frame backend)
    latency_frames: int

    def start(self, rgb: np.ndarray, points: np.ndarray, excluded: np.ndarray) -> TrackState:
        """Begin tracking ``points`` (N, 2) on the reference frame; ``excluded`` is the mask."""

    def track(self, rgb: np.ndarray, excluded: np.ndarray) -> TrackState:
        """Positions of the key points in the next frame."""
