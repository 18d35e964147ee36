"""Points an application follows on the tissue (contract: deformation/targets).

A target added at a stamp is tied to its nearest estimated points of that frame (inverse-
distance weights, the offset from each kept); in every later frame it is where those points now
are plus the offsets. It is NaN while none of them is known.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

NEIGHBOURS = 4
HISTORY_FRAMES = 64
# a target stamped further than this from every frame kept is placed in the latest one (a
# stamp from another clock); one stamped within it after the latest frame waits for its frame
STAMP_TOLERANCE_NS = 1_000_000_000


@dataclass
class _Target:
    point: np.ndarray  # (3,) where it was added (metres, camera frame at its stamp)
    stamp_ns: int
    neighbours: np.ndarray | None = None  # (k,) indices of reference points
    weights: np.ndarray | None = None  # (k,)
    offsets: np.ndarray | None = None  # (k, 3) point - neighbour position at its stamp
    last: np.ndarray | None = None  # (3,) its latest known position


class Targets:
    """Thread-safe: ``add`` and ``clear`` may come from another thread than ``observe``."""

    def __init__(self) -> None:
        self._targets: list[_Target] = []
        self._history: deque[tuple[int, np.ndarray]] = deque(maxlen=HISTORY_FRAMES)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._targets)

    def add(self, point: np.ndarray, stamp_ns: int) -> None:
        with self._lock:
            self._targets.append(_Target(np.asarray(point, np.float64), int(stamp_ns)))

    def clear(self) -> int:
        with self._lock:
            count = len(self._targets)
            self._targets.clear()
            return count

    def observe(self, stamp_ns: int, positions: np.ndarray, new_reference: bool) -> np.ndarray:
        """Each target's position (M, 3) in the frame whose estimated point positions
        (x_ref + Δx, (N, 3), NaN where unknown) these are; NaN where unknown."""
        with self._lock:
            if new_reference:
                self._rebase(stamp_ns)
            self._history.append((stamp_ns, positions))
            for target in self._targets:
                if target.neighbours is None:
                    self._tie(target)
            return np.array(
                [self._position(target, positions) for target in self._targets], np.float64
            ).reshape(-1, 3)

    def _rebase(self, stamp_ns: int) -> None:
        """A new reference: each target starts again from where it was last seen."""
        self._history.clear()
        for target in self._targets:
            if target.last is not None:
                target.point, target.stamp_ns = target.last, stamp_ns
            target.neighbours = target.weights = target.offsets = None

    def _tie(self, target: _Target) -> None:
        stamps = np.array([stamp for stamp, _ in self._history])
        ahead = target.stamp_ns - int(stamps[-1])
        if 0 < ahead <= STAMP_TOLERANCE_NS:  # its frame has not come yet
            return
        nearest = int(np.argmin(np.abs(stamps - target.stamp_ns)))
        if abs(int(stamps[nearest]) - target.stamp_ns) > STAMP_TOLERANCE_NS:
            nearest = len(stamps) - 1
        positions = self._history[nearest][1]
        known = np.flatnonzero(np.isfinite(positions).all(axis=1))
        if not len(known):
            return
        distance = np.linalg.norm(positions[known] - target.point, axis=1)
        order = np.argsort(distance)[:NEIGHBOURS]
        target.neighbours = known[order]
        target.weights = 1.0 / (distance[order] + 1e-4)
        target.offsets = target.point - positions[target.neighbours]

    @staticmethod
    def _position(target: _Target, positions: np.ndarray) -> np.ndarray:
        if target.neighbours is None or target.weights is None or target.offsets is None:
            return np.full(3, np.nan)
        candidates = positions[target.neighbours] + target.offsets
        known = np.isfinite(candidates).all(axis=1)
        if not known.any():
            return np.full(3, np.nan)
        weights = target.weights[known]
        target.last = (weights[:, None] * candidates[known]).sum(axis=0) / weights.sum()
        return target.last
