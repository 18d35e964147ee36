"""Grid sampling + a backend + densification: one frame in, the TADF displacement field out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.errors import InputError
from tadf_ros.tracking.backend import TrackerBackend, TrackState
from tadf_ros.tracking.grid import GridSpec
from tadf_ros.tracking.interpolation import Densifier, fill_invisible

FILLED_CONFIDENCE_SCALE = 0.5


@dataclass(frozen=True)
class TrackingResult:
    """One frame: key points (reference and current positions, visibility, confidence), the
    grid displacement with invisible points filled, and the dense field (H, W, 2), NaN where
    the reference pixel is excluded (not tissue in the reference frame)."""

    frame_index: int
    reference_points: np.ndarray  # (N, 2) u0, v0
    points: np.ndarray  # (N, 2) u, v (filled where invisible)
    visible: np.ndarray  # (N,) bool
    confidence: np.ndarray  # (N,) float32
    grid_displacement: np.ndarray  # (rows, cols, 2)
    dense_displacement: np.ndarray  # (H, W, 2) float32

    @property
    def visible_fraction(self) -> float:
        return float(self.visible.mean()) if self.visible.size else 0.0


class GridTracker:
    """Tracks a uniform key-point grid from the first frame (the reference) on."""

    def __init__(self, spec: GridSpec, backend: TrackerBackend) -> None:
        self.spec = spec
        self.backend = backend
        self._densifier: Densifier | None = None
        self._reference_points: np.ndarray | None = None
        self._reference_excluded: np.ndarray | None = None
        self._shape: tuple[int, int] | None = None
        self.frame_index = 0

    @property
    def has_reference(self) -> bool:
        return self._reference_points is not None

    @property
    def image_shape(self) -> tuple[int, int] | None:
        return self._shape

    def reset(self) -> None:
        """The next frame becomes the reference."""
        self._reference_points = None

    def push(self, rgb: np.ndarray, excluded: np.ndarray | None = None) -> list[TrackingResult]:
        """Take a frame (the first one becomes the reference); returns the results that are
        ready, oldest first (one per frame for a frame-by-frame backend)."""
        height, width = rgb.shape[:2]
        if excluded is None:
            excluded = np.zeros((height, width), bool)
        if excluded.shape != (height, width):
            raise InputError(
                'size_mismatch',
                f'mask is {excluded.shape[1]} x {excluded.shape[0]}, image is {width} x {height}',
            )
        if self._reference_points is None:
            u, v = self.spec.axes(width, height)
            self._densifier = Densifier(u, v, width, height)
            uu, vv = np.meshgrid(u, v)
            self._reference_points = np.stack([uu, vv], -1).reshape(-1, 2).astype(np.float32)
            self._reference_excluded = excluded.copy()
            self._shape = (height, width)
            self.frame_index = 0
            ready = self.backend.start(rgb, self._reference_points, excluded)
        else:
            if (height, width) != self._shape:
                raise InputError(
                    'size_mismatch',
                    f'image is {width} x {height}, the reference is '
                    f'{self._shape[1]} x {self._shape[0]}',
                )
            self.frame_index += 1
            ready = self.backend.track(rgb, excluded)
        return [self._result(index, state) for index, state in ready]

    def flush(self) -> list[TrackingResult]:
        """Results of the frames a windowed backend still holds."""
        if self._reference_points is None:
            return []
        return [self._result(index, state) for index, state in self.backend.flush()]

    def process(self, rgb: np.ndarray, excluded: np.ndarray | None = None) -> TrackingResult:
        """push() for a frame-by-frame backend: the result of this very frame."""
        results = self.push(rgb, excluded)
        if len(results) != 1 or results[0].frame_index != self.frame_index:
            raise ValueError('process() needs a frame-by-frame backend; use push()')
        return results[0]

    def _result(self, frame_index: int, state: TrackState) -> TrackingResult:
        rows, cols = self.spec.rows, self.spec.cols
        displacement = (state.points - self._reference_points).reshape(rows, cols, 2)
        filled, support = fill_invisible(displacement, state.visible.reshape(rows, cols))
        confidence = np.where(
            state.visible, state.confidence, FILLED_CONFIDENCE_SCALE * support.reshape(-1)
        ).astype(np.float32)
        dense = self._densifier(filled)
        dense[self._reference_excluded] = np.nan
        points = self._reference_points + filled.reshape(-1, 2).astype(np.float32)
        return TrackingResult(
            frame_index=frame_index,
            reference_points=self._reference_points.copy(),
            points=points,
            visible=state.visible.copy(),
            confidence=confidence,
            grid_displacement=filled.astype(np.float32),
            dense_displacement=dense,
        )
