"""Decoding a synchronised set of input messages into an InputFrame (rclpy or rosbags
messages alike), with a named cause for every set that must be skipped."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters import (
    MessageConversionError,
    camera_info_to_intrinsics,
    compressed_depth_to_depth_m,
    compressed_image_to_mask,
    compressed_image_to_rgb8,
    image_to_array,
    image_to_depth_m,
    image_to_mask,
    image_to_rgb8,
    msgtype_of,
    pose_stamped_to_matrix,
    stamp_ns,
)
from tadf_ros.contract import COMPRESSED_IMAGE
from tadf_ros.errors import InputError
from tadf_ros.pipeline.input_frame import InputFrame


def _same_size(name: str, array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if array.shape[:2] != shape:
        raise InputError(
            'size_mismatch',
            f'{name} is {array.shape[1]} x {array.shape[0]}, the '
            f'left image is {shape[1]} x {shape[0]}',
        )
    return array


def _compressed(message: Any) -> bool:
    return msgtype_of(message) == COMPRESSED_IMAGE


def _rgb(message: Any) -> np.ndarray:
    return compressed_image_to_rgb8(message) if _compressed(message) else image_to_rgb8(message)


def decode(messages: dict[str, Any]) -> InputFrame:
    """Decode a synchronised set (keys of STREAMS) into an InputFrame, or raise InputError."""
    image = messages['image']
    try:
        rgb = _rgb(image)
    except MessageConversionError as error:
        raise InputError(f'image_{error.cause}', f'left image: {error}') from None
    shape = rgb.shape[:2]
    fields: dict[str, Any] = {}
    if 'camera_info' in messages:
        try:
            intrinsics = camera_info_to_intrinsics(messages['camera_info'])
        except MessageConversionError as error:
            raise InputError('camera_info', f'left camera_info: {error}') from None
        if (intrinsics.height, intrinsics.width) != shape:
            raise InputError(
                'size_mismatch',
                f'camera_info is {intrinsics.width} x '
                f'{intrinsics.height}, the image {shape[1]} x {shape[0]}',
            )
        fields['intrinsics'] = intrinsics
    if 'mask' in messages:
        try:
            excluded = _same_size(
                'mask',
                (compressed_image_to_mask if _compressed(messages['mask']) else image_to_mask)(
                    messages['mask']
                ),
                shape,
            )
        except MessageConversionError as error:
            raise InputError(f'mask_{error.cause}', f'mask: {error}') from None
    else:
        excluded = np.zeros(shape, bool)
    if excluded.all():
        raise InputError('mask_all_excluded', 'the mask excludes every pixel')
    if 'depth' in messages:
        try:
            depth = _same_size(
                'depth',
                (
                    compressed_depth_to_depth_m
                    if _compressed(messages['depth'])
                    else image_to_depth_m
                )(messages['depth']),
                shape,
            )
        except MessageConversionError as error:
            raise InputError(f'depth_{error.cause}', f'depth: {error}') from None
        fields['depth_m'] = depth
    if 'right_image' in messages:
        try:
            fields['right_rgb'] = _same_size('right image', _rgb(messages['right_image']), shape)
        except MessageConversionError as error:
            raise InputError(f'image_{error.cause}', f'right image: {error}') from None
    if 'right_camera_info' in messages:
        try:
            fields['right_intrinsics'] = camera_info_to_intrinsics(messages['right_camera_info'])
        except MessageConversionError as error:
            raise InputError('camera_info', f'right camera_info: {error}') from None
    if 'displacement' in messages:
        message = messages['displacement']
        if message.encoding != '32FC2':
            raise InputError(
                'displacement_encoding', f'displacement must be 32FC2, got {message.encoding!r}'
            )
        fields['displacement'] = _same_size('displacement', image_to_array(message), shape)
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
