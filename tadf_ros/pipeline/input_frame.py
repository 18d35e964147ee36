"""One synchronised set of inputs, decoded and checked: what both pipelines consume."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import InputError
from tadf_ros.geometry.track_field import TrackField


@dataclass(frozen=True)
class InputFrame:
    stamp_ns: int
    frame_id: str
    rgb: np.ndarray  # (H, W, 3) uint8
    excluded: np.ndarray  # (H, W) bool, True = tool / not tissue
    intrinsics: CameraIntrinsics | None = None
    depth_m: np.ndarray | None = None  # (H, W) float32, NaN invalid
    # (H, W) float32 m: the depth's stated error, where its source states one (stereo)
    depth_error_m: np.ndarray | None = None
    right_rgb: np.ndarray | None = None
    right_intrinsics: CameraIntrinsics | None = None
    displacement: TrackField | None = None  # P̂_t (px)
    camera_pose: np.ndarray | None = None  # (4, 4) fixed frame <- left camera optical frame

    @property
    def shape(self) -> tuple[int, int]:
        return self.rgb.shape[:2]

    @property
    def camera(self) -> CameraIntrinsics:
        """The left intrinsics; InputError where the frame has none."""
        if self.intrinsics is None:
            raise InputError('camera_info', 'the frame has no camera_info')
        return self.intrinsics

    @property
    def depth(self) -> np.ndarray:
        """The depth (m); InputError where the frame has none."""
        if self.depth_m is None:
            raise InputError('depth_invalid', 'the frame has no depth')
        return self.depth_m

    @property
    def tracks(self) -> TrackField:
        """The displacement P̂_t (px); InputError where the frame has none."""
        if self.displacement is None:
            raise InputError('displacement', 'the frame has no displacement')
        return self.displacement
