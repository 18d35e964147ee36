"""Pinhole camera intrinsics of rectified images, their scaling, and the calibration of a raw
camera (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tadf_ros.errors import ConfigError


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


# CameraInfo.distortion_model values (sensor_msgs/distortion_models.hpp) OpenCV can undo
PINHOLE_MODELS = ('plumb_bob', 'rational_polynomial')
FISHEYE_MODEL = 'equidistant'


@dataclass(frozen=True)
class RawCamera:
    """A camera as its CameraInfo describes its raw images: K and D of the raw image, R the
    rotation from the raw camera to the rectified one, P (3 x 4) the rectified camera."""

    width: int
    height: int
    k: np.ndarray
    d: np.ndarray
    r: np.ndarray = field(default_factory=lambda: np.eye(3))
    p: np.ndarray | None = None  # None: P = [K | 0]
    distortion_model: str = 'plumb_bob'

    @property
    def rectified_matrix(self) -> np.ndarray:
        """P (3 x 4)."""
        return np.hstack([self.k, np.zeros((3, 1))]) if self.p is None else self.p

    @property
    def is_rectified(self) -> bool:
        """Whether its images are rectified already (image_rect): no distortion, R the
        identity and K the left 3 x 3 of P."""
        return (
            not np.any(self.d)
            and np.allclose(self.r, np.eye(3), atol=1e-9)
            and np.allclose(self.k, self.rectified_matrix[:, :3], rtol=1e-9, atol=1e-9)
        )

    def key(self) -> bytes:
        """The calibration as bytes (what a rectifier is cached by)."""
        parts = [np.asarray(a, np.float64) for a in (self.k, self.d, self.r, self.rectified_matrix)]
        header = f'{self.width}x{self.height}:{self.distortion_model}:'.encode()
        return header + b''.join(part.tobytes() for part in parts)

    def distortion_coefficients(self) -> np.ndarray:
        """D as OpenCV takes it for this model (ConfigError for a model it cannot undo)."""
        d = np.asarray(self.d, np.float64).ravel()
        if self.distortion_model == FISHEYE_MODEL:
            if len(d) != 4:
                raise ConfigError(f'equidistant distortion needs 4 coefficients, got {len(d)}')
            return d
        if self.distortion_model not in PINHOLE_MODELS and np.any(d):
            raise ConfigError(
                f'distortion model {self.distortion_model!r} cannot be rectified: '
                f'{", ".join((*PINHOLE_MODELS, FISHEYE_MODEL))} can'
            )
        return d
