"""A terminal progress bar that stays silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, label: str, stream=None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self._start = time.monotonic()

    def __call__(self, done: int, total: int, suffix: str = '') -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        rate = done / max(time.monotonic() - self._start, 1e-9)
        self.stream.write(
            f'\r{self.label} [{"#" * filled}{"." * (width - filled)}] '
            f'{done}/{total} {rate:.1f}/s {suffix}'
        )
        if done >= total:
            self.stream.write('\n')
        self.stream.flush()
