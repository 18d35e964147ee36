"""`deformation.npz`, the exported deformation every evaluation reads (see CONTRACT.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tadf_ros.errors import SequenceError


@dataclass(frozen=True)
class DeformationExport:
    uv: np.ndarray  # float32 (N, 2) reference pixels
    x_ref: np.ndarray  # float32 (N, 3) metres, camera frame
    frame_index: np.ndarray  # int32 (T,)
    stamp_ns: np.ndarray  # int64 (T,)
    delta: np.ndarray  # float32 (T, N, 3) metres, NaN where not estimated
    method: str
    causal: bool
    sigma: np.ndarray | None = None  # float32 (T, N) expected position error (m), NaN unknown
    # float32 (T, N, 3) the published positions (m), where they are not x_ref + delta
    position: np.ndarray | None = None

    def __post_init__(self) -> None:
        count, frames = len(self.uv), len(self.frame_index)
        shapes = {
            'uv': (self.uv.shape, (count, 2)),
            'x_ref': (self.x_ref.shape, (count, 3)),
            'stamp_ns': (self.stamp_ns.shape, (frames,)),
            'delta': (self.delta.shape, (frames, count, 3)),
        }
        if self.sigma is not None:
            shapes['sigma'] = (self.sigma.shape, (frames, count))
        if self.position is not None:
            shapes['position'] = (self.position.shape, (frames, count, 3))
        for name, (actual, expected) in shapes.items():
            if tuple(actual) != expected:
                raise SequenceError(
                    f'deformation export: {name} is {tuple(actual)}, expected {expected}'
                )

    def save(self, path: Path | str) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            'uv': self.uv.astype(np.float32),
            'x_ref': self.x_ref.astype(np.float32),
            'frame_index': self.frame_index.astype(np.int32),
            'stamp_ns': self.stamp_ns.astype(np.int64),
            'delta': self.delta.astype(np.float32),
            'method': np.array(self.method),
            'causal': np.array(bool(self.causal)),
        }
        if self.sigma is not None:
            arrays['sigma'] = self.sigma.astype(np.float32)
        if self.position is not None:
            arrays['position'] = self.position.astype(np.float32)
        np.savez(path, allow_pickle=False, **arrays)
        return path

    @classmethod
    def load(cls, path: Path | str) -> DeformationExport:
        with np.load(path, allow_pickle=False) as data:
            return cls(
                uv=data['uv'],
                x_ref=data['x_ref'],
                frame_index=data['frame_index'],
                stamp_ns=data['stamp_ns'],
                delta=data['delta'],
                method=str(data['method']),
                causal=bool(data['causal']),
                sigma=data['sigma'] if 'sigma' in data.files else None,
                position=data['position'] if 'position' in data.files else None,
            )

    @property
    def positions(self) -> np.ndarray:
        """(T, N, 3) each point's published position: ``position`` where given, else
        x_ref + delta."""
        if self.position is not None:
            return self.position.astype(np.float64)
        return self.x_ref[None].astype(np.float64) + self.delta
