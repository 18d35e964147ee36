"""Shared command-line behaviour: a TadfError is one line and exit status 2; anything else is
a bug and keeps its traceback."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from tadf_ros.allocator import keep_freed_memory
from tadf_ros.errors import ConfigError, TadfError


def run_command(main: Callable[[], int | None]) -> int:
    keep_freed_memory()
    try:
        return int(main() or 0)
    except TadfError as error:
        prog = argparse.ArgumentParser().prog
        print(f'{prog}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def parse_size(text: str) -> tuple[int, int]:
    """'640x512' -> (640, 512)."""
    try:
        width, height = (int(part) for part in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'size must look like 640x512, got {text!r}') from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f'size must be positive, got {text!r}')
    return width, height


def parse_remap(items: list[str], option: str = '--remap') -> dict[str, str]:
    """['OLD:=NEW', ...] -> {OLD: NEW}."""
    remap = {}
    for item in items:
        old, separator, new = item.partition(':=')
        if not separator or not old or not new:
            raise ConfigError(f'{option} needs OLD:=NEW, got {item!r}')
        remap[old] = new
    return remap
