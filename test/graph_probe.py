"""A stranger on the network (run in one of network_hosts' namespaces): for SECONDS it lists the
topics it discovers and publishes a target at X metres on deformation/targets/add every 0.2 s.
``graph_probe.py SECONDS X``; prints the topics it saw (one per line, its own left out)."""

import sys
import time


def main(argv: list[str]) -> int:
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor

    from tadf_ros import contract

    seconds, x = float(argv[0]), float(argv[1])
    rclpy.init()
    node = rclpy.create_node('graph_probe', namespace='/endoscope')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    publisher = node.create_publisher(PointStamped, contract.DEFORMATION_TARGETS_ADD, 10)
    own = node.resolve_topic_name(contract.DEFORMATION_TARGETS_ADD)
    seen: set[str] = set()
    target = PointStamped()
    target.point.x, target.point.z = x, 0.1
    try:
        until = time.monotonic() + seconds
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.2)
            target.header.stamp = node.get_clock().now().to_msg()
            publisher.publish(target)
            seen.update(name for name, _ in node.get_topic_names_and_types())
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    # the probe's own topics and those every node has
    print('\n'.join(sorted(seen - {own, '/rosout', '/parameter_events'})))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
