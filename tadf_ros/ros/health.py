"""Counted, once-logged drops, rate and latency statistics, and the /diagnostics message."""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class DropCounter:
    """Counts skipped inputs by cause and logs each cause once (then every 100th time)."""

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()

    def drop(self, cause: str, detail: str) -> None:
        with self._lock:
            self.counts[cause] += 1
            count = self.counts[cause]
        if count == 1 or count % 100 == 0:
            self._logger.warning(f'skipped input ({cause}, {count} so far): {detail}')

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class RateMeter:
    """Events per second and latency percentiles over a sliding window."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._events: deque[tuple[float, float]] = deque()
        self._lock = threading.Lock()
        self.count = 0

    def record(self, latency_s: float = 0.0) -> None:
        now = time.monotonic()
        with self._lock:
            self._events.append((now, latency_s))
            self.count += 1
            while self._events and self._events[0][0] < now - self.window_s:
                self._events.popleft()

    @contextmanager
    def timing(self) -> Iterator[None]:
        """Records how long the ``with`` block took, as its latency."""
        started = time.monotonic()
        yield
        self.record(time.monotonic() - started)

    def summary(self) -> tuple[float, float, float]:
        """(rate Hz, median latency s, p95 latency s) over the window."""
        now = time.monotonic()
        with self._lock:
            events = [e for e in self._events if e[0] >= now - self.window_s]
        if not events:
            return 0.0, 0.0, 0.0
        latencies = sorted(latency for _, latency in events)
        span = max(now - events[0][0], 1e-3) if len(events) > 1 else self.window_s
        return (
            len(events) / span,
            latencies[len(latencies) // 2],
            latencies[min(len(latencies) - 1, int(0.95 * len(latencies)))],
        )


class LossMeter:
    """The share of input frames that made no synchronised set over a sliding window: of the
    frames the most complete stream delivered, those for which another stream's message was
    lost, late or dropped."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._snapshots: deque[tuple[float, int, int]] = deque()

    def percent(self, now: float, sets: int, frames_received: int) -> float:
        """The share (%) over the window ending at ``now``, given the running counts of sets
        made and frames received by the most complete stream."""
        self._snapshots.append((now, sets, frames_received))
        while len(self._snapshots) > 1 and self._snapshots[1][0] <= now - self.window_s:
            self._snapshots.popleft()
        _, sets_before, frames_before = self._snapshots[0]
        frames = frames_received - frames_before
        if frames <= 0:
            return 0.0
        return 100.0 * max(0, frames - (sets - sets_before)) / frames


def diagnostic_array(node: Any, name: str, level: int, message: str, values: dict[str, Any]) -> Any:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(
        level=bytes([level]),
        name=name,
        message=message,
        hardware_id=node.get_fully_qualified_name(),
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )
    array = DiagnosticArray(status=[status])
    array.header.stamp = node.get_clock().now().to_msg()
    return array


OK, WARN, ERROR = 0, 1, 2
# a training failure keeps the node's diagnostics at ERROR this long (s)
ERROR_HOLD_S = 10.0
