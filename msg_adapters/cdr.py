"""A minimal little-endian CDR (XCDR1) writer and reader for messages built from numpy buffers.

Alignment is relative to the first byte after the 4-byte encapsulation header, as in ROS 2.
"""

from __future__ import annotations

import struct

import numpy as np

from msg_adapters.errors import MessageConversionError

ENCAPSULATION_LE = b'\x00\x01\x00\x00'


class CdrWriter:
    def __init__(self) -> None:
        self._chunks: list[bytes | memoryview] = []
        self._size = 0

    def _put(self, data: bytes | memoryview) -> None:
        self._chunks.append(data)
        self._size += len(data)

    def align(self, alignment: int) -> None:
        padding = -self._size % alignment
        if padding:
            self._put(b'\x00' * padding)

    def scalar(self, fmt: str, value: float | int | bool) -> None:
        size = struct.calcsize(fmt)
        self.align(size)
        self._put(struct.pack('<' + fmt, value))

    def string(self, value: str) -> None:
        encoded = value.encode() + b'\x00'
        self.scalar('I', len(encoded))
        self._put(encoded)

    def array(self, values: np.ndarray, dtype: np.dtype) -> None:
        """A fixed-size array or the elements of a sequence (its length written before)."""
        values = np.ascontiguousarray(values, dtype=np.dtype(dtype).newbyteorder('<'))
        if values.size:
            self.align(values.dtype.itemsize)
            self._put(memoryview(values.reshape(-1)).cast('B'))

    def sequence(self, values: np.ndarray, dtype: np.dtype, count: int) -> None:
        self.scalar('I', count)
        self.array(values, dtype)

    def getvalue(self) -> bytes:
        return ENCAPSULATION_LE + b''.join(self._chunks)


class CdrReader:
    def __init__(self, data: bytes | memoryview) -> None:
        data = memoryview(data).cast('B')
        if bytes(data[:2]) != ENCAPSULATION_LE[:2]:
            raise MessageConversionError('not little-endian CDR data')
        self._body = data[4:]
        self._position = 0

    def align(self, alignment: int) -> None:
        self._position += -self._position % alignment

    def _take(self, size: int) -> memoryview:
        if self._position + size > len(self._body):
            raise MessageConversionError('CDR data ends early')
        chunk = self._body[self._position : self._position + size]
        self._position += size
        return chunk

    def scalar(self, fmt: str) -> float | int | bool:
        size = struct.calcsize(fmt)
        self.align(size)
        return struct.unpack('<' + fmt, self._take(size))[0]

    def string(self) -> str:
        length = int(self.scalar('I'))
        return bytes(self._take(length)).rstrip(b'\x00').decode()

    def array(self, dtype: np.dtype, count: int) -> np.ndarray:
        dtype = np.dtype(dtype).newbyteorder('<')
        if count == 0:
            return np.zeros(0, dtype=dtype)
        self.align(dtype.itemsize)
        return np.frombuffer(self._take(dtype.itemsize * count), dtype=dtype)

    def sequence(self, dtype: np.dtype, per_element: int = 1) -> np.ndarray:
        count = int(self.scalar('I'))
        return self.array(dtype, count * per_element).reshape(count, per_element)
