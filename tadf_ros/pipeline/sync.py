"""An approximate-time synchroniser of messages from several streams, matched by stamp.

A set is emitted when the pivot stream (the first) has a message for which every other
stream holds one within ``slop_ns``; that set and everything older is then removed. Queues are
bounded (the oldest is dropped and counted). Messages more than ``slop_ns`` older than the last
emitted set are held aside: once ``jump_confirmations`` pivot messages with rising stamps are
behind (a bag that loops, a restarted driver) every queue is cleared, the jump is reported so
that the owner can start over, and the held messages are matched anew; when the old timeline
goes on instead (one glitching stamp: zero, hours back) they are dropped as stale. A pivot
message not newer than the last emitted set (a duplicate) is stale too.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from tadf_ros.errors import ConfigError


@dataclass
class SyncCounters:
    emitted: int = 0
    dropped_queue_full: int = 0
    dropped_unmatched: int = 0
    dropped_stale: int = 0
    time_jumps_back: int = 0


@dataclass
class ApproximateTimeSync:
    streams: Sequence[str]
    on_set: Callable[[int, dict[str, Any]], None]
    queue_size: int = 10
    slop_ns: int = 10_000_000
    on_time_jump: Callable[[int, int], None] | None = None
    jump_confirmations: int = 3
    counters: SyncCounters = field(default_factory=SyncCounters)

    def __post_init__(self) -> None:
        if not self.streams:
            raise ConfigError('a synchroniser needs at least one stream')
        if self.queue_size < 1:
            raise ConfigError(f'queue_size must be at least 1, got {self.queue_size}')
        if self.slop_ns < 0:
            raise ConfigError(f'slop must not be negative, got {self.slop_ns} ns')
        if self.jump_confirmations < 1:
            raise ConfigError(
                f'jump_confirmations must be at least 1, got {self.jump_confirmations}'
            )
        self._queues: dict[str, deque[tuple[int, Any]]] = {s: deque() for s in self.streams}
        self._behind: list[tuple[str, int, Any]] = []
        self.last_emitted_ns: int | None = None

    @property
    def pivot(self) -> str:
        return self.streams[0]

    def reset(self) -> None:
        for queue in self._queues.values():
            queue.clear()
        self._behind.clear()
        self.last_emitted_ns = None

    def add(self, stream: str, stamp_ns: int, message: Any) -> None:
        if stream not in self._queues:
            raise KeyError(f'unknown stream {stream!r}')
        last = self.last_emitted_ns
        if last is not None and stamp_ns < last - self.slop_ns:
            self._hold_behind(stream, stamp_ns, message)
            return
        if stream == self.pivot:
            self.counters.dropped_stale += len(self._behind)
            self._behind.clear()
            if last is not None and stamp_ns <= last:
                self.counters.dropped_stale += 1
                return
        self._insert(stream, stamp_ns, message)
        self._match()

    def _hold_behind(self, stream: str, stamp_ns: int, message: Any) -> None:
        self._behind.append((stream, stamp_ns, message))
        if len(self._behind) > self.queue_size * len(self.streams):
            self._behind.pop(0)
            self.counters.dropped_stale += 1
        pivots = [stamp for name, stamp, _ in self._behind if name == self.pivot]
        rising = all(later > earlier for earlier, later in zip(pivots, pivots[1:], strict=False))
        if len(pivots) < self.jump_confirmations or not rising:
            return
        previous, held = self.last_emitted_ns, list(self._behind)
        assert previous is not None  # held behind what was emitted
        self.counters.time_jumps_back += 1
        self.reset()
        if self.on_time_jump is not None:
            self.on_time_jump(previous, pivots[0])
        for name, stamp, held_message in held:
            self._insert(name, stamp, held_message)
        self._match()

    def _insert(self, stream: str, stamp_ns: int, message: Any) -> None:
        queue = self._queues[stream]
        position = len(queue)
        while position > 0 and queue[position - 1][0] > stamp_ns:
            position -= 1
        queue.insert(position, (stamp_ns, message))
        if len(queue) > self.queue_size:
            queue.popleft()
            self.counters.dropped_queue_full += 1

    def _closest(self, stream: str, stamp_ns: int) -> tuple[int, Any] | None:
        best = None
        for candidate in self._queues[stream]:
            if abs(candidate[0] - stamp_ns) <= self.slop_ns and (
                best is None or abs(candidate[0] - stamp_ns) < abs(best[0] - stamp_ns)
            ):
                best = candidate
        return best

    def _match(self) -> None:
        while True:
            matched = self._first_match()
            if matched is None:
                return
            stamp_ns, used = matched
            self._discard_through(used)
            self.last_emitted_ns = stamp_ns
            self.counters.emitted += 1
            self.on_set(stamp_ns, {stream: message for stream, (_, message) in used.items()})

    def _first_match(self) -> tuple[int, dict[str, tuple[int, Any]]] | None:
        for pivot in self._queues[self.pivot]:
            used = {self.pivot: pivot}
            for stream in self.streams[1:]:
                match = self._closest(stream, pivot[0])
                if match is None:
                    break
                used[stream] = match
            else:
                return pivot[0], used
        return None

    def _discard_through(self, used: dict[str, tuple[int, Any]]) -> None:
        """Remove the used messages and every older one; older pivots count as unmatched."""
        for stream, (stamp_ns, _) in used.items():
            queue = self._queues[stream]
            removed = 0
            while queue and queue[0][0] <= stamp_ns:
                queue.popleft()
                removed += 1
            if stream == self.pivot:
                self.counters.dropped_unmatched += removed - 1
        oldest_pivot = self._queues[self.pivot][0][0] if self._queues[self.pivot] else None
        if oldest_pivot is not None:
            for stream in self.streams[1:]:
                queue = self._queues[stream]
                while queue and queue[0][0] < oldest_pivot - self.slop_ns:
                    queue.popleft()

    def waiting_for(self) -> list[str]:
        """Streams that hold no message (what a set is waiting for)."""
        return [stream for stream, queue in self._queues.items() if not queue]
