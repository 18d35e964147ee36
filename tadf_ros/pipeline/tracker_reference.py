"""Following the tracker's reference (contract: tracking/reference): which reference a
frame's displacement refers to, whether this node has that frame, and the frames held while
no reference has been announced. Pure stamp logic; the node does the messaging."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from tadf_ros.errors import InputError

REFERENCES_KEPT = 16


@dataclass(frozen=True)
class FrameReference:
    """What to do with one frame."""

    starts: bool  # the frame is the tracker's reference frame: it starts this node's reference
    ask_tracker_for: int | None = None  # ask the tracker for a new reference (once per such)
    error: InputError | None = None  # the frame cannot be used (after asking)


class TrackerReferences:
    """Thread-safe: ``announce`` comes from the subscription, the rest from the worker."""

    def __init__(self, hold_limit: int) -> None:
        self.hold_limit = hold_limit
        self._stamps: deque[int] = deque(maxlen=REFERENCES_KEPT)
        self._held: deque[Any] = deque()
        self._lock = threading.Lock()
        self._asked_for: int | None = None
        self._restart_pending = False  # stamps jumped back since this node's reference began

    @property
    def latest(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    def announce(self, stamp_ns: int) -> list[Any]:
        """A reference the tracker announced; returns the items held until now."""
        with self._lock:
            self._stamps.append(stamp_ns)
            held = list(self._held)
            self._held.clear()
        return held

    def hold(self, item: Any) -> tuple[bool, bool]:
        """(held, the oldest held item was dropped for it): items are held while no reference
        has been announced (its latched sample can arrive a moment after the inputs match),
        at most ``hold_limit``."""
        with self._lock:
            if self._stamps:
                return False, False
            dropped = len(self._held) == self.hold_limit
            if dropped:
                self._held.popleft()
            self._held.append(item)
            return True, dropped

    def restart(self) -> None:
        """The stamps jumped back: this node's reference starts again at the tracker's next one,
        even when that has the stamp of the current one (a bag played again)."""
        self._restart_pending = True

    def decide(self, stamp_ns: int, own_reference_ns: int | None) -> FrameReference:
        """The frame at ``stamp_ns`` against this node's reference (None: none yet): it refers
        to the latest announced reference with a stamp not after its own."""
        tracker = next((r for r in reversed(self._stamps) if r <= stamp_ns), None)
        if tracker is None:
            return FrameReference(
                False,
                error=InputError(
                    'reference_unknown', 'the frame is older than every tracking/reference received'
                ),
            )
        if own_reference_ns == tracker and not self._restart_pending:
            return FrameReference(False)
        if tracker == stamp_ns:
            self._restart_pending = False
            return FrameReference(True)
        ask = tracker if self._asked_for != tracker else None
        self._asked_for = tracker
        return FrameReference(
            False,
            ask_tracker_for=ask,
            error=InputError(
                'reference_mismatch',
                f"the displacement refers to the tracker's reference at "
                f'{tracker / 1e9:.3f} s, of which this node has no frame',
            ),
        )
