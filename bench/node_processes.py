"""What the benches share about the processes they start: where the console scripts are, the
deformation node's input topics, the nodes' process ids under tadf-bringup and their memory
(with their children's)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from pathlib import Path

from tadf_ros.cli.commands import CONSOLE_SCRIPTS

BIN = Path(sys.executable).parent
NODES = ('tadf-tracker', 'tadf-deformation')
INPUTS = [
    f'/endoscope/{topic}'
    for topic in ('left/image_rect', 'left/camera_info', 'depth/image', 'mask/image')
]


def rss_mb(pid: int, children: bool = True) -> float:
    """Resident memory of a process (MB; NaN when it reports none), with its children's (the
    deformation node's trainer process) unless told otherwise."""
    total = float('nan')
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            total = int(line.split()[1]) / 1024
    if children:
        listed = subprocess.run(['pgrep', '-P', str(pid)], capture_output=True, text=True)
        for child in map(int, listed.stdout.split()):
            with contextlib.suppress(OSError):  # a child that ended meanwhile
                total += rss_mb(child)
    return total


def node_pids(parent: int) -> dict[str, int]:
    """The nodes among ``parent``'s children (tadf-bringup runs them as `python -m module`)."""
    children = subprocess.run(['pgrep', '-P', str(parent)], capture_output=True, text=True)
    pids = {}
    for pid in map(int, children.stdout.split()):
        command = Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace')
        pids.update({name: pid for name in NODES if CONSOLE_SCRIPTS[name] in command})
    return pids
