"""sensor_msgs/CompressedImage <-> numpy arrays: image_transport's ``compressed`` (jpeg, png)
and compressed_depth_image_transport's ``compressedDepth`` (12-byte header + 16-bit PNG)."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header

COMPRESSED_FORMATS = ('jpeg', 'png')
# compressedDepth: int32 format, float32 depthParam[2] (the quantisation of 32FC1 depth)
DEPTH_HEADER = struct.Struct('<iff')
DEPTH_ENCODINGS = ('16UC1', '32FC1')
# compressed_depth_image_transport's defaults for 32FC1: inverse depth quantised to 16 bits
DEPTH_MAX_M = 10.0
DEPTH_QUANTIZATION = 100.0


def _encode(array: np.ndarray, extension: str, options: list[int]) -> np.ndarray:
    import cv2

    ok, encoded = cv2.imencode(extension, array, options)
    if not ok:
        raise MessageConversionError(f'{extension[1:]} encoding failed')
    return np.asarray(encoded, np.uint8).reshape(-1)


def _decode(data: Any, flags: int, what: str) -> np.ndarray:
    import cv2

    buffer = np.frombuffer(bytes(data) if isinstance(data, list) else data, np.uint8)
    if buffer.size == 0:
        raise MessageConversionError(f'{what}: no data')
    pixels = cv2.imdecode(buffer, flags)
    if pixels is None:
        raise MessageConversionError(
            f'{what}: the data ({buffer.size} bytes) is not an image cv2 can decode'
        )
    return pixels


def array_to_compressed_image(
    array: np.ndarray,
    fmt: str = 'jpeg',
    *,
    stamp_ns: int,
    frame_id: str,
    jpeg_quality: int = 90,
    flavour: Flavour = ROSBAGS,
) -> Any:
    """A CompressedImage (``fmt`` jpeg or png) of an (H, W, 3) uint8 RGB or (H, W) uint8
    array."""
    import cv2

    if fmt not in COMPRESSED_FORMATS:
        raise MessageConversionError(f'format must be one of {COMPRESSED_FORMATS}, got {fmt!r}')
    if array.dtype != np.uint8 or not (
        array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)
    ):
        raise MessageConversionError(
            f'{fmt} needs an (H, W, 3) or (H, W) uint8 array, got {array.shape} {array.dtype}'
        )
    pixels = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    options = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == 'jpeg' else []
    return flavour.new(
        'sensor_msgs/msg/CompressedImage',
        header=header(flavour, stamp_ns, frame_id),
        format=fmt,
        data=_encode(pixels, '.jpg' if fmt == 'jpeg' else '.png', options),
    )


def compressed_image_to_rgb8(msg: Any) -> np.ndarray:
    """An (H, W, 3) uint8 RGB array of a jpeg or png CompressedImage (grey is repeated)."""
    import cv2

    if hasattr(cv2, 'IMREAD_COLOR_RGB'):  # OpenCV 4.10 on: decoded straight into RGB order
        return _decode(msg.data, cv2.IMREAD_COLOR_RGB, 'compressed image')
    return cv2.cvtColor(_decode(msg.data, cv2.IMREAD_COLOR, 'compressed image'), cv2.COLOR_BGR2RGB)


def compressed_image_to_mask(msg: Any) -> np.ndarray:
    """A bool mask of a compressed mono mask, True where excluded. A png keeps 255 exact; a
    jpeg blurs it, so values above 127 count as excluded."""
    import cv2

    return _decode(msg.data, cv2.IMREAD_GRAYSCALE, 'compressed mask') > 127


def _depth_encoding(fmt: str) -> str:
    encoding, _, transport = fmt.partition(';')
    encoding = encoding.strip()
    if 'compresseddepth' not in transport.lower() or encoding not in DEPTH_ENCODINGS:
        raise MessageConversionError(
            f'compressedDepth format must be "16UC1; compressedDepth '
            f'png" or "32FC1; compressedDepth png", got {fmt!r}'
        )
    if 'rvl' in transport.lower():
        raise MessageConversionError(f'compressedDepth rvl is not supported (png only): {fmt!r}')
    return encoding


def depth_to_compressed_depth(
    depth_m: np.ndarray,
    encoding: str = '16UC1',
    *,
    stamp_ns: int,
    frame_id: str,
    flavour: Flavour = ROSBAGS,
) -> Any:
    """A compressedDepth CompressedImage of float depth in metres (NaN or <= 0 = invalid):
    16UC1 holds whole millimetres, 32FC1 the quantised inverse depth (valid up to 10 m)."""
    if encoding not in DEPTH_ENCODINGS:
        raise MessageConversionError(
            f'depth encoding must be one of {DEPTH_ENCODINGS}, got {encoding!r}'
        )
    depth = np.asarray(depth_m, np.float64)
    if depth.ndim != 2:
        raise MessageConversionError(f'depth must be (H, W), got {depth.shape}')
    valid = np.isfinite(depth) & (depth > 0)
    if encoding == '16UC1':
        params = (0.0, 0.0)
        values = np.where(valid, np.clip(np.round(depth * 1000.0), 0, 65535), 0)
    else:
        quant_a = DEPTH_QUANTIZATION * (DEPTH_MAX_M + 1.0)
        quant_b = 1.0 - quant_a / DEPTH_MAX_M
        params = (quant_a, quant_b)
        valid &= depth <= DEPTH_MAX_M
        values = np.where(valid, quant_a / np.where(valid, depth, 1.0) + quant_b, 0)
    png = _encode(values.astype(np.uint16), '.png', [])
    data = np.concatenate([np.frombuffer(DEPTH_HEADER.pack(0, *params), np.uint8), png])
    return flavour.new(
        'sensor_msgs/msg/CompressedImage',
        header=header(flavour, stamp_ns, frame_id),
        format=f'{encoding}; compressedDepth png',
        data=data,
    )


def compressed_depth_to_depth_m(msg: Any) -> np.ndarray:
    """Float32 metres (NaN where invalid) of a compressedDepth CompressedImage."""
    import cv2

    encoding = _depth_encoding(msg.format)
    data = np.frombuffer(bytes(msg.data) if isinstance(msg.data, list) else msg.data, np.uint8)
    if data.size <= DEPTH_HEADER.size:
        raise MessageConversionError(
            f'compressedDepth holds {data.size} bytes, less than its '
            f'{DEPTH_HEADER.size}-byte header and a PNG'
        )
    _, quant_a, quant_b = DEPTH_HEADER.unpack(data[: DEPTH_HEADER.size].tobytes())
    values = _decode(data[DEPTH_HEADER.size :], cv2.IMREAD_UNCHANGED, 'compressedDepth')
    if values.dtype != np.uint16 or values.ndim != 2:
        raise MessageConversionError(
            f'compressedDepth PNG must be 16-bit grey, got {values.dtype} with shape {values.shape}'
        )
    invalid = values == 0
    if encoding == '16UC1':
        depth = values.astype(np.float32) / 1000.0
    else:
        with np.errstate(divide='ignore', invalid='ignore'):
            depth = (quant_a / (values.astype(np.float64) - quant_b)).astype(np.float32)
        invalid |= ~np.isfinite(depth) | (depth <= 0)
    depth[invalid] = np.nan
    return depth
