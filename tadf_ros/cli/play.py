"""`tadf-play BAG`: publish a rosbag2 into the ROS graph by recorded time, like `ros2 bag play`."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from bags.player import PlayOptions, play
from tadf_ros.cli.common import parse_remap, run_command
from tadf_ros.errors import ConfigError


def parse_subscribers(items: list[str]) -> dict[str, int]:
    counts = {}
    for item in items:
        topic, separator, count = item.partition(':=')
        if not separator or not count.isdigit():
            raise ConfigError(f'--subscribers needs TOPIC:=COUNT, got {item!r}')
        counts[topic] = int(count)
    return counts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-play',
        description='Publish a rosbag2 into the ROS graph by recorded time, '
        'forwarding the recorded CDR payloads with the recorded QoS.',
    )
    parser.add_argument('bag', type=Path, help='rosbag2 folder (mcap or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed (default 1.0)')
    parser.add_argument('--loop', action='store_true', help='play the bag again and again')
    parser.add_argument(
        '--start-offset',
        type=float,
        default=0.0,
        help='skip this many seconds of the bag (default 0)',
    )
    parser.add_argument(
        '--duration',
        type=float,
        default=None,
        help='play only this many seconds of the bag (default: to the end)',
    )
    parser.add_argument('--topics', nargs='+', help='only these topics (default: all)')
    parser.add_argument(
        '--remap', nargs='+', default=[], metavar='OLD:=NEW', help='publish topic OLD as NEW'
    )
    parser.add_argument(
        '--clock',
        type=float,
        nargs='?',
        const=40.0,
        default=None,
        metavar='HZ',
        help='publish /clock from bag time at HZ (default 40 when given)',
    )
    parser.add_argument(
        '--delay',
        type=float,
        default=0.0,
        help='seconds to wait after creating publishers (default 0)',
    )
    parser.add_argument(
        '--wait-for-subscribers',
        type=float,
        default=0.0,
        metavar='SECONDS',
        help='wait up to SECONDS until every topic has a subscriber (default 0)',
    )
    parser.add_argument(
        '--subscribers',
        nargs='+',
        default=[],
        metavar='TOPIC:=COUNT',
        help='with --wait-for-subscribers: wait for COUNT subscribers on TOPIC (default 1 each)',
    )
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    options = PlayOptions(
        rate=args.rate,
        loop=args.loop,
        start_offset_s=args.start_offset,
        duration_s=args.duration,
        topics=args.topics,
        remap=parse_remap(args.remap),
        clock_hz=args.clock,
        delay_s=args.delay,
        wait_for_subscribers_s=args.wait_for_subscribers,
        subscribers=parse_subscribers(args.subscribers),
    )
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    count = play(args.bag, options, stop)
    print(f'published {count} messages from {args.bag}')
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
