"""`tadf-record OUT TOPIC...`: record topics of any standard type into a rosbag2 (MCAP)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from bags.recorder import STORAGES, record
from tadf_ros.cli.common import run_command


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-record',
        description='Record topics into a rosbag2 until SIGINT or SIGTERM; '
        'the bag is closed cleanly.',
    )
    parser.add_argument('out', type=Path, help='output bag folder (must not exist)')
    parser.add_argument('topics', nargs='+', metavar='TOPIC', help='topics to record')
    parser.add_argument(
        '--storage', choices=sorted(STORAGES), default='mcap', help='storage plugin (default mcap)'
    )
    parser.add_argument(
        '--duration',
        type=float,
        default=None,
        help='stop after this many seconds (default: until interrupted)',
    )
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    counts = record(
        args.out,
        args.topics,
        args.storage,
        stop,
        on_start=lambda recorder: print(
            f'recording {len(recorder.topics)} topic(s) to {args.out}', flush=True
        ),
    )
    for topic, count in counts.items():
        print(f'{topic}: {count} messages', flush=True)
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
