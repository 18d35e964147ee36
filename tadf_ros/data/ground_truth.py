"""The `gt/` arrays of a synthetic sequence and their values at reference pixels."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tadf_ros.errors import SequenceError
from tadf_ros.geometry.pinhole import nearest_pixel

GROUND_TRUTH_ARRAYS = ('deformation', 'tracks', 'visible')


def load_ground_truth(root: Path | str) -> dict[str, np.ndarray] | None:
    """The `gt/` arrays of a synthetic sequence (memory-mapped), or None where it has none."""
    gt = Path(root) / 'gt'
    if not gt.is_dir():
        return None
    arrays = {}
    for name in GROUND_TRUTH_ARRAYS:
        path = gt / f'{name}.npy'
        try:
            arrays[name] = np.load(path, mmap_mode='r', allow_pickle=False)
        except (OSError, ValueError) as error:
            raise SequenceError(f'cannot read {path}: {error}') from None
    return arrays


@dataclass(frozen=True)
class GroundTruthAtPixels:
    deformation: np.ndarray  # (T, N, 3) float64 metres, NaN where the pixel is not tissue
    tracks: np.ndarray  # (T, N, 2) float32 px, where each query point is at frame t
    visible: np.ndarray  # (T, N) bool


def ground_truth_at_pixels(gt: dict[str, np.ndarray], uv: np.ndarray) -> GroundTruthAtPixels:
    """The ground truth of reference pixels ``uv`` (N, 2), read at the nearest pixel; tracks
    keep the sub-pixel offset of ``uv`` from that pixel."""
    height, width = gt['visible'].shape[1:]
    column, row = nearest_pixel(uv, width, height)
    offset = (np.asarray(uv, np.float32) - np.stack([column, row], -1)).astype(np.float32)
    return GroundTruthAtPixels(
        deformation=np.asarray(gt['deformation'][:, row, column], np.float64),
        tracks=np.asarray(gt['tracks'][:, row, column], np.float32) + offset[None],
        visible=np.asarray(gt['visible'][:, row, column]))
