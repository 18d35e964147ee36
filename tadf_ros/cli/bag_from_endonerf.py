"""`tadf-bag-from-endonerf DIR OUT`: an EndoNeRF-format sequence as a rosbag2 of input topics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bags.from_endonerf import STORAGES, RawLens, convert
from tadf_ros import contract
from tadf_ros.cli.common import parse_remap, run_command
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
    parser.add_argument(
        '--topic',
        action='extend',
        nargs='+',
        default=[],
        metavar='STREAM:=TOPIC',
        help=f'write STREAM ({", ".join(contract.STREAMS)}) on TOPIC (its transport suffix '
        'added; relative to the namespace, or absolute) instead of the contract name, as a '
        'recording names its own: image:=/dvrk/left/image_raw',
    )
    parser.add_argument(
        '--leave-out',
        action='extend',
        nargs='+',
        default=[],
        metavar='STREAM',
        help='streams not written (a recording without depth or mask): depth mask',
    )
    parser.add_argument(
        '--raw-distortion',
        type=float,
        nargs=5,
        metavar=('K1', 'K2', 'P1', 'P2', 'K3'),
        help='write the images as raw cameras with this plumb_bob distortion see them (the '
        'mask and depth too), camera_info with K, D, R and P: a recording that needs '
        'rectifying',
    )
    parser.add_argument(
        '--raw-right-rotation-deg',
        type=float,
        default=0.0,
        help='with --raw-distortion: the raw right camera turned this far about its vertical '
        'axis from the rectified one (R in its camera_info; default 0)',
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
        topics=parse_remap(args.topic, option='--topic'),
        leave_out=args.leave_out,
        raw_lens=(
            None
            if args.raw_distortion is None
            else RawLens(tuple(args.raw_distortion), args.raw_right_rotation_deg)
        ),
        progress=ProgressBar('bag'),
    )
    print(f'{args.out}: {count} frames')
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
