"""`tadf-bringup`: the tracker and deformation nodes as separate processes, with params files."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

from tadf_ros import contract
from tadf_ros.cli.commands import child_command
from tadf_ros.cli.common import run_command
from tadf_ros.errors import CommandError
from tadf_ros.resources import params_directory
from tadf_ros.ros.dds import use_project_profile

NODES = (('tadf-tracker', 'tracker.yaml'), ('tadf-deformation', 'deformation.yaml'))


def node_commands(
    namespace: str, params_dir: Path, overrides: dict[str, list[str]], autostart: bool = True
) -> list[list[str]]:
    commands = []
    for executable, params_file in NODES:
        path = params_dir / params_file
        if not path.exists():
            raise CommandError(f'missing parameters file {path}')
        command = child_command(
            executable, '--ros-args', '-r', f'__ns:={namespace}', '--params-file', str(path)
        )
        if not autostart:
            command += ['-p', 'lifecycle.autostart:=false']
        for assignment in overrides.get(executable, []):
            command += ['-p', assignment]
        commands.append(command)
    return commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-bringup',
        description='Start tadf-tracker and tadf-deformation as separate '
        'processes in one namespace, each with its parameters file; stop both on SIGINT.',
    )
    parser.add_argument(
        '--namespace',
        default=contract.DEFAULT_NAMESPACE,
        help=f'namespace of both nodes (default {contract.DEFAULT_NAMESPACE})',
    )
    parser.add_argument(
        '--params', type=Path, default=None, help='folder with tracker.yaml and deformation.yaml'
    )
    parser.add_argument(
        '--tracker-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='override a tracker parameter (repeatable)',
    )
    parser.add_argument(
        '--deformation-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='override a deformation parameter',
    )
    parser.add_argument(
        '--unconfigured',
        action='store_true',
        help='leave both nodes unconfigured for a lifecycle manager (default: '
        'they configure and activate themselves)',
    )
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    params_dir = args.params or params_directory()
    commands = node_commands(
        args.namespace,
        params_dir,
        {'tadf-tracker': args.tracker_param, 'tadf-deformation': args.deformation_param},
        autostart=not args.unconfigured,
    )
    use_project_profile()
    processes = [subprocess.Popen(command) for command in commands]
    stopping = []

    def stop(*_: object) -> None:
        stopping.append(True)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        while not stopping and all(p.poll() is None for p in processes):
            time.sleep(0.1)
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes:
            try:
                process.wait(timeout=90)
            except subprocess.TimeoutExpired:
                process.kill()
    failed = [
        name
        for (name, _), p in zip(NODES, processes, strict=True)
        if p.returncode not in (0, -signal.SIGINT)
    ]
    if failed and not stopping:
        raise CommandError(f'{", ".join(failed)} exited early')
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
