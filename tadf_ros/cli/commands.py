"""The console scripts of the package and how to start one as a child process.

Children are started as ``python -m MODULE`` with this interpreter, so they are found wherever
the package is installed (a venv's bin/, colcon's lib/tadf_ros/, a source checkout).
"""

from __future__ import annotations

import sys

CONSOLE_SCRIPTS = {
    'tadf-tracker': 'tadf_ros.nodes.tracker_main',
    'tadf-deformation': 'tadf_ros.nodes.deformation_main',
    'tadf-bringup': 'tadf_ros.cli.bringup',
    'tadf-phantom': 'tadf_ros.cli.phantom',
    'tadf-eval': 'tadf_ros.cli.eval',
    'tadf-demo': 'tadf_ros.cli.demo',
    'tadf-bag-from-endonerf': 'tadf_ros.cli.bag_from_endonerf',
    'tadf-play': 'tadf_ros.cli.play',
    'tadf-record': 'tadf_ros.cli.record',
}


def child_command(script: str, *args: str) -> list[str]:
    """The command line that runs console script ``script`` with ``args``."""
    return [sys.executable, '-m', CONSOLE_SCRIPTS[script], *map(str, args)]
