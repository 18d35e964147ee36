"""Publishing a rosbag2 into the ROS graph by recorded time, like `ros2 bag play`.

Payloads are forwarded as the recorded CDR bytes, never deserialised.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bags.qos import to_rclpy
from bags.reading import open_bag, recovery_note
from msg_adapters.flavours import rclpy_class
from tadf_ros.errors import BagError, ConfigError, TadfError
from tadf_ros.ros.dds import use_project_profile


@dataclass
class PlayOptions:
    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    duration_s: float | None = None
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float | None = None
    delay_s: float = 0.0
    wait_for_subscribers_s: float = 0.0
    # topic -> subscribers to wait for (1 where not given)
    subscribers: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.rate <= 0:
            raise ConfigError(f'--rate must be positive, got {self.rate}')
        if self.start_offset_s < 0:
            raise ConfigError(f'--start-offset must not be negative, got {self.start_offset_s}')
        if self.duration_s is not None and self.duration_s <= 0:
            raise ConfigError(f'--duration must be positive, got {self.duration_s}')
        if self.clock_hz is not None and self.clock_hz <= 0:
            raise ConfigError(f'--clock must be positive, got {self.clock_hz}')
        if any(count < 1 for count in self.subscribers.values()):
            raise ConfigError(f'--subscribers counts must be at least 1, got {self.subscribers}')


class BagPlayer:
    """Plays one bag through ``node``'s publishers (one per selected topic)."""

    def __init__(self, node: Any, bag: Path, options: PlayOptions) -> None:
        self.node = node
        self.options = options
        self.reader = open_bag(bag)
        self.published = 0
        note = recovery_note(self.reader)
        if note is not None:
            node.get_logger().warning(note)
        available = {c.topic for c in self.reader.connections}
        wanted = set(options.topics) if options.topics else available
        missing = wanted - available
        if missing:
            self.reader.close()
            raise BagError(f'bag {bag} has no topic(s) {sorted(missing)}')
        self.connections = [c for c in self.reader.connections if c.topic in wanted]
        self.publishers: dict[int, Any] = {}
        by_topic: dict[str, Any] = {}
        for connection in self.connections:
            name = options.remap.get(connection.topic, connection.topic)
            if name not in by_topic:
                qos_profiles = getattr(connection.ext, 'offered_qos_profiles', None) or [None]
                by_topic[name] = node.create_publisher(
                    rclpy_class(connection.msgtype), name, to_rclpy(qos_profiles[0])
                )
            self.publishers[connection.id] = by_topic[name]
        self._by_topic = by_topic
        self.clock_publisher = None
        if options.clock_hz:
            from rclpy.qos import QoSProfile

            self.clock_publisher = node.create_publisher(
                rclpy_class('rosgraph_msgs/msg/Clock'), '/clock', QoSProfile(depth=1)
            )

    def close(self) -> None:
        self.reader.close()

    def wait_for_delivery(self, timeout_s: float = 5.0) -> bool:
        """Wait until reliable subscribers acknowledged everything (so that nothing is lost
        when the process exits right after the last message)."""
        from rclpy.duration import Duration

        return all(
            publisher.wait_for_all_acked(Duration(seconds=timeout_s))
            for publisher in set(self.publishers.values())
        )

    def _wait_for_subscribers(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.options.wait_for_subscribers_s
        wanted = [
            (publisher, self.options.subscribers.get(topic, 1))
            for topic, publisher in self._by_topic.items()
        ]
        if self.clock_publisher:
            wanted.append((self.clock_publisher, 1))
        while time.monotonic() < deadline and not stop.is_set():
            if all(p.get_subscription_count() >= count for p, count in wanted):
                return
            time.sleep(0.05)

    def _publish_clock(self, bag_time_ns: int) -> None:
        from rclpy.time import Time

        message = rclpy_class('rosgraph_msgs/msg/Clock')()
        message.clock = Time(nanoseconds=bag_time_ns).to_msg()
        self.clock_publisher.publish(message)

    def _sleep_until(
        self, wall_target: float, bag_target_ns: int, bag_of_wall, stop: threading.Event
    ) -> None:
        period = 1.0 / self.options.clock_hz if self.clock_publisher else None
        while not stop.is_set():
            remaining = wall_target - time.monotonic()
            if remaining <= 0:
                return
            if period is None:
                stop.wait(remaining)
                continue
            stop.wait(min(remaining, period))
            self._publish_clock(min(bag_of_wall(time.monotonic()), bag_target_ns))

    def play_once(self, stop: threading.Event) -> int:
        start_ns = self.reader.start_time + round(self.options.start_offset_s * 1e9)
        stop_ns = None
        if self.options.duration_s is not None:
            stop_ns = start_ns + round(self.options.duration_s * 1e9)
        wall_start = time.monotonic()
        rate = self.options.rate

        def bag_of_wall(wall: float) -> int:
            return start_ns + round((wall - wall_start) * rate * 1e9)

        count = 0
        for connection, timestamp, data in self.reader.messages(
            connections=self.connections, start=start_ns, stop=stop_ns
        ):
            target = wall_start + (timestamp - start_ns) / 1e9 / rate
            self._sleep_until(target, timestamp, bag_of_wall, stop)
            if stop.is_set():
                break
            if self.clock_publisher is not None:
                self._publish_clock(timestamp)
            self.publishers[connection.id].publish(bytes(data))
            count += 1
        self.published += count
        return count

    def play(self, stop: threading.Event | None = None) -> int:
        """Publish the bag (repeatedly with ``loop``) until done or ``stop`` is set."""
        stop = stop or threading.Event()
        if self.options.wait_for_subscribers_s > 0:
            self._wait_for_subscribers(stop)
        if self.options.delay_s > 0:
            stop.wait(self.options.delay_s)
        while not stop.is_set():
            try:
                played = self.play_once(stop)
            except TadfError:
                raise
            except Exception as error:  # rosbags raises several types for damaged bags
                raise BagError(
                    f'bag ends early or is damaged after {self.published} messages: {error}'
                ) from None
            if not self.options.loop or played == 0:
                break
        return self.published


def play(bag: Path, options: PlayOptions, stop: threading.Event | None = None) -> int:
    """Play ``bag`` once (or looping, until ``stop`` is set) on a node of its own; returns the
    messages published."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    use_project_profile()
    # sys.argv is not ROS arguments: a NAME:=VALUE of it would be taken as a remap
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('tadf_player')
    player = None
    try:
        player = BagPlayer(node, bag, options)
        count = player.play(stop)
        if not player.wait_for_delivery():
            print(
                'some reliable subscribers did not acknowledge the last messages within 5 s',
                file=sys.stderr,
            )
        return count
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        rclpy.try_shutdown()
