"""The default backend: pyramidal Lucas-Kanade with forward-backward checks and anchoring.

Each frame, every key point is first tracked anchored: from its reference position in the
reference frame, starting at its position in the previous frame, so that it is matched against
its reference appearance and cannot drift. Where that fails and the point's window holds part
of the mask, it is matched anchored again by a window that weighs the mask zero
(``masked_match``: OpenCV's window takes no mask, and the sequential match would follow the
instrument's edge); where it fails elsewhere (the appearance changed too much), a visible point
is tracked sequentially from the previous frame instead; both with lower confidence. A chain
of sequential matches drifts and follows whatever moves: after ``sequential_max_frames`` of
them in a row the point is hidden until an anchored match finds it again.
A result counts when tracking back lands within ``fb_threshold_px`` of where it started.
A key point whose anchored match passed its check in the previous frame and moved less than
``settled_px`` since skips the check (it keeps that check's error) for up to
``settled_check_frames - 1`` frames: at 30 Hz most of the tissue moves less than a pixel a
frame, and the check is the costliest of the passes.
The anchored match starts from its prediction (the point's previous position) and searches
at full resolution, through the pyramid only where that fails and the prediction is not under
the mask (such a point stays hidden whatever the match finds); the sequential match, which
has no prediction, and the backward checks search the pyramid (a check at full resolution
from the start point passes wrong matches in poor texture: docs/RESULTS.md, "Keeps up").
Specular highlights (pixels whose every colour channel is above ``highlight_level``, specks
aside) count as the mask does: they move over the tissue as it bends, and a match of one
follows the light, not the tissue. Points that fail, leave the image or fall under the mask
become invisible; they keep a position predicted from their visible neighbours and are
re-acquired from the reference as soon as an anchored match passes again.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tadf_ros.geometry.pinhole import nearest_pixel
from tadf_ros.tracking.backend import Ready, TrackState
from tadf_ros.tracking.instruments import specular_highlights
from tadf_ros.tracking.interpolation import fill_invisible
from tadf_ros.tracking.lucas_kanade_config import LucasKanadeConfig
from tadf_ros.tracking.masked_match import MaskedImage, MaskedMatchConfig, masked_match


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


@dataclass
class _TrackingState:
    reference_gray: np.ndarray
    reference_excluded: np.ndarray  # (H, W) dilated
    reference_points: np.ndarray  # (N, 2) px
    previous_gray: np.ndarray
    points: np.ndarray  # (N, 2) px in the previous frame
    visible: np.ndarray  # (N,) in the previous frame
    # (N,) the FB error of each point's last backward check where its anchored match has
    # passed since and it is visible (inf elsewhere), and the frames since that check
    checked_error: np.ndarray
    unchecked_frames: np.ndarray
    sequential_frames: np.ndarray  # (N,) sequential matches in a row up to the previous frame
    reference_masked: MaskedImage | None = None  # built when first needed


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
        self._masked = MaskedMatchConfig(window_px=self.config.window_px)
        self._frame_masked: MaskedImage | None = None  # arrays kept from frame to frame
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
        error = self._backward_error(source, target, moved, points)
        return moved, forward_ok & (error < self.config.fb_threshold_px), error

    def _backward_error(
        self, source: np.ndarray, target: np.ndarray, moved: np.ndarray, points: np.ndarray
    ) -> np.ndarray:
        """How far tracking ``moved`` back from target to source (from ``points``, through the
        pyramid) lands from ``points`` (px; inf where it fails)."""
        back, backward_ok = self._flow(target, source, moved, points, self.config.pyramid_levels)
        return np.where(backward_ok, np.linalg.norm(back - points, axis=1), np.inf)

    def _anchored(
        self, gray: np.ndarray, start_points: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The anchored match at full resolution from ``start_points``, checked back through
        the pyramid where not settled; returns positions, pass flags, FB errors and the
        settled flags."""
        state = self._state
        assert state is not None
        reference_points = state.reference_points
        moved, forward_ok = self._flow(
            state.reference_gray, gray, reference_points, start_points, 0
        )
        settled = (
            forward_ok
            & np.isfinite(state.checked_error)
            & (state.unchecked_frames < self.config.settled_check_frames - 1)
            & (np.linalg.norm(moved - state.points, axis=1) < self.config.settled_px)
        )
        error = np.where(settled, state.checked_error, np.inf).astype(np.float32)
        checked = np.flatnonzero(forward_ok & ~settled)
        if checked.size:
            error[checked] = self._backward_error(
                state.reference_gray, gray, moved[checked], reference_points[checked]
            )
        return moved, error < self.config.fb_threshold_px, error, settled

    def _dilated(self, rgb: np.ndarray, excluded: np.ndarray) -> np.ndarray:
        """The mask and the image's highlights grown by ``mask_dilation_px``: key points within
        are hidden."""
        if self.config.highlight_level < 1.0:
            highlights = specular_highlights(rgb, self.config.highlight_level)
            if highlights.any():
                excluded = excluded | highlights
        if self.config.mask_dilation_px > 0 and excluded.any():
            size = 2 * self.config.mask_dilation_px + 1
            return cv2.dilate(excluded.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        return excluded

    def _excluded(self, dilated: np.ndarray, points: np.ndarray) -> np.ndarray:
        height, width = dilated.shape
        border = self.config.border_px
        inside = (
            (points[:, 0] >= border)
            & (points[:, 0] <= width - 1 - border)
            & (points[:, 1] >= border)
            & (points[:, 1] <= height - 1 - border)
        )
        column, row = nearest_pixel(points, width, height)
        return ~inside | dilated[row, column]

    def start(self, rgb: np.ndarray, points: np.ndarray, excluded: np.ndarray) -> Ready:
        gray = _gray(rgb)
        reference_points = np.asarray(points, dtype=np.float32).reshape(-1, 2)
        dilated = self._dilated(rgb, excluded).copy()  # kept: the caller may reuse its mask
        visible = ~self._excluded(dilated, reference_points)
        count = len(reference_points)
        self._state = _TrackingState(
            gray,
            dilated,
            reference_points,
            gray,
            reference_points.copy(),
            visible,
            np.full(count, np.inf, np.float32),
            np.zeros(count, np.intp),
            np.zeros(count, np.intp),
        )
        self._frame = 0
        confidence = visible.astype(np.float32)
        return [(0, TrackState(reference_points.copy(), visible.copy(), confidence))]

    def flush(self) -> Ready:
        return []

    def _beside_instrument(
        self, dilated: np.ndarray, points: np.ndarray, tracked: np.ndarray
    ) -> np.ndarray:
        """Indices of the untracked points outside the mask whose window holds part of it."""
        if not self.config.masked_reacquisition or not dilated.any():
            return np.empty(0, np.intp)
        candidates = np.flatnonzero(~tracked & ~self._excluded(dilated, points))
        half = self.config.window_px // 2
        height, width = dilated.shape
        column, row = nearest_pixel(points[candidates], width, height)
        steps = np.arange(-half, half + 1)
        rows = np.clip(row[:, None] + steps, 0, height - 1)[:, :, None]
        columns = np.clip(column[:, None] + steps, 0, width - 1)[:, None, :]
        return candidates[dilated[rows, columns].any(axis=(1, 2))]

    def _frame_image(self, gray: np.ndarray, dilated: np.ndarray) -> MaskedImage:
        if self._frame_masked is None:
            self._frame_masked = MaskedImage.build(gray, dilated)
        else:
            self._frame_masked = self._frame_masked.refilled(gray, dilated)
        return self._frame_masked

    def _reference_masked(self) -> MaskedImage:
        state = self._state
        assert state is not None
        if state.reference_masked is None:
            state.reference_masked = MaskedImage.build(
                state.reference_gray, state.reference_excluded, gradients=True
            )
        return state.reference_masked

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
        dilated = self._dilated(rgb, excluded)
        under_mask = self._excluded(dilated, start_points)
        points, anchored_ok, error, settled = self._anchored(gray, start_points)
        # predictions too far off: through the pyramid, but not for a point predicted under the
        # mask (hidden whatever the match finds, unless it moves out: then the next frame's
        # full-resolution match finds it)
        retry = np.flatnonzero(~anchored_ok & ~under_mask)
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
        points = np.where(anchored_ok[:, None], points, start_points).astype(np.float32)
        tracked = anchored_ok.copy()
        beside = self._beside_instrument(dilated, points, tracked)
        if beside.size:  # the sequential match would follow the instrument: matched masked
            moved, ok, _ = masked_match(
                self._reference_masked(),
                self._frame_image(gray, dilated),
                reference_points[beside],
                points[beside],
                self._masked,
            )
            points[beside[ok]], tracked[beside] = moved[ok], ok
            confidence[beside[ok]] = self.config.sequential_confidence
        fallback = ~anchored_ok & state.visible & ~under_mask
        fallback[beside] = False
        fallback = np.flatnonzero(fallback)
        sequential_frames = np.zeros_like(state.sequential_frames)
        if fallback.size:
            moved, ok, sequential_error = self._checked_flow(
                state.previous_gray, gray, start_points[fallback], None, self.config.pyramid_levels
            )
            passed = fallback[ok]
            chain = state.sequential_frames[passed] + 1
            limit = self.config.sequential_max_frames
            kept = chain <= limit if limit else np.ones(len(passed), bool)
            sequential = passed[kept]
            sequential_frames[sequential] = chain[kept]
            tracked[sequential] = True
            points[sequential] = moved[ok][kept]
            confidence[sequential] = self.config.sequential_confidence * (
                1.0 - 0.5 * sequential_error[ok][kept] / threshold
            )
        visible = tracked & ~self._excluded(dilated, points)
        confidence = np.where(visible, confidence, 0.0).astype(np.float32)
        # a hidden point keeps this frame's match or prediction: the next frame's prediction
        # fills it from the visible points, as GridTracker's result does
        state.checked_error = np.where(anchored_ok & visible, error, np.inf)
        state.unchecked_frames = np.where(settled, state.unchecked_frames + 1, 0)
        state.sequential_frames = sequential_frames
        state.points, state.visible, state.previous_gray = points, visible, gray
        self._frame += 1
        return [(self._frame, TrackState(points.copy(), visible.copy(), confidence))]
