"""Recording topics of any standard type into a rosbag2 (MCAP by default).

Payloads are written as received CDR bytes. Each topic's subscription follows its publishers'
QoS (best effort if any publisher is), and their offered profiles are kept in the metadata.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer

from bags.qos import from_rclpy
from msg_adapters.flavours import TYPESTORE, rclpy_class
from tadf_ros.errors import BagError, ConfigError
from tadf_ros.ros.dds import use_project_profile

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
RECORD_DEPTH = 200


# logged once every topic has a subscription (tadf-demo starts its player after it)
ALL_SUBSCRIBED = 'subscribed to every topic'


class BagRecorder:
    """Records ``topics`` through ``node``; call ``discover`` until all are subscribed."""

    def __init__(self, node: Any, out: Path, topics: list[str], storage: str = 'mcap') -> None:
        if not topics:
            raise ConfigError('give at least one topic to record')
        if out.exists():
            raise BagError(f'{out} exists already')
        self.node = node
        self.topics = [node.resolve_topic_name(topic) for topic in topics]
        self.counts = dict.fromkeys(self.topics, 0)
        self._writer = Writer(out, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._lock = threading.Lock()
        self._connections: dict[str, Any] = {}
        self._subscriptions: list[Any] = []
        self._warned: set[str] = set()
        self._closed = False
        self.failure: OSError | None = None  # why writing stopped (a full disk), if it did
        self._timer = node.create_timer(0.05, self.discover)

    @property
    def pending(self) -> list[str]:
        """Topics not subscribed yet (no publisher seen)."""
        return [topic for topic in self.topics if topic not in self._connections]

    def discover(self) -> None:
        if not self.pending:
            return
        types = dict(self.node.get_topic_names_and_types())
        for topic in self.pending:
            if topic not in types:
                continue
            msgtype = types[topic][0]
            if msgtype not in TYPESTORE.types:
                if topic not in self._warned:
                    self.node.get_logger().warning(
                        f'{topic}: type {msgtype} is not a standard message; not recorded'
                    )
                    self._warned.add(topic)
                continue
            self._subscribe(topic, msgtype)
        if not self.pending:
            self.node.get_logger().info(f'{ALL_SUBSCRIBED}: {len(self.topics)}')

    def _subscribe(self, topic: str, msgtype: str) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        infos = self.node.get_publishers_info_by_topic(topic)
        offered = [info.qos_profile for info in infos]
        best_effort = any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in offered)
        transient = bool(offered) and all(
            p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered
        )
        qos = QoSProfile(
            depth=RECORD_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT
            if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
        )
        with self._lock:
            if self._closed:
                return
            try:
                self._connections[topic] = self._writer.add_connection(
                    topic,
                    msgtype,
                    typestore=TYPESTORE,
                    offered_qos_profiles=[from_rclpy(p) for p in offered[:1]],
                )
            except OSError as error:
                self.failure, self._closed = error, True
                return
        self._subscriptions.append(
            self.node.create_subscription(
                rclpy_class(msgtype),
                topic,
                lambda data, t=topic: self._write(t, data),
                qos,
                raw=True,
            )
        )

    def _write(self, topic: str, data: bytes) -> None:
        stamp = self.node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            try:
                self._writer.write(self._connections[topic], stamp, data)
            except OSError as error:
                self.failure, self._closed = error, True
                return
            self.counts[topic] += 1

    def close(self) -> None:
        with self._lock:
            if self._writer is None:
                return
            self._closed = True
            try:
                self._writer.close()
            except OSError as error:  # the footer and metadata did not fit either
                self.failure = self.failure or error
            self._writer = None
        self.node.destroy_timer(self._timer)
        for subscription in self._subscriptions:
            self.node.destroy_subscription(subscription)


def record(
    out: Path,
    topics: list[str],
    storage: str,
    stop: threading.Event,
    on_start: Callable[[BagRecorder], None] | None = None,
) -> dict[str, int]:
    """Record ``topics`` into ``out`` until ``stop`` is set; returns messages per topic."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    use_project_profile()
    # sys.argv is not ROS arguments: a NAME:=VALUE of it would be taken as a remap
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('tadf_recorder')
    recorder = None
    try:
        recorder = BagRecorder(node, out, topics, storage=storage)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if on_start is not None:
            on_start(recorder)
        while not stop.is_set() and recorder.failure is None:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if recorder is not None:
            recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()
    if recorder.failure is not None:
        raise BagError(
            f'cannot write {out}: {recorder.failure.strerror or recorder.failure}; '
            f'recording stopped after {sum(recorder.counts.values())} message(s); '
            'tadf-play and bags.reading recover those that reached the disk'
        )
    return dict(recorder.counts)
