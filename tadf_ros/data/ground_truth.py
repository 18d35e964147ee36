"""The `gt/` arrays of a synthetic sequence and their values at reference pixels."""

from __future__ import annotations

from functools import cached_property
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


class GroundTruthAtPixels:
    """The ground truth of reference pixels ``uv`` (N, 2), read at the nearest pixel when first
    asked for; tracks keep the sub-pixel offset of ``uv`` from that pixel."""

    def __init__(self, gt: dict[str, np.ndarray], uv: np.ndarray) -> None:
        height, width = gt['visible'].shape[1:]
        self._gt = gt
        self._column, self._row = nearest_pixel(uv, width, height)
        self._offset = (
            np.asarray(uv, np.float32) - np.stack([self._column, self._row], -1)
        ).astype(np.float32)

    @cached_property
    def deformation(self) -> np.ndarray:
        """(T, N, 3) float64 metres, NaN where the pixel is not tissue."""
        return np.asarray(self._gt['deformation'][:, self._row, self._column], np.float64)

    @cached_property
    def tracks(self) -> np.ndarray:
        """(T, N, 2) float32 px: where each query point is at frame t."""
        return (
            np.asarray(self._gt['tracks'][:, self._row, self._column], np.float32)
            + self._offset[None]
        )

    @cached_property
    def visible(self) -> np.ndarray:
        """(T, N) bool."""
        return np.asarray(self._gt['visible'][:, self._row, self._column])


def ground_truth_at_pixels(gt: dict[str, np.ndarray], uv: np.ndarray) -> GroundTruthAtPixels:
    return GroundTruthAtPixels(gt, uv)
