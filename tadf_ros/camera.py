"""Pinhole camera intrinsics of rectified images, and their scaling (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """A rectified pinhole camera. ``p[0, 3] = -fx * baseline`` for a right camera (REP-104)."""

    width: int
    height: int
    k: np.ndarray
    p: np.ndarray
    d: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = 'plumb_bob'

    @classmethod
    def pinhole(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        baseline_m: float = 0.0,
    ) -> CameraIntrinsics:
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        p = np.hstack([k, np.array([[-fx * baseline_m], [0.0], [0.0]])])
        return cls(width=int(width), height=int(height), k=k, p=p)

    @property
    def fx(self) -> float:
        return float(self.k[0, 0])

    @property
    def fy(self) -> float:
        return float(self.k[1, 1])

    @property
    def cx(self) -> float:
        return float(self.k[0, 2])

    @property
    def cy(self) -> float:
        return float(self.k[1, 2])

    @property
    def baseline_m(self) -> float:
        """Stereo baseline from ``p[0, 3]``; 0 for a left (or monocular) camera."""
        return float(-self.p[0, 3] / self.p[0, 0])


def scaled_intrinsics(intrinsics: CameraIntrinsics, scale: float) -> CameraIntrinsics:
    """The intrinsics of the image resized by ``scale`` (pixel centres kept)."""
    width = max(1, round(intrinsics.width * scale))
    height = max(1, round(intrinsics.height * scale))
    sx, sy = width / intrinsics.width, height / intrinsics.height
    return CameraIntrinsics.pinhole(
        width,
        height,
        intrinsics.fx * sx,
        intrinsics.fy * sy,
        (intrinsics.cx + 0.5) * sx - 0.5,
        (intrinsics.cy + 0.5) * sy - 0.5,
    )
