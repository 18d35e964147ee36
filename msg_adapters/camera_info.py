"""sensor_msgs/CameraInfo <-> pinhole intrinsics (K, P, distortion, stereo baseline)."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header
from tadf_ros.camera import CameraIntrinsics


def camera_info_to_intrinsics(msg: Any) -> CameraIntrinsics:
    """Intrinsics of the rectified images of a CameraInfo: the left 3 x 3 of P (K describes the
    raw camera; used only where P is all zero), of the image the driver sends: its region of
    interest (``roi``, when it has a size) and ``binning_x`` / ``binning_y`` applied as
    image_geometry does; rejects an uncalibrated one."""
    k = np.array(msg.k, dtype=np.float64).reshape(3, 3)  # a copy: the message stays as it is
    p = np.array(msg.p, dtype=np.float64).reshape(3, 4)
    if p[0, 0] > 0 and p[1, 1] > 0:
        k = p[:, :3].copy()
    elif k[0, 0] > 0 and k[1, 1] > 0:
        p = np.hstack([k, np.zeros((3, 1))])
    else:
        raise MessageConversionError(
            'camera_info is uncalibrated (neither P nor K has a positive focal length)'
        )
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise MessageConversionError(f'camera_info has no image size ({msg.width} x {msg.height})')
    width, height = int(msg.width), int(msg.height)
    roi = getattr(msg, 'roi', None)
    if roi is not None and int(roi.width) > 0 and int(roi.height) > 0:
        width, height = int(roi.width), int(roi.height)
        for matrix in (k, p):
            matrix[0, 2] -= int(roi.x_offset)
            matrix[1, 2] -= int(roi.y_offset)
    binning = (max(1, int(getattr(msg, 'binning_x', 0))), max(1, int(getattr(msg, 'binning_y', 0))))
    if binning != (1, 1):
        width, height = width // binning[0], height // binning[1]
        for matrix in (k, p):
            matrix[0] /= binning[0]
            matrix[1] /= binning[1]
    return CameraIntrinsics(
        width=width,
        height=height,
        k=k,
        p=p,
        d=np.asarray(msg.d, dtype=np.float64).copy(),
        distortion_model=str(msg.distortion_model),
    )


def intrinsics_to_camera_info(
    intrinsics: CameraIntrinsics, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """A CameraInfo of rectified images (R = identity) for ``intrinsics``."""
    return flavour.new(
        'sensor_msgs/msg/CameraInfo',
        header=header(flavour, stamp_ns, frame_id),
        height=intrinsics.height,
        width=intrinsics.width,
        distortion_model=intrinsics.distortion_model,
        d=np.asarray(intrinsics.d, dtype=np.float64),
        k=intrinsics.k.astype(np.float64).reshape(9),
        r=np.eye(3).reshape(9),
        p=intrinsics.p.astype(np.float64).reshape(12),
    )
