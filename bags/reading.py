"""Reading recorded messages back: opening a bag (a truncated MCAP one recovered), the payloads
of one topic, message counts per topic."""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import Reader

from bags.recovery import RecoveredBag, recover_mcap
from tadf_ros.errors import BagError


def open_bag(path: Path) -> Reader | RecoveredBag:
    """An opened rosbag2 Reader; for an MCAP bag that cannot be opened (a recorder killed
    before it wrote the footer), the messages that can be read (a RecoveredBag, whose
    ``messages_read`` says how many); a BagError that says what is wrong otherwise."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag {path} does not exist')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as error:  # rosbags raises several types for damaged bags
        files = sorted(path.glob('*.mcap')) if path.is_dir() else [path]
        if len(files) != 1 or files[0].suffix != '.mcap':
            raise BagError(
                f'cannot open bag {path}: {error} (truncated or not a rosbag2?)'
            ) from None
        try:
            return recover_mcap(files[0])
        except BagError as recovery_error:
            raise BagError(f'cannot open bag {path}: {error}; {recovery_error}') from None
    return reader


def recovery_note(bag: Reader | RecoveredBag) -> str | None:
    """A line saying what was recovered from a truncated bag (None for a whole one)."""
    if not isinstance(bag, RecoveredBag):
        return None
    return (
        f'{bag.path} has no footer (a recorder killed while writing?): recovered '
        f'{len(bag.messages_read)} message(s) from {bag.complete_chunks} whole chunk(s) and '
        f'{bag.cut_chunk_messages} from the chunk it ends in'
    )


def topic_messages(bag: Path, topic: str) -> list[tuple[int, bytes, str]]:
    """(bag time ns, CDR payload, message type) of every message on ``topic``, in bag order."""
    reader = open_bag(bag)
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:  # rosbags reads every topic when given none
            return []
        return [
            (timestamp, bytes(data), connection.msgtype)
            for connection, timestamp, data in reader.messages(connections=connections)
        ]
    finally:
        reader.close()


def message_count(bag: Path, topic: str) -> int | None:
    """The number of messages on ``topic`` (None when the bag has no such topic)."""
    reader = open_bag(bag)
    try:
        counts = [c.msgcount for c in reader.connections if c.topic == topic]
    finally:
        reader.close()
    return sum(counts) if counts else None
