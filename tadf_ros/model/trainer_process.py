"""The trainer process's entry point, importable without torch: a terminal's Ctrl-C reaches
the whole process group, and this process ends when its owner says stop (or is gone), never
on SIGINT, so it ignores SIGINT before it unpickles its work, which imports the trainer
(seconds, on a loaded machine)."""

from __future__ import annotations

import pickle
import signal
from typing import Any


def run(work: bytes, *queues: Any) -> None:
    """Call the pickled callable ``work`` with the process's queues."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pickle.loads(work)(*queues)  # noqa: S301 - pickled by the owner process
