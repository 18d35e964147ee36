"""Running a node as a console script: `--ros-args` handling, clean shutdown, one-line errors."""

from __future__ import annotations

import faulthandler
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tadf_ros.allocator import keep_freed_memory
from tadf_ros.errors import TadfError
from tadf_ros.ros.dds import use_project_profile


def _exit_quietly(signum: int, frame: object) -> None:
    raise SystemExit(0)


def quiet_until_spinning() -> None:
    """SIGINT before the node spins (while its modules import, seconds on a loaded machine)
    ends the process with status 0 and no traceback, as it does once the node spins; the
    first thing a node's console script calls."""
    signal.signal(signal.SIGINT, _exit_quietly)


def spin_node(factory: Callable[[], Any], argv: list[str] | None = None) -> int:
    try:
        return _spin(factory, sys.argv if argv is None else argv)
    except KeyboardInterrupt:  # SIGINT delivered after rclpy had already ended the spin
        return 0


def _spin(factory: Callable[[], Any], argv: list[str]) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation

    if '-h' in argv[1:] or '--help' in argv[1:]:
        print(
            f'usage: {argv[0]} [--ros-args [-r FROM:=TO] [-p NAME:=VALUE] '
            '[--params-file FILE] ...]\n\nA tadf_ros node; its parameters and topics are '
            'documented in docs/interfaces.md.'
        )
        return 0
    # a crash in native code (rcl, the middleware) prints the Python stacks that led to it
    faulthandler.enable()
    keep_freed_memory()
    profile = use_project_profile()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    rclpy.init(args=argv)
    node = None
    try:
        node = factory()
        node.autostart()
        node.get_logger().info(profile)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except TadfError as error:
        print(f'{Path(argv[0]).name}: error: {error}', file=sys.stderr)
        return 2
    except rclpy_implementation.RCLError:
        # SIGINT shuts the context down while the executor builds its next wait set ("the
        # given context is not valid"): the node was asked to stop, it did not fail
        if rclpy.ok():
            raise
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
