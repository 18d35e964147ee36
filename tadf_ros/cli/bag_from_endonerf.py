"""`tadf-bag-from-endonerf DIR OUT`: an EndoNeRF-format sequence as a rosbag2 of input topics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bags.from_endonerf import STORAGES, convert
from tadf_ros import contract
from tadf_ros.cli.common import run_command
from tadf_ros.cli.progress import ProgressBar


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-bag-from-endonerf',
        description='Convert an EndoNeRF-format folder into a rosbag2 of the input topics '
        '(left/right image_rect and camera_info, depth/image as 32FC1 metres, and mask/image '
        'when the sequence has masks/); with --compressed as a recorded surgery usually '
        'holds them: <image>/compressed jpeg, mask/image/compressed png and '
        'depth/image/compressedDepth (16UC1 png).',
    )
    parser.add_argument('dir', type=Path, help='EndoNeRF-format sequence folder')
    parser.add_argument('out', type=Path, help='output bag folder (must not exist)')
    parser.add_argument('--fps', type=float, default=15.0, help='frame rate (default 15)')
    parser.add_argument(
        '--start-stamp',
        type=float,
        default=1000.0,
        help='stamp of frame 0 in seconds (default 1000.0)',
    )
    parser.add_argument(
        '--storage', choices=sorted(STORAGES), default='mcap', help='storage plugin (default mcap)'
    )
    parser.add_argument(
        '--namespace',
        default=contract.DEFAULT_NAMESPACE,
        help=f'topic namespace (default {contract.DEFAULT_NAMESPACE})',
    )
    parser.add_argument(
        '--compressed',
        action='store_true',
        help='write the images, mask and depth compressed (image_transport topic names)',
    )
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    count = convert(
        args.dir,
        args.out,
        fps=args.fps,
        start_stamp_s=args.start_stamp,
        storage=args.storage,
        namespace=args.namespace,
        compressed=args.compressed,
        progress=ProgressBar('bag'),
    )
    print(f'{args.out}: {count} frames')
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
