"""Message construction for the two message worlds: rosbags dataclasses and rclpy classes.

Readers in this package only use attribute access and the buffer protocol, so they accept
messages of either kind. Builders need to know which class to instantiate: they take a
``Flavour``. ``ROSBAGS`` needs no ROS installation; ``RCLPY`` imports the rosidl classes lazily.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import cache
from typing import Any, Protocol

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

from msg_adapters.errors import MessageConversionError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

_BASE_DEFAULTS = {'string': '', 'bool': False, 'float32': 0.0, 'float64': 0.0}
_BASE_NUMPY = {
    'bool': np.bool_,
    'byte': np.uint8,
    'char': np.uint8,
    'int8': np.int8,
    'uint8': np.uint8,
    'int16': np.int16,
    'uint16': np.uint16,
    'int32': np.int32,
    'uint32': np.uint32,
    'int64': np.int64,
    'uint64': np.uint64,
    'float32': np.float32,
    'float64': np.float64,
}


class Flavour(Protocol):
    name: str

    def new(self, msgtype: str, **fields: Any) -> Any:
        """Build a message of ``msgtype`` (e.g. 'sensor_msgs/msg/Image'); unset fields default."""

    def serialize(self, msg: Any) -> bytes:
        """CDR bytes (with encapsulation header) of a message of this flavour."""


def _base_default(name: str) -> Any:
    return _BASE_DEFAULTS.get(name, 0)


def _field_default(node: tuple) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        return _base_default(detail[0])
    if kind == Nodetype.NAME:
        return _rosbags_default(detail)
    element, length = detail
    if kind == Nodetype.ARRAY and element[0] == Nodetype.BASE and element[1][0] != 'string':
        return np.zeros(length, dtype=_BASE_NUMPY[element[1][0]])
    if kind == Nodetype.ARRAY:
        return [_field_default(element) for _ in range(length)]
    if element[0] == Nodetype.BASE and element[1][0] in _BASE_NUMPY:
        return np.zeros(0, dtype=_BASE_NUMPY[element[1][0]])
    return []


def _rosbags_default(msgtype: str, **fields: Any) -> Any:
    try:
        _, fielddefs = TYPESTORE.fielddefs[msgtype]
    except KeyError:
        raise MessageConversionError(f'unknown message type {msgtype!r}') from None
    unknown = set(fields) - {name for name, _ in fielddefs}
    if unknown:
        raise MessageConversionError(f'{msgtype} has no field(s) {sorted(unknown)}')
    values = {
        name: fields[name] if name in fields else _field_default(node) for name, node in fielddefs
    }
    return TYPESTORE.types[msgtype](**values)


@dataclass(frozen=True)
class RosbagsFlavour:
    name: str = 'rosbags'

    def new(self, msgtype: str, **fields: Any) -> Any:
        return _rosbags_default(msgtype, **fields)

    def serialize(self, msg: Any) -> bytes:
        return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


@cache
def rclpy_class(msgtype: str) -> type:
    """The rosidl Python class of 'pkg/msg/Name' (or 'pkg/srv/Name')."""
    try:
        package, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise MessageConversionError(f'cannot import message type {msgtype!r} from rclpy') from None


def _rclpy_value(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    return value


@dataclass(frozen=True)
class RclpyFlavour:
    name: str = 'rclpy'

    def new(self, msgtype: str, **fields: Any) -> Any:
        return rclpy_class(msgtype)(**{k: _rclpy_value(v) for k, v in fields.items()})

    def serialize(self, msg: Any) -> bytes:
        from rclpy.serialization import serialize_message

        return serialize_message(msg)


ROSBAGS = RosbagsFlavour()
RCLPY = RclpyFlavour()


def msgtype_of(msg: Any) -> str:
    """'pkg/msg/Name' of a message of either flavour."""
    msgtype = getattr(msg, '__msgtype__', None)
    if msgtype:
        return msgtype
    package = type(msg).__module__.split('.')[0]
    return f'{package}/msg/{type(msg).__name__}'


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """A rosbags message from CDR bytes (numeric arrays come back as numpy views)."""
    return TYPESTORE.deserialize_cdr(data, msgtype)


def serialize(msg: Any) -> bytes:
    """CDR bytes of a message of either flavour."""
    if hasattr(msg, '__msgtype__'):
        return ROSBAGS.serialize(msg)
    return RCLPY.serialize(msg)


def header(flavour: Flavour, stamp_ns: int, frame_id: str) -> Any:
    """A std_msgs/Header for ``stamp_ns`` nanoseconds since the epoch."""
    if stamp_ns < 0:
        raise MessageConversionError(f'negative stamp {stamp_ns} ns')
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = flavour.new('builtin_interfaces/msg/Time', sec=sec, nanosec=nanosec)
    return flavour.new('std_msgs/msg/Header', stamp=stamp, frame_id=frame_id)


def stamp_ns(msg_header: Any) -> int:
    """Nanoseconds of a Header (or of a message that has one)."""
    stamp = getattr(msg_header, 'header', msg_header).stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
