"""Watching an output topic from outside the nodes: count its messages until enough came."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

from msg_adapters.flavours import rclpy_class
from tadf_ros.errors import TadfError


def count_messages(
    topic: str,
    msgtype: str,
    expected: int,
    idle_timeout_s: float,
    producers: list[subprocess.Popen],
    watched: list[tuple[subprocess.Popen, str]],
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Messages received on ``topic`` until ``expected`` came, or until every producer has
    exited and none came for ``idle_timeout_s``. A ``watched`` process that exits raises a
    TadfError with its message."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    context = rclpy.context.Context()
    rclpy.init(args=[], context=context)  # sys.argv is not ROS arguments
    node = rclpy.create_node('tadf_output_watch', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received = []
    node.create_subscription(
        rclpy_class(msgtype),
        topic,
        lambda data: received.append(time.monotonic()),
        QoSProfile(depth=100),
        raw=True,
    )
    last_change, last_count = time.monotonic(), 0
    try:
        while len(received) < expected:
            executor.spin_once(timeout_sec=0.1)
            if len(received) != last_count:
                last_count, last_change = len(received), time.monotonic()
                if progress is not None:
                    progress(last_count, expected)
            producing = any(p.poll() is None for p in producers)
            if not producing and time.monotonic() - last_change > idle_timeout_s:
                break
            for process, message in watched:
                if process.poll() is not None:
                    raise TadfError(message)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return len(received)
