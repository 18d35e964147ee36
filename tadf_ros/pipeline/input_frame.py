"""One synchronised set of inputs, decoded and checked: what both pipelines consume."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.camera import CameraIntrinsics


@dataclass(frozen=True)
class InputFrame:
    stamp_ns: int
    frame_id: str
    rgb: np.ndarray  # (H, W, 3) uint8
    excluded: np.ndarray  # (H, W) bool, True = tool / not tissue
    intrinsics: CameraIntrinsics | None = None
    depth_m: np.ndarray | None = None  # (H, W) float32, NaN invalid
    right_rgb: np.ndarray | None = None
    right_intrinsics: CameraIntrinsics | None = None
    displacement: np.ndarray | None = None  # (H, W, 2) float32 px
    camera_pose: np.ndarray | None = None  # (4, 4) fixed frame <- left camera optical frame

    @property
    def shape(self) -> tuple[int, int]:
        return self.rgb.shape[:2]
