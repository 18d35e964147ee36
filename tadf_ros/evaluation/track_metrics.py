"""TAP-Vid style accuracy of key-point tracks against ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.errors import SequenceError

THRESHOLDS_PX = (1, 2, 4, 8, 16)


@dataclass(frozen=True)
class TrackAccuracy:
    delta_avg: float  # share of visible points within 1, 2, 4, 8, 16 px, averaged
    within: dict[int, float]
    median_epe_px: float
    p95_epe_px: float
    occlusion_accuracy: float
    points: int


def track_accuracy(predicted: np.ndarray, predicted_visible: np.ndarray, true: np.ndarray,
                   true_visible: np.ndarray) -> TrackAccuracy:
    """``predicted``/``true`` (T, N, 2) px, visibilities (T, N) bool; frames after the first."""
    predicted, true = predicted[1:], true[1:]
    predicted_visible, true_visible = predicted_visible[1:], true_visible[1:]
    error = np.linalg.norm(predicted - true, axis=-1)[true_visible]
    if error.size == 0:
        raise SequenceError('no visible ground-truth points to score')
    within = {t: float((error < t).mean()) for t in THRESHOLDS_PX}
    return TrackAccuracy(
        delta_avg=float(np.mean(list(within.values()))), within=within,
        median_epe_px=float(np.median(error)), p95_epe_px=float(np.percentile(error, 95)),
        occlusion_accuracy=float((predicted_visible == true_visible).mean()),
        points=int(true_visible.sum()))
