"""sensor_msgs/CameraInfo <-> pinhole intrinsics (K, P, distortion, stereo baseline)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header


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
    def pinhole(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                baseline_m: float = 0.0) -> CameraIntrinsics:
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


def camera_info_to_intrinsics(msg: Any) -> CameraIntrinsics:
    """Intrinsics of a CameraInfo; rejects an uncalibrated one (K all zero)."""
    k = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    p = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise MessageConversionError('camera_info is uncalibrated (K has no positive focal length)')
    if p[0, 0] <= 0:
        p = np.hstack([k, np.zeros((3, 1))])
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise MessageConversionError(f'camera_info has no image size ({msg.width} x {msg.height})')
    return CameraIntrinsics(width=int(msg.width), height=int(msg.height), k=k, p=p,
                            d=np.asarray(msg.d, dtype=np.float64).copy(),
                            distortion_model=str(msg.distortion_model))


def intrinsics_to_camera_info(intrinsics: CameraIntrinsics, *, stamp_ns: int, frame_id: str,
                              flavour: Flavour = ROSBAGS) -> Any:
    """A CameraInfo of rectified images (R = identity) for ``intrinsics``."""
    return flavour.new(
        'sensor_msgs/msg/CameraInfo', header=header(flavour, stamp_ns, frame_id),
        height=intrinsics.height, width=intrinsics.width,
        distortion_model=intrinsics.distortion_model,
        d=np.asarray(intrinsics.d, dtype=np.float64),
        k=intrinsics.k.astype(np.float64).reshape(9),
        r=np.eye(3).reshape(9),
        p=intrinsics.p.astype(np.float64).reshape(12))
