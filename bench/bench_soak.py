"""Soak: both nodes (default parameters, model on) while a 640 x 512 phantom bag plays in a loop
at 15 Hz for --seconds; prints resident memory, latency and drops over time and draws them.

Latency of a frame = arrival here of its deformation/points minus arrival of its left image
(both through DDS); a frame is dropped when its image arrived and no points with its stamp did
before the bag came round to that stamp again (each loop is a new reference, the same stamps).
Memory: VmRSS of both node processes every 10 s.

Run: .venv/bin/python bench/bench_soak.py [--seconds 1800] [--png out/soak.png]
[--deformation-param NAME:=VALUE] [--tracker-param NAME:=VALUE]
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from node_processes import BIN, INPUTS, NODES, node_pids, rss_mb

IMAGE = '/endoscope/left/image_rect'
POINTS = '/endoscope/deformation/points'
WINDOW_S = 60.0
# the counters of a node's last diagnostics that say where frames were lost
LOSS_COUNTERS = (
    'sync_dropped_',
    'worker_dropped_frames',
    'skipped.',
    'time_jumps_back',
    'frames_published',
)


def _stamp_ns(cdr: bytes) -> int:
    """The header stamp of a little-endian CDR message that starts with std_msgs/Header."""
    seconds, nanoseconds = struct.unpack_from('<iI', cdr, 4)
    return seconds * 1_000_000_000 + nanoseconds


class FrameLedger:
    """Latency and drops per window of time, from image and points arrivals."""

    def __init__(self, start: float, seconds: float) -> None:
        self.start = start
        self.seconds = seconds  # images after this are not counted (the player's last ones)
        self.waiting: dict[int, float] = {}  # stamp -> arrival of its image
        self.latency: dict[int, list[float]] = {}  # window -> latencies (ms)
        self.dropped: dict[int, int] = {}
        self.dropped_stamps: list[int] = []
        self.first_stamp: int | None = None  # of the bag
        self.images = 0

    def _window(self, arrival: float) -> int:
        return int((arrival - self.start) // WINDOW_S)

    def image(self, stamp: int, arrival: float) -> None:
        if arrival - self.start >= self.seconds:
            return
        self.images += 1
        self.first_stamp = stamp if self.first_stamp is None else min(stamp, self.first_stamp)
        if stamp in self.waiting:  # the bag came round again: the last one never came out
            window = self._window(self.waiting[stamp])
            self.dropped[window] = self.dropped.get(window, 0) + 1
            self.dropped_stamps.append(stamp)
        self.waiting[stamp] = arrival

    def points(self, stamp: int, arrival: float) -> None:
        image = self.waiting.pop(stamp, None)
        if image is not None:
            self.latency.setdefault(self._window(image), []).append(1000 * (arrival - image))


def _draw(png: Path, rss: list[tuple[float, dict[str, float]]], ledger: FrameLedger) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, (memory, timing) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    minutes = [(t - ledger.start) / 60 for t, _ in rss]
    for name in NODES:
        memory.plot(minutes, [sample[name] for _, sample in rss], label=name)
    memory.set_ylabel('resident memory (MB)')
    memory.legend()
    windows = sorted(ledger.latency)
    centres = [(w + 0.5) * WINDOW_S / 60 for w in windows]
    timing.plot(
        centres,
        [np.percentile(ledger.latency[w], 95) for w in windows],
        'o-',
        label='p95 latency (ms)',
    )
    timing.plot(
        centres, [np.median(ledger.latency[w]) for w in windows], 's-', label='median latency (ms)'
    )
    timing.bar(
        centres,
        [ledger.dropped.get(w, 0) for w in windows],
        width=0.6,
        color='tab:red',
        alpha=0.5,
        label='frames dropped per minute',
    )
    timing.set_xlabel('minutes')
    timing.legend()
    figure.suptitle('soak: both nodes, a 640 x 512 phantom bag looped at 15 Hz')
    figure.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(png, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=1800.0)
    parser.add_argument('--frames', type=int, default=60)
    parser.add_argument('--png', type=Path, default=Path('out/soak.png'))
    parser.add_argument(
        '--samples',
        type=Path,
        default=Path('out/soak.json'),
        help='the raw samples (RSS, latencies, drops), JSON',
    )
    parser.add_argument(
        '--deformation-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='a deformation node parameter other than its default (repeat for more)',
    )
    parser.add_argument(
        '--tracker-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='a tracker parameter other than its default (repeat for more)',
    )
    args = parser.parse_args()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from bags.from_endonerf import convert
    from msg_adapters.flavours import deserialize, rclpy_class
    from tadf_ros.data.phantom import write_phantom
    from tadf_ros.data.phantom_scene import PhantomConfig
    from tadf_ros.ros.dds import use_project_profile

    folder = Path(tempfile.mkdtemp())
    bag = folder / 'bag'
    convert(write_phantom(folder / 'seq', PhantomConfig(frames=args.frames)), bag)
    use_project_profile()
    rclpy.init()
    node = rclpy.create_node('bench_soak')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    ledger = FrameLedger(time.monotonic(), args.seconds)
    node.create_subscription(
        rclpy_class('sensor_msgs/msg/Image'),
        IMAGE,
        lambda data: ledger.image(_stamp_ns(data), time.monotonic()),
        QoSProfile(depth=100),
        raw=True,
    )
    node.create_subscription(
        rclpy_class('sensor_msgs/msg/PointCloud2'),
        POINTS,
        lambda data: ledger.points(_stamp_ns(data), time.monotonic()),
        QoSProfile(depth=100),
        raw=True,
    )
    log = folder / 'bringup.log'
    diagnostics: dict[str, dict[str, str]] = {}
    work_p95_ms: dict[str, list[float]] = {}  # node -> its reports' p95 time per set

    def diagnose(data: bytes) -> None:
        for status in deserialize(data, 'diagnostic_msgs/msg/DiagnosticArray').status:
            name = status.name.split(':')[0]
            values = {v.key: v.value for v in status.values}
            diagnostics[name] = {
                key: value
                for key, value in values.items()
                if key.startswith(LOSS_COUNTERS) and value != '0'
            }
            if float(values.get('work_p95_ms', 0)) > 0:
                work_p95_ms.setdefault(name, []).append(float(values['work_p95_ms']))

    node.create_subscription(
        rclpy_class('diagnostic_msgs/msg/DiagnosticArray'),
        '/diagnostics',
        lambda data: diagnose(data),
        QoSProfile(depth=10),
        raw=True,
    )
    overrides = [
        option
        for node in ('deformation', 'tracker')
        for value in getattr(args, f'{node}_param')
        for option in (f'--{node}-param', value)
    ]
    bringup = subprocess.Popen(
        [str(BIN / 'tadf-bringup'), *overrides], stdout=log.open('w'), stderr=subprocess.STDOUT
    )
    player = None
    rss = []
    try:
        deadline = time.monotonic() + 60
        while node.count_publishers(POINTS) == 0:
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline:
                raise SystemExit('the nodes did not come up')
        pids = node_pids(bringup.pid)
        player = subprocess.Popen(
            [
                str(BIN / 'tadf-play'),
                str(bag),
                '--loop',
                '--topics',
                *INPUTS,
                '--wait-for-subscribers',
                '30',
                '--subscribers',
                f'{IMAGE}:=3',
                '/endoscope/depth/image:=1',
                '--delay',
                '2',
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        ledger.start = time.monotonic()
        while time.monotonic() - ledger.start < args.seconds:
            executor.spin_once(timeout_sec=0.1)
            if not rss or time.monotonic() - rss[-1][0] >= 10:
                if not all(Path(f'/proc/{pid}').exists() for pid in pids.values()):
                    raise SystemExit(
                        f'a node died; its log ({log}) ends:\n'
                        + ''.join(log.read_text().splitlines(True)[-30:])
                    )
                rss.append((time.monotonic(), {n: rss_mb(p) for n, p in pids.items()}))
        player.send_signal(signal.SIGINT)
        published = player.communicate(timeout=30)[0].strip()
        end = time.monotonic() + 3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if player is not None and player.poll() is None:
            player.kill()
        bringup.send_signal(signal.SIGINT)
        bringup.wait(timeout=120)
        node.destroy_node()
        rclpy.try_shutdown()
    loop_s = args.frames / 15
    print(
        f'{args.seconds / 60:.0f} min, a {args.frames}-frame 640 x 512 bag looped at 15 Hz '
        f'({loop_s:.0f} s a loop); player: {published}; images received here: '
        f'{ledger.images}\n'
    )
    print(
        '| minutes | tracker RSS mean / max (MB) | deformation RSS mean / max (MB) | '
        'median latency (ms) | p95 latency (ms) | frames dropped |\n|---|---|---|---|---|---|'
    )
    windows = sorted(ledger.latency)
    for first in range(0, len(windows), 5):
        group = windows[first : first + 5]
        latency = np.concatenate([ledger.latency[w] for w in group])
        memory = {
            name: [
                s[name]
                for t, s in rss
                if group[0] * WINDOW_S <= t - ledger.start < (group[-1] + 1) * WINDOW_S
                and t - ledger.start >= loop_s + 2
            ]
            for name in NODES
        }
        print(
            f'| {group[0]}-{group[-1] + 1} | '
            + ' | '.join(
                f'{np.mean(memory[n]):.0f} / {max(memory[n], default=np.nan):.0f}' for n in NODES
            )
            + f' | {np.median(latency):.0f} | {np.percentile(latency, 95):.0f} | '
            f'{sum(ledger.dropped.get(w, 0) for w in group)} |'
        )
    after_first_loop = [(t, s) for t, s in rss if t - ledger.start >= loop_s + 2]
    for name in NODES:
        minutes = np.array([(t - ledger.start) / 60 for t, _ in after_first_loop])
        values = np.array([s[name] for _, s in after_first_loop])
        slope = np.polyfit(minutes, values, 1)[0] if len(values) > 1 else float('nan')
        print(
            f'\n{name}: RSS after the first loop mean {values.mean():.0f} MB, max '
            f'{values.max():.0f} MB, trend {slope * 60:+.0f} MB per hour '
            f'({100 * slope * 60 / values.mean():+.1f} % per hour)',
            end='',
        )
    print()
    if ledger.dropped_stamps:
        position = (np.asarray(ledger.dropped_stamps) - ledger.first_stamp) / 1e9 * 15
        print(
            f'dropped frames in the first 10 frames of a loop (a new reference): '
            f'{(position < 10).sum()} of {len(position)}'
        )
    for name, values in sorted(diagnostics.items()):
        print(f'{name}: ' + ', '.join(f'{key} {value}' for key, value in values.items()))
    for name, values in sorted(work_p95_ms.items()):
        print(
            f'{name}: worker time per set, p95 over 5 s: median of reports '
            f'{np.median(values):.0f} ms, 90th percentile {np.percentile(values, 90):.0f} ms, '
            f'max {max(values):.0f} ms'
        )
    _draw(args.png, rss, ledger)
    samples = args.samples
    samples.parent.mkdir(parents=True, exist_ok=True)
    samples.write_text(
        json.dumps(
            {
                'rss_mb': [[t - ledger.start, s] for t, s in rss],
                'latency_ms_per_minute': {w: v for w, v in sorted(ledger.latency.items())},
                'dropped_per_minute': ledger.dropped,
            }
        )
    )
    print(f'curve: {args.png}, samples: {samples}')


if __name__ == '__main__':
    main()
