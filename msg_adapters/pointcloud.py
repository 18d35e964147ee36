"""sensor_msgs/PointCloud2 <-> numpy structured arrays, and RViz-style packed rgb."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header

# sensor_msgs/PointField datatype constants -> numpy scalar types
DATATYPES: dict[int, np.dtype] = {
    1: np.dtype(np.int8),
    2: np.dtype(np.uint8),
    3: np.dtype(np.int16),
    4: np.dtype(np.uint16),
    5: np.dtype(np.int32),
    6: np.dtype(np.uint32),
    7: np.dtype(np.float32),
    8: np.dtype(np.float64),
}
_DATATYPE_OF = {dtype: code for code, dtype in DATATYPES.items()}


def fields_dtype(fields: Any, point_step: int, bigendian: bool = False) -> np.dtype:
    """The structured dtype described by a list of PointField and a point_step."""
    names, formats, offsets = [], [], []
    order = '>' if bigendian else '<'
    for point_field in fields:
        try:
            scalar = DATATYPES[int(point_field.datatype)].newbyteorder(order)
        except KeyError:
            raise MessageConversionError(
                f'field {point_field.name!r} has unknown datatype {point_field.datatype}'
            ) from None
        count = int(point_field.count)
        names.append(point_field.name)
        formats.append(scalar if count == 1 else (scalar, (count,)))
        offsets.append(int(point_field.offset))
    try:
        dtype = np.dtype(
            {'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': int(point_step)}
        )
    except ValueError as error:
        raise MessageConversionError(f'inconsistent PointCloud2 layout: {error}') from None
    return dtype


def pointcloud_to_array(msg: Any) -> np.ndarray:
    """The points of a PointCloud2 as a structured array, (N,) if height is 1 else (H, W)."""
    dtype = fields_dtype(msg.fields, msg.point_step, bool(msg.is_bigendian))
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if row_step < width * point_step:
        raise MessageConversionError(
            f'row_step {row_step} is less than width * point_step = {width * point_step}'
        )
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    if buffer.size != row_step * height:
        raise MessageConversionError(
            f'data holds {buffer.size} bytes, row_step * height = {row_step * height}'
        )
    rows = buffer.reshape(height, row_step)[:, : width * point_step]
    points = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
    if msg.is_bigendian:
        points = points.astype(points.dtype.newbyteorder('='))
    return points[0] if height == 1 else points


def _point_fields(dtype: np.dtype, flavour: Flavour) -> list:
    fields = []
    for name in dtype.names:
        scalar, offset = dtype.fields[name][:2]
        base, count = scalar, 1
        if scalar.subdtype is not None:
            base, shape = scalar.subdtype
            count = int(np.prod(shape))
        code = _DATATYPE_OF.get(base.newbyteorder('='))
        if code is None:
            raise MessageConversionError(f'field {name!r} has unsupported dtype {base}')
        fields.append(
            flavour.new(
                'sensor_msgs/msg/PointField', name=name, offset=offset, datatype=code, count=count
            )
        )
    return fields


def array_to_pointcloud(
    points: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str,
    is_dense: bool | None = None,
    flavour: Flavour = ROSBAGS,
) -> Any:
    """A PointCloud2 of a structured array, (N,) or (H, W); offsets and padding are kept.

    ``is_dense`` defaults to whether no floating-point field holds a non-finite value.
    """
    points = np.asarray(points)
    if points.dtype.names is None:
        raise MessageConversionError('a PointCloud2 needs a structured array with named fields')
    grid = points.reshape(1, -1) if points.ndim == 1 else points
    if grid.ndim != 2:
        raise MessageConversionError(f'points must be (N,) or (H, W), got {points.shape}')
    little = grid.dtype.newbyteorder('<')
    grid = np.ascontiguousarray(grid, dtype=little)
    if is_dense is None:
        is_dense = all(
            np.isfinite(grid[name]).all()
            for name in grid.dtype.names
            if np.issubdtype(grid.dtype[name].base, np.floating)
        )
    height, width = grid.shape
    return flavour.new(
        'sensor_msgs/msg/PointCloud2',
        header=header(flavour, stamp_ns, frame_id),
        height=height,
        width=width,
        fields=_point_fields(little, flavour),
        is_bigendian=False,
        point_step=little.itemsize,
        row_step=little.itemsize * width,
        data=grid.reshape(-1).view(np.uint8),
        is_dense=bool(is_dense),
    )


def pack_rgb(colors: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB -> float32 whose bits are 0x00RRGGBB, the `rgb` field RViz reads."""
    colors = np.asarray(colors, dtype=np.uint8)
    packed = (
        (colors[..., 0].astype(np.uint32) << 16)
        | (colors[..., 1].astype(np.uint32) << 8)
        | colors[..., 2].astype(np.uint32)
    )
    return packed.view(np.float32)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """The inverse of pack_rgb: float32 (or uint32) packed 0x00RRGGBB -> (N, 3) uint8."""
    bits = np.ascontiguousarray(packed).view(np.uint32)
    return np.stack([(bits >> 16) & 0xFF, (bits >> 8) & 0xFF, bits & 0xFF], axis=-1).astype(
        np.uint8
    )
