"""`tadf-phantom OUT`: write a synthetic EndoNeRF-format sequence with ground truth."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tadf_ros.cli.common import parse_size, run_command
from tadf_ros.cli.progress import ProgressBar
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import TOOL_ENTRIES, PhantomConfig
from tadf_ros.errors import CommandError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-phantom',
        description='Write a synthetic EndoNeRF-format sequence (images, '
        'depth in mm, tool masks, right view, calibration.yaml) with exact ground truth in gt/.',
    )
    parser.add_argument('out', type=Path, help='output folder (created; must be empty)')
    parser.add_argument('--frames', type=int, default=60, help='number of frames (default 60)')
    parser.add_argument(
        '--size', type=parse_size, default=(640, 512), help='image size WxH (default 640x512)'
    )
    parser.add_argument('--seed', type=int, default=0, help='scene seed (default 0)')
    parser.add_argument('--no-tool', action='store_true', help='no tool, breathing only')
    parser.add_argument(
        '--tool-sweep',
        action='store_true',
        help='the tool sweeps over the tissue along the lower border instead of grasping it',
    )
    parser.add_argument(
        '--pull-mm',
        type=float,
        default=6.0,
        help='largest displacement of the tool pull in mm (default 6)',
    )
    parser.add_argument(
        '--pull-radius-mm',
        type=float,
        default=8.0,
        help='radius of the pull: it falls to exp(-1/2) of its peak this far from the grasp '
        'point, in mm (default 8)',
    )
    parser.add_argument(
        '--tool-entry',
        choices=sorted(TOOL_ENTRIES),
        default='top-right',
        help='the image side or corner the grasping tool comes from (default top-right)',
    )
    parser.add_argument(
        '--tool-radius-mm',
        type=float,
        default=2.2,
        help='radius of the tool shaft at its tip in mm (default 2.2)',
    )
    parser.add_argument(
        '--depth-noise-mm',
        type=float,
        default=0.0,
        help='standard deviation of Gaussian depth noise in mm (default 0)',
    )
    parser.add_argument(
        '--depth-dropout',
        type=float,
        default=0.0,
        help='share of depth pixels set invalid (0) at random (default 0)',
    )
    parser.add_argument('--highlights', action='store_true', help='add specular highlights')
    parser.add_argument(
        '--texture-poor', action='store_true', help='add a region with almost no texture'
    )
    parser.add_argument(
        '--camera-motion',
        type=float,
        default=0.0,
        metavar='MM',
        help='the camera sweeps sideways by MM (camera_poses.npy; gt/ leaves its motion out)',
    )
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        raise CommandError(f'{args.out} exists and is not empty')
    config = PhantomConfig(
        frames=args.frames,
        width=args.size[0],
        height=args.size[1],
        seed=args.seed,
        tool=not args.no_tool,
        tool_sweep=args.tool_sweep,
        pull_m=args.pull_mm / 1000,
        pull_radius_m=args.pull_radius_mm / 1000,
        tool_entry=args.tool_entry,
        tool_radius_m=args.tool_radius_mm / 1000,
        depth_noise_m=args.depth_noise_mm / 1000,
        depth_dropout=args.depth_dropout,
        highlights=args.highlights,
        texture_poor=args.texture_poor,
        camera_motion_m=args.camera_motion / 1000,
    )
    write_phantom(args.out, config, progress=ProgressBar('phantom'))
    print(args.out)
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
