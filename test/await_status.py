"""Wait until a node's /diagnostics status has a value of at least some number, from wherever
this runs (e.g. inside one of network_hosts. namespaces):
``await_status.py NAME KEY MINIMUM TIMEOUT_S``; exit 0 when it does, 1 (printing the last
values) when it did not in time."""

import sys

from ros_helpers import DIAGNOSTICS, Collector, spin_until


def main(argv: list[str]) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tadf_ros.ros.dds import use_project_profile

    name, key, minimum, timeout = argv[0], argv[1], float(argv[2]), float(argv[3])
    use_project_profile()
    rclpy.init()
    node = rclpy.create_node('await_status')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    collector = Collector(node, {DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'})

    def reached() -> bool:
        value = collector.last_status(name).get(key)
        return value is not None and float(value) >= minimum

    try:
        if spin_until(executor, reached, timeout):
            return 0
        print(
            f'{name} {key} stayed under {minimum} for {timeout} s: {collector.last_status(name)}',
            file=sys.stderr,
        )
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
