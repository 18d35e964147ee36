"""A rate limit by stamps: how often a frame feeds something slower than the stream."""

from __future__ import annotations


class StampRateLimit:
    """Lets through at most ``rate_hz`` frames per second of their stamps (0: every frame),
    spread evenly: a 30 Hz stream limited to 10 Hz passes every third frame, 15 Hz two of
    three. A stamp that goes backwards (a new stream, a looping bag) passes and starts over."""

    def __init__(self) -> None:
        self._passed_ns: int | None = None  # the stamp of the last frame let through
        self._due_ns = 0  # the next is let through from this stamp on

    def passes(self, stamp_ns: int, rate_hz: float) -> bool:
        if rate_hz <= 0:
            return True
        period_ns = round(1e9 / rate_hz)
        due = self._due_ns
        if self._passed_ns is not None and self._passed_ns <= stamp_ns < due:
            return False
        # within a period of its due time the next is due a period later (uneven stamps keep
        # the rate); otherwise (the first, after a gap, backwards) a period after this one
        on_time = self._passed_ns is not None and due <= stamp_ns < due + period_ns
        self._due_ns = (due if on_time else stamp_ns) + period_ns
        self._passed_ns = stamp_ns
        return True
