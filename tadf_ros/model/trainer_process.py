"""The trainer process's start and entry point, importable without torch. A terminal's Ctrl-C
reaches the whole process group, and this process ends when its owner says stop (or is gone),
never on SIGINT: its interpreter is started through a launcher that ignores SIGINT before it
execs Python (which keeps an inherited ignored SIGINT ignored, so none reaches it from its
first instruction, while multiprocessing's own start-up imports modules), and the entry point
ignores it again before it unpickles its work."""

from __future__ import annotations

import atexit
import functools
import os
import pickle
import shlex
import shutil
import signal
import sys
import tempfile
from typing import Any

from tadf_ros.allocator import keep_freed_memory


@functools.cache
def interpreter_ignoring_sigint() -> str:
    """A launcher of this interpreter with SIGINT ignored, written once per process into a
    private temporary folder (removed at exit)."""
    folder = tempfile.mkdtemp(prefix='tadf-trainer-')
    atexit.register(shutil.rmtree, folder, True)
    launcher = os.path.join(folder, 'python')
    with open(launcher, 'w') as script:
        script.write(f'#!/bin/sh\ntrap \'\' INT\nexec {shlex.quote(sys.executable)} "$@"\n')
    os.chmod(launcher, 0o700)
    return launcher


def run(work: bytes, *queues: Any) -> None:
    """Call the pickled callable ``work`` with the process's queues."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_memory()
    pickle.loads(work)(*queues)  # noqa: S301 - pickled by the owner process
