"""The default backend: pyramidal Lucas-Kanade with forward-backward checks and anchoring.

Each frame, every key point is first tracked anchored: from its reference position in the
reference frame, starting at its position in the previous frame, so that it is matched against
its reference appearance and cannot drift. Where that fails (the appearance changed too much),
a visible point is tracked sequentially from the previous frame instead, with lower confidence.
A result counts when tracking back lands within ``fb_threshold_px`` of where it started.
The anchored match starts from its prediction (the point's previous position) and searches
at full resolution, through the pyramid only where that fails; the sequential match, which
has no prediction, and the backward checks search the pyramid (a check at full resolution
from the start point passes wrong matches in poor texture: docs/RESULTS.md, "Keeps up").
Points that fail both, leave the image or fall under the mask become invisible; they keep a
position predicted from their visible neighbours and are re-acquired from the reference
as soon as the anchored match passes again.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tadf_ros.errors import ConfigError
from tadf_ros.geometry.pinhole import nearest_pixel
from tadf_ros.tracking.backend import Ready, TrackState
from tadf_ros.tracking.interpolation import fill_invisible


@dataclass(frozen=True)
class LucasKanadeConfig:
    window_px: int = 21
    pyramid_levels: int = 2
    iterations: int = 10
    fb_threshold_px: float = 1.0
    sequential_confidence: float = 0.6
    mask_dilation_px: int = 5
    border_px: float = 2.0

    def __post_init__(self) -> None:
        if self.window_px < 5 or self.window_px % 2 == 0:
            raise ConfigError(f'window_px must be odd and >= 5, got {self.window_px}')
        if not 0 <= self.pyramid_levels <= 8:
            raise ConfigError(f'pyramid_levels must be in 0..8, got {self.pyramid_levels}')
        if self.fb_threshold_px <= 0:
            raise ConfigError(f'fb_threshold_px must be positive, got {self.fb_threshold_px}')
        if not 0 < self.sequential_confidence <= 1:
            raise ConfigError('sequential_confidence must be in (0, 1]')


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


@dataclass
class _TrackingState:
    reference_gray: np.ndarray
    reference_points: np.ndarray  # (N, 2) px
    previous_gray: np.ndarray
    points: np.ndarray  # (N, 2) px in the previous frame
    visible: np.ndarray  # (N,) in the previous frame


class LucasKanadeTracker:
    latency_frames = 0

    def __init__(
        self, config: LucasKanadeConfig | None = None, grid_shape: tuple[int, int] | None = None
    ) -> None:
        self.config = config or LucasKanadeConfig()
        self.grid_shape = grid_shape
        window = (self.config.window_px, self.config.window_px)
        self._lk = dict(
            winSize=window,
            criteria=(
                cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                self.config.iterations,
                0.01,
            ),
        )
        self._state: _TrackingState | None = None  # from start on
        self._frame = 0

    def _flow(
        self,
        source: np.ndarray,
        target: np.ndarray,
        points: np.ndarray,
        guess: np.ndarray | None,
        levels: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Track ``points`` from source to target, from ``guess`` where given, searching
        ``levels`` pyramid levels above the image."""
        moved, status, _ = cv2.calcOpticalFlowPyrLK(
            source,
            target,
            points.reshape(-1, 1, 2),
            None if guess is None else guess.reshape(-1, 1, 2).copy(),
            flags=0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW,
            maxLevel=levels,
            **self._lk,
        )
        return moved.reshape(-1, 2), status.reshape(-1).astype(bool)

    def _checked_flow(
        self,
        source: np.ndarray,
        target: np.ndarray,
        points: np.ndarray,
        guess: np.ndarray | None,
        levels: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Track source -> target (searching ``levels`` pyramid levels) and back (from the start
        points, through the pyramid); returns positions, pass flags and the FB error."""
        moved, forward_ok = self._flow(source, target, points, guess, levels)
        back, backward_ok = self._flow(target, source, moved, points, self.config.pyramid_levels)
        error = np.linalg.norm(back - points, axis=1)
        ok = forward_ok & backward_ok & (error < self.config.fb_threshold_px)
        return moved, ok, error

    def _excluded(self, excluded: np.ndarray, points: np.ndarray) -> np.ndarray:
        height, width = excluded.shape
        border = self.config.border_px
        inside = (
            (points[:, 0] >= border)
            & (points[:, 0] <= width - 1 - border)
            & (points[:, 1] >= border)
            & (points[:, 1] <= height - 1 - border)
        )
        if self.config.mask_dilation_px > 0 and excluded.any():
            size = 2 * self.config.mask_dilation_px + 1
            excluded = cv2.dilate(excluded.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        column, row = nearest_pixel(points, width, height)
        return ~inside | excluded[row, column]

    def start(self, rgb: np.ndarray, points: np.ndarray, excluded: np.ndarray) -> Ready:
        gray = _gray(rgb)
        reference_points = np.asarray(points, dtype=np.float32).reshape(-1, 2)
        visible = ~self._excluded(excluded, reference_points)
        self._state = _TrackingState(gray, reference_points, gray, reference_points.copy(), visible)
        self._frame = 0
        confidence = visible.astype(np.float32)
        return [(0, TrackState(reference_points.copy(), visible.copy(), confidence))]

    def flush(self) -> Ready:
        return []

    def _predict_hidden(
        self, points: np.ndarray, visible: np.ndarray, reference_points: np.ndarray
    ) -> np.ndarray:
        """Positions of invisible points from their visible neighbours' displacement."""
        if self.grid_shape is None or visible.all() or not visible.any():
            return points
        rows, cols = self.grid_shape
        displacement = (points - reference_points).reshape(rows, cols, 2)
        filled, _ = fill_invisible(displacement, visible.reshape(rows, cols))
        predicted = reference_points + filled.reshape(-1, 2).astype(np.float32)
        return np.where(visible[:, None], points, predicted)

    def track(self, rgb: np.ndarray, excluded: np.ndarray) -> Ready:
        state = self._state
        if state is None:
            raise RuntimeError('LucasKanadeTracker.track called before start')
        gray = _gray(rgb)
        start_points = self._predict_hidden(state.points, state.visible, state.reference_points)
        reference_gray, reference_points = state.reference_gray, state.reference_points
        points, anchored_ok, error = self._checked_flow(
            reference_gray, gray, reference_points, start_points, 0
        )
        retry = np.flatnonzero(~anchored_ok)  # predictions too far off: through the pyramid
        if retry.size:
            moved, ok, retry_error = self._checked_flow(
                reference_gray,
                gray,
                reference_points[retry],
                start_points[retry],
                self.config.pyramid_levels,
            )
            points[retry[ok]], anchored_ok[retry[ok]] = moved[ok], True
            error[retry[ok]] = retry_error[ok]
        threshold = self.config.fb_threshold_px
        confidence = np.where(anchored_ok, 1.0 - 0.5 * error / threshold, 0.0)
        fallback = np.flatnonzero(~anchored_ok & state.visible)
        sequential_ok = np.zeros_like(anchored_ok)
        if fallback.size:
            moved, ok, sequential_error = self._checked_flow(
                state.previous_gray, gray, start_points[fallback], None, self.config.pyramid_levels
            )
            sequential_ok[fallback] = ok
            points[fallback[ok]] = moved[ok]
            confidence[fallback[ok]] = self.config.sequential_confidence * (
                1.0 - 0.5 * sequential_error[ok] / threshold
            )
        tracked = anchored_ok | sequential_ok
        points = np.where(tracked[:, None], points, start_points).astype(np.float32)
        visible = tracked & ~self._excluded(excluded, points)
        confidence = np.where(visible, confidence, 0.0).astype(np.float32)
        points = self._predict_hidden(points, visible, state.reference_points)
        state.points, state.visible, state.previous_gray = points, visible, gray
        self._frame += 1
        return [(self._frame, TrackState(points.copy(), visible.copy(), confidence))]
