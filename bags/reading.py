"""Reading recorded messages back: the payloads of one topic, message counts per topic."""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import Reader


def topic_messages(bag: Path, topic: str) -> list[tuple[int, bytes, str]]:
    """(bag time ns, CDR payload, message type) of every message on ``topic``, in bag order."""
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:  # rosbags reads every topic when given none
            return []
        return [(timestamp, bytes(data), connection.msgtype)
                for connection, timestamp, data in reader.messages(connections=connections)]


def message_count(bag: Path, topic: str) -> int | None:
    """The number of messages on ``topic`` (None when the bag has no such topic)."""
    with Reader(bag) as reader:
        counts = [c.msgcount for c in reader.connections if c.topic == topic]
    return sum(counts) if counts else None
