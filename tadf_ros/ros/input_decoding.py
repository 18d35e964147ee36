"""Decoding a synchronised set of input messages into an InputFrame (rclpy or rosbags
messages alike), with a named cause for every set that must be skipped."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from msg_adapters import (
    MessageConversionError,
    any_image_to_depth_m,
    any_image_to_mask,
    any_image_to_rgb8,
    camera_info_to_intrinsics,
    camera_info_to_raw_camera,
    pointcloud_to_array,
    pose_stamped_to_matrix,
    stamp_ns,
)
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import ConfigError, InputError
from tadf_ros.geometry.rectification import Rectifier, Rectifiers
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.tracking.interpolation import GridTrackField, keypoint_field


def _same_size(name: str, array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if array.shape[:2] != shape:
        raise InputError(
            'size_mismatch',
            f'{name} is {array.shape[1]} x {array.shape[0]}, the '
            f'left image is {shape[1]} x {shape[0]}',
        )
    return array


def _keypoint_field(message: Any, shape: tuple[int, int]) -> GridTrackField:
    """P̂_t from the tracker's key points, interpolated as the tracker interpolates
    tracking/displacement (which is 100 times the size: 2.6 MB a 640 x 512 frame), at only
    the pixels the frame's work reads."""
    try:
        points = pointcloud_to_array(message).reshape(-1)
    except MessageConversionError as error:
        raise InputError('keypoints_layout', f'keypoints: {error}') from None
    names = points.dtype.names or ()
    missing = [name for name in ('u0', 'v0', 'u', 'v', 'visibility') if name not in names]
    if missing:
        raise InputError('keypoints_layout', f'keypoints lack the fields {", ".join(missing)}')
    height, width = shape
    if len(points) and (points['u0'].max() > width - 1 or points['v0'].max() > height - 1):
        raise InputError(
            'size_mismatch',
            f'the key points reach ({points["u0"].max():.0f}, {points["v0"].max():.0f}), '
            f'outside the left image of {width} x {height}',
        )
    try:
        return keypoint_field(
            np.stack([points['u0'], points['v0']], -1),
            np.stack([points['u'], points['v']], -1),
            points['visibility'] > 0.5,
            width,
            height,
        )
    except ValueError as error:
        raise InputError('keypoints_layout', f'keypoints: {error}') from None


def _rectifier(
    messages: dict[str, Any], key: str, rectifiers: Rectifiers | None
) -> tuple[CameraIntrinsics | None, Rectifier | None]:
    """The intrinsics of a camera_info stream's (rectified) images, and the rectifier of its
    raw images (None: rectified already, or rectifying is off)."""
    if key not in messages:
        return None, None
    side = 'right' if key.startswith('right') else 'left'
    try:
        intrinsics = camera_info_to_intrinsics(messages[key])
        rectifier = (
            None
            if rectifiers is None
            else rectifiers.for_camera(camera_info_to_raw_camera(messages[key]))
        )
    except (MessageConversionError, ConfigError) as error:
        raise InputError('camera_info', f'{side} camera_info: {error}') from None
    if rectifier is not None:
        intrinsics = replace(intrinsics, d=np.zeros_like(intrinsics.d))
    return intrinsics, rectifier


def decode(messages: dict[str, Any], rectifiers: Rectifiers | None = None) -> InputFrame:
    """Decode a synchronised set (keys of STREAMS) into an InputFrame, or raise InputError.
    With ``rectifiers``, images whose camera_info says they are raw (distortion, a rotation
    R, K other than P) are rectified with it, as image_proc does, and so are their mask and
    depth; the rectified pixels that see outside the raw image are excluded."""
    image = messages['image']
    try:
        rgb = any_image_to_rgb8(image)
    except MessageConversionError as error:
        raise InputError(f'image_{error.cause}', f'left image: {error}') from None
    shape = rgb.shape[:2]
    fields: dict[str, Any] = {}
    intrinsics, rectifier = _rectifier(messages, 'camera_info', rectifiers)
    if intrinsics is not None:
        if (intrinsics.height, intrinsics.width) != shape:
            raise InputError(
                'size_mismatch',
                f'camera_info is {intrinsics.width} x '
                f'{intrinsics.height}, the image {shape[1]} x {shape[0]}',
            )
        fields['intrinsics'] = intrinsics
    if 'mask' in messages:
        try:
            excluded = _same_size('mask', any_image_to_mask(messages['mask']), shape)
        except MessageConversionError as error:
            raise InputError(f'mask_{error.cause}', f'mask: {error}') from None
    else:
        excluded = np.zeros(shape, bool)
    if rectifier is not None:
        rgb, excluded = rectifier.image(rgb), rectifier.mask(excluded)
    if excluded.all():
        raise InputError('mask_all_excluded', 'the mask excludes every pixel')
    if 'depth' in messages:
        try:
            depth = _same_size('depth', any_image_to_depth_m(messages['depth']), shape)
        except MessageConversionError as error:
            raise InputError(f'depth_{error.cause}', f'depth: {error}') from None
        fields['depth_m'] = depth if rectifier is None else rectifier.depth(depth)
    right_intrinsics, right_rectifier = _rectifier(messages, 'right_camera_info', rectifiers)
    if right_intrinsics is not None:
        fields['right_intrinsics'] = right_intrinsics
    if 'right_image' in messages:
        try:
            right = _same_size('right image', any_image_to_rgb8(messages['right_image']), shape)
        except MessageConversionError as error:
            raise InputError(f'image_{error.cause}', f'right image: {error}') from None
        fields['right_rgb'] = right if right_rectifier is None else right_rectifier.image(right)
    if 'keypoints' in messages:
        fields['displacement'] = _keypoint_field(messages['keypoints'], shape)
    if 'camera_pose' in messages:
        try:
            fields['camera_pose'] = pose_stamped_to_matrix(messages['camera_pose'])
        except MessageConversionError as error:
            raise InputError('camera_pose', f'camera/pose: {error}') from None
    return InputFrame(
        stamp_ns=stamp_ns(image),
        frame_id=image.header.frame_id,
        rgb=rgb,
        excluded=excluded,
        **fields,
    )
