"""A camera driver's feed, from a compressed bag (`tadf-bag-from-endonerf --compressed`): jpeg
left images, compressedDepth published some frames after its image (as from a separate stereo
node), one camera_info latched before the stream, no mask. A bag shorter than the feed is
played forwards and backwards (the motion stays continuous) with fresh stamps.

As a module: `DriverFeed` on a node of the caller's (bench_rate.py). As a process (in one of
network_hosts. namespaces, bench_network_faults.py), stamped with the wall clock as a live driver
stamps: .venv/bin/python bench/driver_feed.py BAG [--rate 15] [--frames 300] [--depth-lag 2]
[--stamps-out FILE] [--subscribers image:=2 depth:=1] (prints 'feeding' as it starts)
"""

from __future__ import annotations

import argparse
import json
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from node_processes import bag_messages

# what the nodes are told of this feed (besides it, their defaults)
TRACKER_PARAMETERS = ['inputs.use_mask:=false', 'transport.image:=compressed']
DEFORMATION_PARAMETERS = [*TRACKER_PARAMETERS, 'transport.depth:=compressedDepth']


def _frames(bag: Path) -> tuple[list[dict[str, tuple[bytes, str, str]]], tuple[bytes, str, str]]:
    """Per frame, stream -> (CDR, type, topic) for the image and the depth; the first
    camera_info."""
    by_stamp: dict[int, dict[str, tuple[bytes, str, str]]] = {}
    camera_info = None
    for timestamp, data, msgtype, topic in bag_messages(bag):
        entry = (data, msgtype, topic)
        if topic.endswith('left/camera_info'):
            camera_info = camera_info or entry
        elif topic.endswith('left/image_rect/compressed'):
            by_stamp.setdefault(timestamp, {})['image'] = entry
        elif topic.endswith('depth/image/compressedDepth'):
            by_stamp.setdefault(timestamp, {})['depth'] = entry
    if camera_info is None:
        raise SystemExit(f'{bag} has no left/camera_info')
    return [by_stamp[stamp] for stamp in sorted(by_stamp)], camera_info


def feed_bag(sequence: Path | None, folder: Path, rate_hz: float) -> Path:
    """The compressed bag a feed plays, in ``folder``: ``sequence`` (an EndoNeRF folder; None:
    the default 640 x 512 phantom, generated first) at ``rate_hz``."""
    from bags.from_endonerf import convert
    from tadf_ros.data.phantom import write_phantom
    from tadf_ros.data.phantom_scene import PhantomConfig

    sequence = sequence or write_phantom(folder / 'phantom', PhantomConfig())
    bag = folder / 'bag'
    convert(sequence, bag, fps=rate_hz, start_stamp_s=1000.0, compressed=True)
    return bag


def restamped(data: bytes, stamp_ns: int) -> bytes:
    """The CDR message with its header stamp replaced (the header leads every message fed)."""
    seconds, nanoseconds = divmod(stamp_ns, 10**9)
    return data[:4] + struct.pack('<iI', seconds, nanoseconds) + data[12:]


class DriverFeed:
    """The bag's frames as publishers of ``node`` (camera_info latched at once)."""

    def __init__(self, node: Any, bag: Path) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from msg_adapters.flavours import rclpy_class

        self._frames, camera_info = _frames(bag)
        count = len(self._frames)
        self._order = list(range(count)) + list(range(count - 2, 0, -1))
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        info_data, info_type, info_topic = camera_info
        self._info = node.create_publisher(rclpy_class(info_type), info_topic, latched)
        self._info.publish(restamped(info_data, 0))
        self._publishers = {
            stream: node.create_publisher(rclpy_class(msgtype), topic, QoSProfile(depth=5))
            for stream, (_, msgtype, topic) in self._frames[0].items()
        }
        self.published_image: dict[int, float] = {}  # stamp -> time.monotonic() published
        self.published_depth: dict[int, float] = {}

    def await_subscribers(self, executor: Any, counts: dict[str, int], timeout_s: float) -> None:
        """Spin until each stream's publisher has ``counts[stream]`` subscriptions matched."""
        until = time.monotonic() + timeout_s
        while any(self._publishers[s].get_subscription_count() < n for s, n in counts.items()):
            if time.monotonic() > until:
                raise SystemExit(f'the subscribers {counts} were not all matched in {timeout_s} s')
            executor.spin_once(timeout_sec=0.05)

    def feed(
        self,
        executor: Any,
        rate_hz: float,
        frames: int,
        depth_lag: int,
        stamp_of: Callable[[int], int],
    ) -> list[int]:
        """Publish ``frames`` frames at ``rate_hz`` (spinning ``executor`` between them), the
        k-th image stamped ``stamp_of(k)`` when it is published; the stamps fed."""
        period = 1.0 / rate_hz
        stamps: list[int] = []
        start = time.monotonic()
        for tick in range(frames + depth_lag):
            while time.monotonic() - start < tick * period:
                executor.spin_once(timeout_sec=min(0.002, period / 4))
            if tick < frames:
                stamps.append(stamp_of(tick))
                self._publish('image', tick, stamps[tick], self.published_image)
            if tick >= depth_lag:
                index = tick - depth_lag
                self._publish('depth', index, stamps[index], self.published_depth)
        return stamps

    def _publish(self, stream: str, index: int, stamp: int, published: dict[int, float]) -> None:
        data = self._frames[self._order[index % len(self._order)]][stream][0]
        self._publishers[stream].publish(restamped(data, stamp))
        published[stamp] = time.monotonic()


def main() -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tadf_ros.ros.dds import use_project_profile

    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('bag', type=Path)
    parser.add_argument('--rate', type=float, default=15.0, help='frames per second fed')
    parser.add_argument('--frames', type=int, default=300, help='frames fed')
    parser.add_argument('--depth-lag', type=int, default=2, help='frames the depth comes late')
    parser.add_argument('--stamps-out', type=Path, help='write the stamps fed here (JSON)')
    parser.add_argument(
        '--subscribers',
        nargs='+',
        default=[],
        metavar='STREAM:=N',
        help='before feeding, wait (60 s at most) until the image or depth has N subscribers',
    )
    args = parser.parse_args()
    use_project_profile()  # as a driver run with the project's profile (large messages)
    rclpy.init()
    node = rclpy.create_node('driver_feed')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        feed = DriverFeed(node, args.bag)
        counts = dict(entry.split(':=') for entry in args.subscribers)
        feed.await_subscribers(executor, {s: int(n) for s, n in counts.items()}, 60.0)
        print('feeding', flush=True)
        stamps = feed.feed(
            executor, args.rate, args.frames, args.depth_lag, lambda _: time.time_ns()
        )
        if args.stamps_out is not None:
            args.stamps_out.write_text(json.dumps(stamps))
        until = time.monotonic() + 1.0  # the last frames' reliable repairs
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
