"""Grid sampling + a backend + densification: one frame in, the TADF displacement field out."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tadf_ros.errors import InputError
from tadf_ros.tracking.backend import TrackerBackend, TrackState
from tadf_ros.tracking.grid import GridSpec
from tadf_ros.tracking.interpolation import Densifier, fill_invisible, visible_field

FILLED_CONFIDENCE_SCALE = 0.5


@dataclass(frozen=True)
class GridReference:
    """What every result of one reference shares: its interpolation, key points and mask."""

    densifier: Densifier
    points: np.ndarray  # (rows * cols, 2) key points in the reference frame (px)
    excluded: np.ndarray  # (H, W) the reference frame's excluded pixels
    # their flat indices (NaN into a field by index is 4 x faster than by the (H, W) mask)
    excluded_index: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'excluded_index', np.flatnonzero(self.excluded))


@dataclass(frozen=True)
class TrackingResult:
    """One frame: key points (reference and current positions, visibility, confidence) and
    the grid displacement with invisible points filled."""

    frame_index: int
    points: np.ndarray  # (N, 2) u, v (filled where invisible)
    visible: np.ndarray  # (N,) bool
    confidence: np.ndarray  # (N,) float32
    grid_displacement: np.ndarray  # (rows, cols, 2)
    reference: GridReference

    @property
    def reference_points(self) -> np.ndarray:
        """(N, 2) u0, v0: the key points in the reference frame."""
        return self.reference.points

    @property
    def visible_fraction(self) -> float:
        return float(self.visible.mean()) if self.visible.size else 0.0

    @cached_property
    def dense_displacement(self) -> np.ndarray:
        """(H, W, 2) float32, computed when first asked for: interpolated from the visible key
        points only (a filled track is a guess, not an observation), NaN where the reference
        pixel is excluded (not tissue in the reference frame) or where most of its
        interpolation weight falls on key points not visible."""
        visible = self.visible.reshape(self.grid_displacement.shape[:2])
        dense = visible_field(self.reference.densifier, self.grid_displacement, visible)
        dense.reshape(-1, 2)[self.reference.excluded_index] = np.nan  # a view: dense is contiguous
        return dense


class GridTracker:
    """Tracks a uniform key-point grid from the first frame (the reference) on."""

    def __init__(self, spec: GridSpec, backend: TrackerBackend) -> None:
        self.spec = spec
        self.backend = backend
        self._reference: GridReference | None = None
        self._shape: tuple[int, int] | None = None  # of the last reference, kept by reset
        self.frame_index = 0

    @property
    def has_reference(self) -> bool:
        return self._reference is not None

    @property
    def image_shape(self) -> tuple[int, int] | None:
        return self._shape

    def reset(self) -> None:
        """The next frame becomes the reference."""
        self._reference = None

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
        reference = self._reference
        if reference is None:
            u, v = self.spec.axes(width, height)
            uu, vv = np.meshgrid(u, v)
            reference = self._reference = GridReference(
                Densifier(u, v, width, height),
                np.stack([uu, vv], -1).reshape(-1, 2).astype(np.float32),
                excluded.copy(),
            )
            self._shape = (height, width)
            self.frame_index = 0
            ready = self.backend.start(rgb, reference.points, excluded)
        else:
            reference_height, reference_width = reference.excluded.shape
            if (height, width) != (reference_height, reference_width):
                raise InputError(
                    'size_mismatch',
                    f'image is {width} x {height}, the reference is '
                    f'{reference_width} x {reference_height}',
                )
            self.frame_index += 1
            ready = self.backend.track(rgb, excluded)
        return [self._result(reference, index, state) for index, state in ready]

    def flush(self) -> list[TrackingResult]:
        """Results of the frames a windowed backend still holds."""
        reference = self._reference
        if reference is None:
            return []
        return [self._result(reference, index, state) for index, state in self.backend.flush()]

    def process(self, rgb: np.ndarray, excluded: np.ndarray | None = None) -> TrackingResult:
        """push() for a frame-by-frame backend: the result of this very frame."""
        results = self.push(rgb, excluded)
        if len(results) != 1 or results[0].frame_index != self.frame_index:
            raise ValueError('process() needs a frame-by-frame backend; use push()')
        return results[0]

    def _result(
        self, reference: GridReference, frame_index: int, state: TrackState
    ) -> TrackingResult:
        rows, cols = self.spec.rows, self.spec.cols
        displacement = (state.points - reference.points).reshape(rows, cols, 2)
        filled, support = fill_invisible(displacement, state.visible.reshape(rows, cols))
        confidence = np.where(
            state.visible, state.confidence, FILLED_CONFIDENCE_SCALE * support.reshape(-1)
        ).astype(np.float32)
        points = reference.points + filled.reshape(-1, 2).astype(np.float32)
        return TrackingResult(
            frame_index=frame_index,
            points=points,
            visible=state.visible.copy(),
            confidence=confidence,
            grid_displacement=filled.astype(np.float32),
            reference=reference,
        )
