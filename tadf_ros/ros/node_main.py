"""Running a node as a console script: `--ros-args` handling, clean shutdown, one-line errors."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tadf_ros.errors import TadfError
from tadf_ros.ros.dds import use_project_profile


def spin_node(factory: Callable[[], Any], argv: list[str] | None = None) -> int:
    try:
        return _spin(factory, sys.argv if argv is None else argv)
    except KeyboardInterrupt:  # SIGINT delivered after rclpy had already ended the spin
        return 0


def _spin(factory: Callable[[], Any], argv: list[str]) -> int:
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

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
        # rclpy ends the spin on SIGINT and Python raises KeyboardInterrupt for it too, at a
        # moment of its own: it must not cut the teardown (the trainer process, the checkpoint)
        # short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            node.finish()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
