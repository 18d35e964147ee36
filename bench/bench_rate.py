"""Keeping up with an endoscope: both nodes (`tadf-bringup`, defaults) fed as a camera driver
feeds them, at --rate Hz, with a recorder of every output topic beside them on the same cores.

The feed (driver_feed.py): jpeg left images, compressedDepth (16UC1 png) published
--depth-lag frames after its image (as from a separate stereo node), one camera_info latched
before the stream, no mask (so the nodes run with `inputs.use_mask:=false` and the compressed
transports; nothing else is set). A sequence shorter than --frames is played forwards and
backwards (the motion stays continuous) with fresh stamps, --rate apart.

Prints the share of frames published on deformation/points; the latency the nodes add (from
the frame's last input published here, its depth, to its cloud received here) and from its
image, median and p95; each node's drops by cause and work per frame, its decoding and
publishing within it (its /diagnostics); the CPU time per frame of both nodes, the trainer,
the recorder and this feeder.

Run: .venv/bin/python bench/bench_rate.py [SEQUENCE_DIR] [--rate 30] [--frames 300]
     [--no-recorder] [--json FILE] [--tracker-param NAME:=VALUE] [--deformation-param NAME:=VALUE]
(without a sequence, the default 640 x 512 phantom is generated first)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from driver_feed import DEFORMATION_PARAMETERS, TRACKER_PARAMETERS, DriverFeed, feed_bag
from node_processes import BIN, NodeDiagnostics, node_pids

NAMESPACE = '/endoscope'
OUTPUTS = (
    'tracking/displacement',
    'tracking/keypoints',
    'tracking/heatmap',
    'tracking/heatmap/compressed',
    'tracking/reference',
    'deformation/points',
    'deformation/mesh',
    'deformation/targets',
    '/diagnostics',
)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process (its threads, not its children)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return sum(int(value) for value in fields[11:13]) / os.sysconf('SC_CLK_TCK')


def _processes(bringup: int, recorder: int | None) -> dict[str, int]:
    """The processes whose CPU time is counted: both nodes, the trainer (the deformation
    node's child), the recorder and this feeder."""
    pids = node_pids(bringup)
    listed = subprocess.run(['pgrep', '-P', str(pids['tadf-deformation'])], capture_output=True)
    for child in map(int, listed.stdout.split()):
        pids['trainer'] = child
    if recorder is not None:
        pids['recorder'] = recorder
    pids['feeder'] = os.getpid()
    return pids


def _percentiles(values: list[float]) -> str:
    if not values:
        return 'none'
    return f'median {np.median(values):.0f} ms, p95 {np.percentile(values, 95):.0f} ms'


def run(args: argparse.Namespace, bag: Path, out: Path) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from msg_adapters import deserialize, stamp_ns
    from msg_adapters.flavours import rclpy_class
    from tadf_ros.ros.dds import use_project_profile

    use_project_profile()  # as a driver run with the project's profile (large messages)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_rate', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    arrived: dict[int, float] = {}

    def on_points(data: bytes) -> None:
        arrived.setdefault(
            stamp_ns(deserialize(data, 'sensor_msgs/msg/PointCloud2')), time.monotonic()
        )

    node.create_subscription(
        rclpy_class('sensor_msgs/msg/PointCloud2'),
        f'{NAMESPACE}/deformation/points',
        on_points,
        QoSProfile(depth=50),
        raw=True,
    )
    diagnostics = NodeDiagnostics(node)
    feed = DriverFeed(node, bag)
    tracker = [f'--tracker-param={value}' for value in TRACKER_PARAMETERS + args.tracker_param]
    deformation = [
        f'--deformation-param={value}' for value in DEFORMATION_PARAMETERS + args.deformation_param
    ]
    bringup = subprocess.Popen(
        [str(BIN / 'tadf-bringup'), *tracker, *deformation],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    recorder = None
    try:
        started = time.monotonic()
        while len(diagnostics.active) < 2 and time.monotonic() - started < 120:
            executor.spin_once(timeout_sec=0.05)
        if len(diagnostics.active) < 2:
            raise SystemExit('the nodes did not become active within 120 s')
        if not args.no_recorder:
            recorder = subprocess.Popen(
                [
                    str(BIN / 'tadf-record'),
                    str(out / 'outputs'),
                    *(
                        topic if topic.startswith('/') else f'{NAMESPACE}/{topic}'
                        for topic in OUTPUTS
                    ),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        until = time.monotonic() + 2.0
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
        pids = _processes(bringup.pid, recorder.pid if recorder is not None else None)
        cpu_before = {name: _cpu_seconds(pid) for name, pid in pids.items()}
        period = 1.0 / args.rate
        stamps = feed.feed(
            executor,
            args.rate,
            args.frames,
            args.depth_lag,
            lambda k: int(2000e9 + k * period * 1e9),
        )
        until = time.monotonic() + 3.0
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
        cpu = {}
        for name, pid in pids.items():
            with contextlib.suppress(OSError):  # a process that ended meanwhile
                cpu[name] = (_cpu_seconds(pid) - cpu_before[name]) / args.frames * 1e3
    finally:
        if recorder is not None:
            recorder.send_signal(signal.SIGINT)
            recorder.wait(timeout=60)
        bringup.send_signal(signal.SIGINT)
        bringup.wait(timeout=90)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out_stamps = [stamp for stamp in stamps if stamp in arrived]
    from_depth = [1e3 * (arrived[s] - feed.published_depth[s]) for s in out_stamps]
    from_image = [1e3 * (arrived[s] - feed.published_image[s]) for s in out_stamps]
    print(
        f'{args.rate:g} Hz, {args.frames} frames, recorder {"off" if args.no_recorder else "on"}: '
        f'{len(out_stamps)} published ({100 * len(out_stamps) / args.frames:.1f} %); '
        f'latency the nodes add (from the depth) {_percentiles(from_depth)}; '
        f'from the image {_percentiles(from_image)}'
    )
    nodes = cpu.get('tadf-tracker', 0.0) + cpu.get('tadf-deformation', 0.0)
    print(
        f'  CPU ms per frame fed: both nodes {nodes:.1f} ('
        + ', '.join(f'{name} {value:.1f}' for name, value in cpu.items())
        + f'); available {os.cpu_count() * 1e3 / args.rate:.0f} on {os.cpu_count()} cores'
    )
    if args.json is not None:
        deformation = diagnostics.shown(()).get('tadf_deformation', {})  # its drops
        args.json.write_text(
            json.dumps(
                {
                    'fed': args.frames,
                    'published': [stamps.index(stamp) for stamp in out_stamps],
                    'from_depth_ms': from_depth,
                    'deformation_drops': {key: int(value) for key, value in deformation.items()},
                }
            )
        )
    timings = (
        'work_median_ms',
        'work_p95_ms',
        'decode_median_ms',
        'publish_median_ms',
        'latency_median_ms',
        'latency_p95_ms',
    )
    for name, shown in diagnostics.shown(timings).items():
        print(f'  {name}: {shown}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('sequence', type=Path, nargs='?')
    parser.add_argument('--rate', type=float, default=30.0, help='frames per second fed')
    parser.add_argument('--frames', type=int, default=300, help='frames fed')
    parser.add_argument('--depth-lag', type=int, default=2, help='frames the depth comes late')
    parser.add_argument('--no-recorder', action='store_true', help='no recorder beside the nodes')
    parser.add_argument(
        '--json', type=Path, help='also write the published frames, latencies and drops here'
    )
    parser.add_argument('--tracker-param', action='append', default=[], metavar='NAME:=VALUE')
    parser.add_argument('--deformation-param', action='append', default=[], metavar='NAME:=VALUE')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        bag = feed_bag(args.sequence, Path(folder), args.rate)
        run(args, bag, Path(folder))


if __name__ == '__main__':
    main()
