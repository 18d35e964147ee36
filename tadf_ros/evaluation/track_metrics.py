"""Key-point tracks scored: TAP-Vid style accuracy against ground truth, and forward-backward
consistency where there is none."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tadf_ros.errors import SequenceError
from tadf_ros.tracking.backend import TrackerBackend, TrackState

THRESHOLDS_PX = (1, 2, 4, 8, 16)


@dataclass(frozen=True)
class TrackAccuracy:
    delta_avg: float  # share of visible points within 1, 2, 4, 8, 16 px, averaged
    within: dict[int, float]
    median_epe_px: float
    p95_epe_px: float
    occlusion_accuracy: float
    points: int


def track_accuracy(
    predicted: np.ndarray, predicted_visible: np.ndarray, true: np.ndarray, true_visible: np.ndarray
) -> TrackAccuracy:
    """``predicted``/``true`` (T, N, 2) px, visibilities (T, N) bool; frames after the first."""
    predicted, true = predicted[1:], true[1:]
    predicted_visible, true_visible = predicted_visible[1:], true_visible[1:]
    error = np.linalg.norm(predicted - true, axis=-1)[true_visible]
    if error.size == 0:
        raise SequenceError('no visible ground-truth points to score')
    within = {t: float((error < t).mean()) for t in THRESHOLDS_PX}
    return TrackAccuracy(
        delta_avg=float(np.mean(list(within.values()))),
        within=within,
        median_epe_px=float(np.median(error)),
        p95_epe_px=float(np.percentile(error, 95)),
        occlusion_accuracy=float((predicted_visible == true_visible).mean()),
        points=int(true_visible.sum()),
    )


@dataclass(frozen=True)
class ForwardBackward:
    """The tracks of the last frame followed back to the reference frame: how far each key
    point visible at both ends lands from where it started (0 for perfectly consistent tracks)."""

    median_px: float
    mean_px: float
    within_1px: float
    within_3px: float
    points: int  # key points visible in the last frame and again, tracked back, in the first
    frames: int

    def as_dict(self) -> dict:
        return asdict(self)


def forward_backward(
    frames_rgb: list[np.ndarray],
    excluded: list[np.ndarray],
    first: TrackState,
    last: TrackState,
    backend: TrackerBackend,
) -> ForwardBackward:
    """``first`` and ``last`` are the forward tracks' states in the first (reference) and last
    of ``frames_rgb``; ``backend`` (a fresh one, configured as forward) tracks ``last``'s points
    back through the frames before it."""
    frames = len(frames_rgb)
    nan = float('nan')
    nothing = ForwardBackward(nan, nan, nan, nan, 0, frames)
    if frames < 2:
        return nothing
    states = dict(backend.start(frames_rgb[-1], last.points, excluded[-1]))
    for index in range(frames - 2, -1, -1):
        states.update(backend.track(frames_rgb[index], excluded[index]))
    states.update(backend.flush())
    back = states[frames - 1]
    kept = first.visible & last.visible & back.visible
    error = np.linalg.norm(back.points[kept] - first.points[kept], axis=1)
    if error.size == 0:
        return nothing
    return ForwardBackward(
        median_px=float(np.median(error)),
        mean_px=float(error.mean()),
        within_1px=float((error < 1).mean()),
        within_3px=float((error < 3).mean()),
        points=int(error.size),
        frames=frames,
    )


def forward_backward_text(tracks: dict) -> str:
    """One sentence of a ForwardBackward's ``as_dict``, for the reports."""
    return (
        f'key-point tracks followed from the last frame back to the reference land '
        f'{tracks["median_px"]:.2f} px (median) from where they started; '
        f'{tracks["within_1px"]:.3f} within 1 px, {tracks["within_3px"]:.3f} within 3 px '
        f'({tracks["points"]} points visible at both ends, {tracks["frames"]} frames)'
    )
