"""Running a node as a console script: `--ros-args` handling, clean shutdown, one-line errors."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tadf_ros.errors import TadfError
from tadf_ros.ros.dds import use_project_profile


def spin_node(factory: Callable[[], Any], argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = sys.argv if argv is None else argv
    if '-h' in argv[1:] or '--help' in argv[1:]:
        print(
            f'usage: {argv[0]} [--ros-args [-r FROM:=TO] [-p NAME:=VALUE] '
            '[--params-file FILE] ...]\n\nA tadf_ros node; its parameters and topics are '
            'documented in docs/interfaces.md.'
        )
        return 0
    profile = use_project_profile()
    rclpy.init(args=argv)
    node = None
    try:
        node = factory()
        node.get_logger().info(profile)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except TadfError as error:
        print(f'{Path(argv[0]).name}: error: {error}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.finish()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
