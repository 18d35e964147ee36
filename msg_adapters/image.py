"""sensor_msgs/Image <-> numpy arrays (H x W or H x W x C), honouring step and endianness."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header

# encoding -> (numpy scalar type, channels)
ENCODINGS: dict[str, tuple[type, int]] = {
    'rgb8': (np.uint8, 3),
    'bgr8': (np.uint8, 3),
    'rgba8': (np.uint8, 4),
    'bgra8': (np.uint8, 4),
    'mono8': (np.uint8, 1),
    '8UC1': (np.uint8, 1),
    '16UC1': (np.uint16, 1),
    'mono16': (np.uint16, 1),
    '32FC1': (np.float32, 1),
    '32FC2': (np.float32, 2),
}


def _layout(encoding: str) -> tuple[np.dtype, int]:
    try:
        scalar, channels = ENCODINGS[encoding]
    except KeyError:
        raise MessageConversionError(
            f'unsupported image encoding {encoding!r} (supported: {", ".join(ENCODINGS)})'
        ) from None
    return np.dtype(scalar), channels


def image_to_array(msg: Any) -> np.ndarray:
    """Pixels of an Image as (H, W) for one channel, else (H, W, C), native byte order.

    The result may be a read-only view of the message buffer.
    """
    dtype, channels = _layout(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * dtype.itemsize
    if height == 0 or width == 0:
        raise MessageConversionError(f'empty image ({width} x {height})', 'empty')
    if step < row_bytes:
        raise MessageConversionError(
            f'step {step} is less than width * pixel size = {row_bytes} for {msg.encoding}',
            'layout',
        )
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    if buffer.size != step * height:
        raise MessageConversionError(
            f'data holds {buffer.size} bytes, step * height = {step * height}',
            'short' if buffer.size < step * height else 'layout',
        )
    rows = buffer.reshape(height, step)[:, :row_bytes]
    order = '>' if msg.is_bigendian else '<'
    pixels = np.ascontiguousarray(rows).view(dtype.newbyteorder(order))
    if dtype.itemsize > 1 and (order == '>') != (sys.byteorder == 'big'):
        pixels = pixels.astype(dtype.newbyteorder('='))
    shape = (height, width) if channels == 1 else (height, width, channels)
    return pixels.reshape(shape)


def array_to_image(
    array: np.ndarray, encoding: str, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """An Image of ``encoding`` holding ``array`` (dtype and channels must match it)."""
    dtype, channels = _layout(encoding)
    array = np.asarray(array)
    expected_ndim = 2 if channels == 1 else 3
    if array.ndim == 3 and channels == 1 and array.shape[2] == 1:
        array = array[:, :, 0]
    if array.ndim != expected_ndim or (channels > 1 and array.shape[2] != channels):
        raise MessageConversionError(
            f'{encoding} needs an array of shape (H, W{"" if channels == 1 else f", {channels}"})'
            f', got {array.shape}'
        )
    if array.dtype != dtype:
        raise MessageConversionError(f'{encoding} needs dtype {dtype}, got {array.dtype}')
    height, width = array.shape[:2]
    data = np.ascontiguousarray(array, dtype=dtype.newbyteorder('<')).reshape(-1).view(np.uint8)
    return flavour.new(
        'sensor_msgs/msg/Image',
        header=header(flavour, stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=width * channels * dtype.itemsize,
        data=data,
    )


COLOUR_ENCODINGS = ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8', '8UC1', 'mono16')


def image_to_rgb8(msg: Any) -> np.ndarray:
    """A colour or grey Image (COLOUR_ENCODINGS; alpha dropped, mono16 scaled to 8 bits) as an
    (H, W, 3) uint8 RGB array."""
    if msg.encoding not in COLOUR_ENCODINGS:
        raise MessageConversionError(
            f'colour image must be one of {", ".join(COLOUR_ENCODINGS)}, got {msg.encoding!r}'
        )
    pixels = image_to_array(msg)
    if msg.encoding == 'mono16':
        pixels = (pixels >> 8).astype(np.uint8)
    if pixels.ndim == 2:
        return np.repeat(pixels[:, :, None], 3, axis=2)
    if msg.encoding in ('bgr8', 'bgra8'):
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.ascontiguousarray(pixels[:, :, :3])


def image_to_depth_m(msg: Any) -> np.ndarray:
    """A REP-118 depth Image as float32 metres, NaN where invalid (0 mm or non-finite)."""
    if msg.encoding == '32FC1':
        depth = np.array(image_to_array(msg), dtype=np.float32)
        depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
        return depth
    if msg.encoding in ('16UC1', 'mono16'):
        millimetres = image_to_array(msg)
        depth = millimetres.astype(np.float32) / 1000.0
        depth[millimetres == 0] = np.nan
        return depth
    raise MessageConversionError(
        f'depth image must be 32FC1 (metres) or 16UC1 (millimetres), got {msg.encoding!r}'
    )


def image_to_mask(msg: Any) -> np.ndarray:
    """A mono8 mask Image as a bool array, True where excluded (pixel value 255)."""
    if msg.encoding not in ('mono8', '8UC1'):
        raise MessageConversionError(f'mask image must be mono8, got {msg.encoding!r}')
    return image_to_array(msg) == 255
