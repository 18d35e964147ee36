"""Helpers for tests that talk to real processes over DDS."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent
PARAMS = Path(__file__).resolve().parents[1] / 'params'
BENCH = Path(__file__).resolve().parents[1] / 'bench'


def command(name: str, *args: str) -> list[str]:
    return [str(BIN / name), *map(str, args)]


def start(name: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        command(name, *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def run(name: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(command(name, *args), capture_output=True, text=True, timeout=timeout)


def bench_summary(script: str, *args: str, out: Path) -> tuple[dict, str]:
    """Run ``bench/<script>`` with ``args`` and ``--json``: its summary and what it printed
    (the end of its errors included)."""
    summary_path = out / f'{Path(script).stem}.json'
    result = subprocess.run(
        [sys.executable, str(BENCH / script), *args, '--json', str(summary_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    printed = result.stdout + result.stderr[-3000:]
    assert result.returncode == 0, printed
    return json.loads(summary_path.read_text()), printed


def live_demo(sequence: Path, out: Path, *deformation_parameters: str) -> str:
    """tadf-demo on ``sequence`` with the live estimate only (the model off) and these
    deformation node parameters; its output, after asserting that it succeeded."""
    options = [item for p in deformation_parameters for item in ('--deformation-param', p)]
    result = run(
        'tadf-demo',
        '--input',
        sequence,
        '--out',
        out,
        '--train-after',
        '0',
        '--deformation-param',
        'model.enabled:=false',
        *options,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def spin_until(executor, condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.02)
    return condition()


DIAGNOSTICS = '/diagnostics'


class Collector:
    """Raw subscriptions of a test node; payloads kept per topic in arrival order."""

    def __init__(self, node, topics: dict[str, str]) -> None:
        from rclpy.qos import QoSProfile

        from msg_adapters.flavours import rclpy_class

        self.messages: dict[str, list[bytes]] = {topic: [] for topic in topics}
        self._subscriptions = [
            node.create_subscription(
                rclpy_class(msgtype),
                topic,
                lambda data, t=topic: self.messages[t].append(data),
                QoSProfile(depth=200),
                raw=True,
            )
            for topic, msgtype in topics.items()
        ]

    def count(self, topic: str) -> int:
        return len(self.messages[topic])

    def last_status(self, name: str) -> dict[str, str]:
        """The key/values of the last /diagnostics status whose name contains ``name`` (this
        collector must subscribe to /diagnostics)."""
        from msg_adapters.flavours import deserialize

        values: dict[str, str] = {}
        for data in self.messages[DIAGNOSTICS]:
            for status in deserialize(data, 'diagnostic_msgs/msg/DiagnosticArray').status:
                if name in status.name:
                    values = {kv.key: kv.value for kv in status.values}
        return values

    def deformation_sees_tracker(self) -> bool:
        """Whether the deformation node reports the tracker's key-point publisher matched:
        before that, a reference frame can be lost to discovery (this collector must subscribe
        to /diagnostics)."""
        return int(self.last_status('tadf_deformation').get('publishers.keypoints', 0)) >= 1


def stop(process: subprocess.Popen, timeout: float = 15) -> str:
    """SIGINT a process, wait for it and return what it printed."""
    import signal

    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        stdout, stderr = process.communicate()
    return stdout + stderr


# the phantom bag's topics that both nodes subscribe to, with how many of the two nodes do
NODE_INPUTS = [
    f'/endoscope/{topic}'
    for topic in ('left/image_rect', 'left/camera_info', 'depth/image', 'mask/image')
]
NODE_SUBSCRIBERS = [f'{topic}:={1 if "depth" in topic else 2}' for topic in NODE_INPUTS]
SMALL_GRID = ['-p', 'grid.rows:=12', '-p', 'grid.cols:=16', '-p', 'grid.margin_px:=6.0']
# a TADF model small enough to train beside the tests on two cores
SMALL_MODEL = ['-p', 'model.width:=32', '-p', 'model.rays_per_batch:=256']


def node_args(params_file: str, *overrides: str) -> list[str]:
    """--ros-args of a node in /endoscope: the project's params file first (what comes after it
    on the command line wins), reliable inputs with deep queues whose frames wait however long
    they must, then ``overrides``."""
    return [
        '--ros-args',
        '--params-file',
        str(PARAMS / params_file),
        '-r',
        '__ns:=/endoscope',
        '-p',
        'qos.reliability:=reliable',
        '-p',
        'qos.depth:=50',
        '-p',
        'worker.queue_size:=50',
        '-p',
        'worker.max_wait_s:=0.0',
        *overrides,
    ]
