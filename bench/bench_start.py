"""The first seconds of a stream: both nodes started with their defaults (`tadf-bringup`, the
compressed transports set unless --raw), a driver-like stream (jpeg images, png mask,
compressedDepth, 15 Hz; or raw) played 1 s after both report
`lifecycle_state: active` on /diagnostics; prints which of the first frames come out on
deformation/points and the drops in the first 5 s.

Run: .venv/bin/python bench/bench_start.py SEQUENCE_DIR [--runs 3] [--raw]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from node_processes import BIN, NodeDiagnostics, bag_messages

POINTS = '/endoscope/deformation/points'


def _run(
    messages: list[tuple[int, bytes, str, str]], frames: int, compressed: bool
) -> tuple[list[int], dict]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from msg_adapters import deserialize, stamp_ns
    from msg_adapters.flavours import rclpy_class
    from tadf_ros import contract

    image = contract.in_namespace(contract.DEFAULT_NAMESPACE, contract.LEFT_IMAGE) + (
        '/compressed' if compressed else ''
    )
    stamps = sorted(
        stamp_ns(deserialize(data, msgtype))
        for _, data, msgtype, topic in messages
        if topic == image
    )[:frames]
    from tadf_ros.ros.dds import use_project_profile

    use_project_profile()  # as a driver run with the project's profile (large messages)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_start', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    seen: list[int] = []

    def on_points(data: bytes) -> None:
        seen.append(stamp_ns(deserialize(data, 'sensor_msgs/msg/PointCloud2')))

    node.create_subscription(
        rclpy_class('sensor_msgs/msg/PointCloud2'),
        POINTS,
        on_points,
        QoSProfile(depth=200),
        raw=True,
    )
    diagnostics = NodeDiagnostics(node)
    # the driver's publishers exist before the nodes start (as a running robot's do); it
    # streams from 1 s after both nodes report active, at the bag's 15 Hz
    publishers = {
        topic: node.create_publisher(rclpy_class(msgtype), topic, QoSProfile(depth=10))
        for _, _, msgtype, topic in messages
    }
    transports = ['transport.image:=compressed', 'transport.mask:=compressed']
    arguments = [f'--tracker-param={value}' for value in transports] + [
        f'--deformation-param={value}'
        for value in (*transports, 'transport.depth:=compressedDepth')
    ]
    if not compressed:
        arguments = []
    started = time.monotonic()
    bringup = subprocess.Popen(
        [str(BIN / 'tadf-bringup'), *arguments],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        while len(diagnostics.active) < 2 and time.monotonic() - started < 120:
            executor.spin_once(timeout_sec=0.05)
        ready = time.monotonic() - started
        until = time.monotonic() + 1.0
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
        first, start = messages[0][0], time.monotonic()
        for bag_time, data, _, topic in messages:
            if bag_time - first >= frames / 15.0 * 1e9:
                break
            while time.monotonic() - start < (bag_time - first) / 1e9:
                executor.spin_once(timeout_sec=0.002)
            publishers[topic].publish(data)
        until = time.monotonic() + 3.0
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
    finally:
        bringup.send_signal(signal.SIGINT)
        bringup.wait(timeout=90)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out = [stamps.index(s) for s in seen if s in stamps]
    summary = {
        'ready_s': round(ready, 1),
        **diagnostics.shown(('work_median_ms', 'work_p95_ms', 'latency_p95_ms')),
    }
    return out, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('sequence', type=Path)
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--frames', type=int, default=75, help='frames played (default 75: 5 s)')
    parser.add_argument('--raw', action='store_true', help='raw images and depth instead')
    args = parser.parse_args()
    from bags.from_endonerf import convert

    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'bag'
        convert(args.sequence, bag, fps=15.0, start_stamp_s=1000.0, compressed=not args.raw)
        messages = bag_messages(bag)
        for run in range(args.runs):
            out, summary = _run(messages, args.frames, not args.raw)
            lost = sorted(set(range(args.frames)) - set(out))
            print(
                f'run {run + 1}: frame 0 out: {0 in out}; {len(out)} of {args.frames} out; '
                f'lost {lost[:12]}{" ..." if len(lost) > 12 else ""}; {summary}',
                flush=True,
            )


if __name__ == '__main__':
    main()
