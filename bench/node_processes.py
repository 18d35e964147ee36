"""What the benches share about the processes they start: where the console scripts are, the
deformation node's input topics, the nodes' process ids under tadf-bringup and their memory
(with their children's), what the nodes report on /diagnostics, and a bag's messages to feed
them."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from pathlib import Path
from typing import Any

from tadf_ros.cli.commands import CONSOLE_SCRIPTS

BIN = Path(sys.executable).parent
NODES = ('tadf-tracker', 'tadf-deformation')
# a node started alone, in the namespace of the contract's topics
NODE_ARGS = ['--ros-args', '-r', '__ns:=/endoscope']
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


# the counters a bench shows: those of frames not published, where not zero
DROP_COUNTERS = ('skipped.', 'sync_dropped', 'worker_dropped')


class NodeDiagnostics:
    """The latest /diagnostics values of each node (by status name) and the nodes that
    report ``lifecycle_state: active``, subscribed raw on ``node``."""

    def __init__(self, node: Any) -> None:
        from rclpy.qos import QoSProfile

        from msg_adapters.flavours import rclpy_class
        from tadf_ros import contract

        self.values: dict[str, dict[str, str]] = {}
        self.active: set[str] = set()
        node.create_subscription(
            rclpy_class('diagnostic_msgs/msg/DiagnosticArray'),
            contract.DIAGNOSTICS,
            self._received,
            QoSProfile(depth=50),
            raw=True,
        )

    def _received(self, data: bytes) -> None:
        from msg_adapters import deserialize

        for entry in deserialize(data, 'diagnostic_msgs/msg/DiagnosticArray').status:
            values = {kv.key: kv.value for kv in entry.values}
            self.values[entry.name] = values
            if values.get('lifecycle_state') == 'active':
                self.active.add(entry.name)

    def shown(self, timings: tuple[str, ...]) -> dict[str, dict[str, str]]:
        """Per node (its short name): the values named in ``timings`` and the drop counters
        that are not zero."""
        return {
            name.split('/')[-1].split(':')[0]: {
                key: value
                for key, value in values.items()
                if key in timings or (key.startswith(DROP_COUNTERS) and value != '0')
            }
            for name, values in sorted(self.values.items())
        }


def bag_messages(bag: Path) -> list[tuple[int, bytes, str, str]]:
    """(bag time, CDR, message type, topic) of every message, in time order."""
    from bags.reading import open_bag

    reader = open_bag(bag)
    try:
        return sorted(
            (
                (timestamp, bytes(data), connection.msgtype, connection.topic)
                for connection, timestamp, data in reader.messages()
            ),
            key=lambda entry: entry[0],
        )
    finally:
        reader.close()
