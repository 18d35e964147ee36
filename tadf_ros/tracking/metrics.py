"""TAP-Vid style accuracy of key-point tracks against ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
        raise ValueError('no visible ground-truth points to score')
    within = {t: float((error < t).mean()) for t in THRESHOLDS_PX}
    return TrackAccuracy(
        delta_avg=float(np.mean(list(within.values()))), within=within,
        median_epe_px=float(np.median(error)), p95_epe_px=float(np.percentile(error, 95)),
        occlusion_accuracy=float((predicted_visible == true_visible).mean()),
        points=int(true_visible.sum()))


def ground_truth_at(points_uv: np.ndarray, gt_tracks: np.ndarray,
                    gt_visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth tracks (T, N, 2) and visibility (T, N) of reference pixels (nearest)."""
    column = np.rint(points_uv[:, 0]).astype(int)
    row = np.rint(points_uv[:, 1]).astype(int)
    tracks = np.asarray(gt_tracks[:, row, column], dtype=np.float32)
    tracks = tracks + (points_uv - np.stack([column, row], -1))[None]
    return tracks, np.asarray(gt_visible[:, row, column])
