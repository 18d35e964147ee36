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


Ready = list[tuple[int, TrackState]]  # (frame index since the reference, state)


class TrackerBackend(Protocol):
    """Frames go in one at a time; states come out when they are final, tagged with their
    frame index (0 = the reference). A frame-by-frame backend returns each frame's state at
    once; a windowed one returns several frames at a time, up to ``latency_frames`` late."""

    latency_frames: int

    def start(self, rgb: np.ndarray, points: np.ndarray, excluded: np.ndarray) -> Ready:
        """Begin tracking ``points`` (N, 2) on the reference frame; ``excluded`` is the mask."""

    def track(self, rgb: np.ndarray, excluded: np.ndarray) -> Ready:
        """Take the next frame."""

    def flush(self) -> Ready:
        """States of the frames still pending (at the end of a stream)."""
