"""Helpers for tests that talk to real processes over DDS."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent


def command(name: str, *args: str) -> list[str]:
    return [str(BIN / name), *map(str, args)]


def start(name: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(command(name, *args), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def run(name: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(command(name, *args), capture_output=True, text=True, timeout=timeout)


def spin_until(executor, condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.02)
    return condition()
