"""End-to-end latency, drops and memory of the two nodes while a bag plays at 15 Hz.

Latency of an output = its arrival here minus the arrival of the left image with the same
stamp (both through DDS on this machine). Memory: resident set size of both node processes
sampled while the bag plays in a loop for --loop-seconds.

Run: .venv/bin/python bench/bench_pipeline.py [--bag BAG] [--loop-seconds 600]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from node_processes import BIN, node_pids, rss_mb

TOPICS = {
    '/endoscope/left/image_rect': 'sensor_msgs/msg/Image',
    '/endoscope/tracking/displacement': 'sensor_msgs/msg/Image',
    '/endoscope/deformation/points': 'sensor_msgs/msg/PointCloud2',
}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--bag', type=Path)
    parser.add_argument('--loop-seconds', type=float, default=0.0)
    args = parser.parse_args()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from bags.from_endonerf import convert
    from msg_adapters import deserialize, stamp_ns
    from msg_adapters.flavours import rclpy_class
    from tadf_ros.data.phantom import write_phantom
    from tadf_ros.data.phantom_scene import PhantomConfig

    folder = Path(tempfile.mkdtemp())
    bag = args.bag
    if bag is None:
        bag = folder / 'bag'
        convert(write_phantom(folder / 'seq', PhantomConfig(frames=60)), bag)
    from tadf_ros.ros.dds import use_project_profile

    use_project_profile()
    rclpy.init()
    node = rclpy.create_node('bench_pipeline')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    arrivals: dict[str, dict[int, float]] = {topic: {} for topic in TOPICS}

    def receive(topic: str, data: bytes) -> None:
        arrivals[topic][stamp_ns(deserialize(data, TOPICS[topic]))] = time.monotonic()

    for topic, msgtype in TOPICS.items():
        node.create_subscription(
            rclpy_class(msgtype),
            topic,
            lambda data, t=topic: receive(t, data),
            QoSProfile(depth=100),
            raw=True,
        )
    bringup = subprocess.Popen(
        [str(BIN / 'tadf-bringup')], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 60
        while node.count_publishers('/endoscope/deformation/points') == 0:
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline:
                raise SystemExit('the nodes did not come up')
        time.sleep(3)
        player = subprocess.Popen(
            [str(BIN / 'tadf-play'), str(bag), '--wait-for-subscribers', '30', '--delay', '1'],
            stdout=subprocess.DEVNULL,
        )
        while player.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 10
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        images = arrivals['/endoscope/left/image_rect']
        print(f'{len(images)} input frames at 15 Hz (640 x 512)\n')
        print(
            '| output | frames out | dropped | median latency (ms) | p95 latency (ms) |\n'
            '|---|---|---|---|---|'
        )
        for topic in list(TOPICS)[1:]:
            latency = [
                1000 * (arrivals[topic][s] - images[s]) for s in images if s in arrivals[topic]
            ]
            print(
                f'| {topic} | {len(latency)} | {len(images) - len(latency)} | '
                f'{np.median(latency):.0f} | {np.percentile(latency, 95):.0f} |'
            )
        if args.loop_seconds > 0:
            pids = node_pids(bringup.pid)
            looping = subprocess.Popen(
                [str(BIN / 'tadf-play'), str(bag), '--loop'], stdout=subprocess.DEVNULL
            )
            samples = []
            start = time.monotonic()
            while time.monotonic() - start < args.loop_seconds:
                executor.spin_once(timeout_sec=0.5)
                if not samples or time.monotonic() - samples[-1][0] >= 10:
                    samples.append((time.monotonic(), {n: rss_mb(p) for n, p in pids.items()}))
            looping.send_signal(signal.SIGINT)
            looping.wait(timeout=30)
            print(f'\nresident memory over a {args.loop_seconds:.0f} s looped replay (MB):\n')
            print('| node | at start | after 1/2 | at the end | max |\n|---|---|---|---|---|')
            for name in pids:
                values = [s[1][name] for s in samples]
                print(
                    f'| {name} | {values[0]:.0f} | {values[len(values) // 2]:.0f} | '
                    f'{values[-1]:.0f} | {max(values):.0f} |'
                )
    finally:
        bringup.send_signal(signal.SIGINT)
        bringup.wait(timeout=120)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
