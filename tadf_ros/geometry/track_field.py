"""P̂_t, a frame's displacement field (px), read where its consumers need it: at the points'
reference pixels (the fit, `direct`), on a lattice of whole pixels (a training frame) or whole
(the model's track lookup).

A dense field is one form (``DenseTrackField``); the key-point grid the field is interpolated
from is the other (``tracking.interpolation.GridTrackField``: what the deformation node has
from `tracking/keypoints`), which interpolates only the pixels asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tadf_ros.geometry.pinhole import sample_bilinear


class TrackField(Protocol):
    def at(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) float64 at (N, 2) pixels: ``sample_bilinear`` of the dense field."""
        ...

    def on_lattice(self, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(len(rows), len(columns), 2) float32: the field at the whole pixels of ``columns``
        x ``rows`` (int)."""
        ...

    @property
    def dense(self) -> np.ndarray:
        """(H, W, 2) float32, NaN unknown."""
        ...


@dataclass(frozen=True)
class DenseTrackField:
    field: np.ndarray  # (H, W, 2) float32 px, NaN unknown

    def at(self, uv: np.ndarray) -> np.ndarray:
        return sample_bilinear(self.field, uv)

    def on_lattice(self, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return self.field.take(rows, axis=0).take(columns, axis=1)

    @property
    def dense(self) -> np.ndarray:
        return self.field
