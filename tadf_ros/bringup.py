"""`tadf-bringup`: the tracker and deformation nodes as separate processes, with params files."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

from tadf_ros import topics
from tadf_ros.cli import CommandError, run_command
from tadf_ros.dds import use_project_profile

NODES = (('tadf-tracker', 'tracker.yaml'), ('tadf-deformation', 'deformation.yaml'))


def default_params_dir() -> Path:
    """The params folder of a source checkout, else of the installed share directory."""
    source = Path(__file__).resolve().parents[1] / 'params'
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory('tadf_ros')) / 'params'
    except (ImportError, LookupError):
        return Path(sys.prefix) / 'share' / 'tadf_ros' / 'params'


def node_commands(namespace: str, params_dir: Path, overrides: dict[str, list[str]]
                  ) -> list[list[str]]:
    commands = []
    for executable, params_file in NODES:
        path = params_dir / params_file
        if not path.exists():
            raise CommandError(f'missing parameters file {path}')
        command = [str(Path(sys.executable).parent / executable), '--ros-args', '-r',
                   f'__ns:={namespace}', '--params-file', str(path)]
        for assignment in overrides.get(executable, []):
            command += ['-p', assignment]
        commands.append(command)
    return commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-bringup', description='Start tadf-tracker and tadf-deformation as separate '
        'processes in one namespace, each with its parameters file; stop both on SIGINT.')
    parser.add_argument('--namespace', default=topics.DEFAULT_NAMESPACE,
                        help=f'namespace of both nodes (default {topics.DEFAULT_NAMESPACE})')
    parser.add_argument('--params', type=Path, default=None,
                        help='folder with tracker.yaml and deformation.yaml')
    parser.add_argument('--tracker-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override a tracker parameter (repeatable)')
    parser.add_argument('--deformation-param', action='append', default=[],
                        metavar='NAME:=VALUE', help='override a deformation parameter')
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    params_dir = args.params or default_params_dir()
    commands = node_commands(args.namespace, params_dir,
                             {'tadf-tracker': args.tracker_param,
                              'tadf-deformation': args.deformation_param})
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
    failed = [c[0] for c, p in zip(commands, processes, strict=True) if p.returncode not in
              (0, -signal.SIGINT)]
    if failed and not stopping:
        raise CommandError(f'{", ".join(Path(f).name for f in failed)} exited early')
    return 0


def main() -> None:
    sys.exit(run_command(_main))
