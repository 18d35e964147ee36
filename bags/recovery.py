"""What a killed recorder leaves: an MCAP file without its summary and footer, read record by
record (the `mcap` library decompresses whole chunks; a chunk cut short, written
uncompressed as rosbags does, is read up to its last whole record)."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from tadf_ros.errors import BagError

MAGIC = b'\x89MCAP0\r\n'
SCHEMA, CHANNEL, MESSAGE, CHUNK = 0x03, 0x04, 0x05, 0x06


@dataclass(frozen=True)
class RecoveredConnection:
    """The parts of a rosbags Connection the player uses (no recorded QoS: the player's
    default, reliable, applies)."""

    id: int
    topic: str
    msgtype: str
    ext: object = None
    msgcount: int = 0


@dataclass
class RecoveredBag:
    path: Path
    connections: list[RecoveredConnection]
    messages_read: list[tuple[int, int, bytes]]  # (channel id, log time ns, CDR), file order
    complete_chunks: int = 0
    cut_chunk_messages: int = 0  # messages read from the chunk the file ends in

    @property
    def start_time(self) -> int:
        return min((time for _, time, _ in self.messages_read), default=0)

    def messages(
        self, connections=None, start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[RecoveredConnection, int, bytes]]:
        """Like rosbags' Reader.messages: in log-time order, ``start`` <= time < ``stop``."""
        wanted = {c.id: c for c in (connections or self.connections)}
        for channel, time, data in sorted(self.messages_read, key=lambda m: m[1]):
            if (
                channel in wanted
                and (start is None or time >= start)
                and (stop is None or time < stop)
            ):
                yield wanted[channel], time, data

    def close(self) -> None:
        """Nothing stays open (the Reader interface)."""


def _string(data: memoryview, offset: int) -> tuple[str, int]:
    (length,) = struct.unpack_from('<I', data, offset)
    end = offset + 4 + length
    if end > len(data):
        raise struct.error('string beyond the record')
    return bytes(data[offset + 4 : end]).decode(), end


class _Records:
    def __init__(self) -> None:
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, int]] = {}  # id -> (topic, schema id)
        self.messages: list[tuple[int, int, bytes]] = []

    def record(self, opcode: int, body: memoryview) -> None:
        if opcode == SCHEMA:
            (schema_id,) = struct.unpack_from('<H', body, 0)
            self.schemas[schema_id], _ = _string(body, 2)
        elif opcode == CHANNEL:
            channel_id, schema_id = struct.unpack_from('<HH', body, 0)
            topic, _ = _string(body, 4)
            self.channels[channel_id] = (topic, schema_id)
        elif opcode == MESSAGE:
            channel_id, _, log_time, _ = struct.unpack_from('<HIQQ', body, 0)
            self.messages.append((channel_id, log_time, bytes(body[22:])))

    def records(self, data: memoryview) -> bool:
        """Read the records of ``data``; False when it ends inside one."""
        offset = 0
        while offset + 9 <= len(data):
            opcode, length = struct.unpack_from('<BQ', data, offset)
            body = data[offset + 9 : offset + 9 + length]
            if len(body) < length:
                return False
            self.record(opcode, body)
            offset += 9 + length
        return offset == len(data)

    def chunk(self, body: memoryview, complete: bool) -> int:
        """Read a chunk's records; returns how many messages came from it."""
        before = len(self.messages)
        start, end, size, crc = struct.unpack_from('<QQQI', body, 0)
        compression, offset = _string(body, 28)
        if complete and compression:
            chunk = Chunk(
                compression=compression,
                data=bytes(body[offset + 8 :]),
                message_start_time=start,
                message_end_time=end,
                uncompressed_crc=crc,
                uncompressed_size=size,
            )
            for record in breakup_chunk(chunk):
                if isinstance(record, Channel):
                    self.channels[record.id] = (record.topic, record.schema_id)
                elif isinstance(record, Schema):
                    self.schemas[record.id] = record.name
                elif isinstance(record, Message):
                    self.messages.append((record.channel_id, record.log_time, record.data))
        elif not compression:
            self.records(body[offset + 8 :])
        return len(self.messages) - before


def recover_mcap(path: Path) -> RecoveredBag:
    """The readable messages of an MCAP file that may end anywhere; BagError when it is not
    MCAP at all or holds nothing readable."""
    raw = path.read_bytes()
    if not raw.startswith(MAGIC):
        raise BagError(f'{path} is not an MCAP file')
    data = memoryview(raw)
    records = _Records()
    complete_chunks = cut = 0
    offset = len(MAGIC)
    try:
        while offset + 9 <= len(data):
            opcode, length = struct.unpack_from('<BQ', data, offset)
            body = data[offset + 9 : offset + 9 + length]
            complete = len(body) == length
            if opcode == CHUNK:
                read = records.chunk(body, complete)
                complete_chunks += complete
                cut = 0 if complete else read
            elif complete:
                records.record(opcode, body)
            if not complete:
                break
            offset += 9 + length
    except struct.error:  # a record cut inside its fixed fields: what came before stands
        pass
    connections = []
    for channel_id, (topic, schema_id) in sorted(records.channels.items()):
        count = sum(1 for channel, _, _ in records.messages if channel == channel_id)
        connections.append(
            RecoveredConnection(
                channel_id, topic, records.schemas.get(schema_id, ''), msgcount=count
            )
        )
    if not records.messages:
        raise BagError(f'{path} holds no readable message (cut before its first chunk ended?)')
    return RecoveredBag(path, connections, records.messages, complete_chunks, cut)
