"""sensor_msgs/CameraInfo <-> pinhole intrinsics (K, P, distortion, stereo baseline)."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header
from tadf_ros.camera import CameraIntrinsics, RawCamera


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


def camera_info_to_raw_camera(msg: Any) -> RawCamera:
    """The calibration of a CameraInfo's raw images (K, D, R, P as given: what rectifies
    them); the whole image only (a raw camera's ``roi`` or binning is refused)."""
    k = np.array(msg.k, dtype=np.float64).reshape(3, 3)
    p = np.array(msg.p, dtype=np.float64).reshape(3, 4)
    r = np.array(msg.r, dtype=np.float64).reshape(3, 3)
    camera = RawCamera(
        width=int(msg.width),
        height=int(msg.height),
        k=k if k[0, 0] > 0 else p[:, :3].copy(),
        d=np.asarray(msg.d, dtype=np.float64).copy(),
        r=r if np.any(r) else np.eye(3),  # an all-zero R: the driver left it unset
        p=p if p[0, 0] > 0 else None,
        distortion_model=str(msg.distortion_model),
    )
    roi = getattr(msg, 'roi', None)
    cropped = roi is not None and int(roi.width) > 0 and int(roi.height) > 0
    binned = max(int(getattr(msg, 'binning_x', 0)), int(getattr(msg, 'binning_y', 0))) > 1
    if (cropped or binned) and not camera.is_rectified:
        raise MessageConversionError(
            'camera_info of raw images with a roi or binning: rectifying those is not supported'
        )
    return camera


def _camera_info(
    flavour: Flavour,
    stamp_ns: int,
    frame_id: str,
    size: tuple[int, int],
    distortion: tuple[str, np.ndarray],
    k: np.ndarray,
    r: np.ndarray,
    p: np.ndarray,
) -> Any:
    width, height = size
    model, d = distortion
    # copies: the message must not share its arrays with the camera it describes
    return flavour.new(
        'sensor_msgs/msg/CameraInfo',
        header=header(flavour, stamp_ns, frame_id),
        height=height,
        width=width,
        distortion_model=model,
        d=np.array(d, dtype=np.float64),
        k=np.array(k, np.float64).reshape(9),
        r=np.array(r, np.float64).reshape(9),
        p=np.array(p, np.float64).reshape(12),
    )


def raw_camera_to_camera_info(
    camera: RawCamera, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """The CameraInfo of a raw camera's images (its K, D, R and P)."""
    return _camera_info(
        flavour,
        stamp_ns,
        frame_id,
        (camera.width, camera.height),
        (camera.distortion_model, camera.d),
        camera.k,
        camera.r,
        camera.rectified_matrix,
    )


def intrinsics_to_camera_info(
    intrinsics: CameraIntrinsics, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """A CameraInfo of rectified images (R = identity) for ``intrinsics``."""
    return _camera_info(
        flavour,
        stamp_ns,
        frame_id,
        (intrinsics.width, intrinsics.height),
        (intrinsics.distortion_model, intrinsics.d),
        intrinsics.k,
        np.eye(3),
        intrinsics.p,
    )
