"""`tadf-bag-from-endonerf DIR OUT`: an EndoNeRF-format sequence as a rosbag2 of input topics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer

from bags.qos import bag_qos
from msg_adapters import ROSBAGS, array_to_image, intrinsics_to_camera_info, serialize
from msg_adapters.flavours import TYPESTORE
from tadf_ros import topics
from tadf_ros.cli import CommandError, run_command
from tadf_ros.progress import ProgressBar
from tadf_ros.sequence import EndoNerfSequence

IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def frame_stamp_ns(index: int, fps: float, start_stamp_s: float) -> int:
    """The contract's stamp of frame ``index``: start + index / fps."""
    return round(start_stamp_s * 1e9) + round(index * 1e9 / fps)


def convert(sequence_dir: Path, out: Path, *, fps: float = 15.0, start_stamp_s: float = 1000.0,
            storage: str = 'mcap', namespace: str = topics.DEFAULT_NAMESPACE,
            progress=None) -> int:
    """Write the bag; returns the number of frames written."""
    if fps <= 0:
        raise CommandError(f'--fps must be positive, got {fps}')
    if out.exists():
        raise CommandError(f'{out} exists already')
    sequence = EndoNerfSequence(sequence_dir, clean=False)
    streams = [(topics.LEFT_IMAGE, IMAGE), (topics.LEFT_CAMERA_INFO, CAMERA_INFO),
               (topics.DEPTH_IMAGE, IMAGE), (topics.MASK_IMAGE, IMAGE)]
    if sequence.has_right:
        streams += [(topics.RIGHT_IMAGE, IMAGE), (topics.RIGHT_CAMERA_INFO, CAMERA_INFO)]
    with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
        connections = {
            topic: writer.add_connection(topics.in_namespace(namespace, topic), msgtype,
                                         typestore=TYPESTORE, offered_qos_profiles=[bag_qos()])
            for topic, msgtype in streams}
        left_id, right_id = topics.LEFT_FRAME_ID, topics.RIGHT_FRAME_ID
        for frame in sequence:
            stamp = frame_stamp_ns(frame.index, fps, start_stamp_s)
            messages = {
                topics.LEFT_IMAGE: array_to_image(frame.rgb, 'rgb8', stamp_ns=stamp,
                                                  frame_id=left_id),
                topics.LEFT_CAMERA_INFO: intrinsics_to_camera_info(
                    sequence.intrinsics, stamp_ns=stamp, frame_id=left_id),
                topics.DEPTH_IMAGE: array_to_image(frame.depth_m, '32FC1', stamp_ns=stamp,
                                                   frame_id=left_id),
                topics.MASK_IMAGE: array_to_image(frame.tool_mask.astype('uint8') * 255, 'mono8',
                                                  stamp_ns=stamp, frame_id=left_id),
            }
            if frame.right_rgb is not None:
                messages[topics.RIGHT_IMAGE] = array_to_image(
                    frame.right_rgb, 'rgb8', stamp_ns=stamp, frame_id=right_id, flavour=ROSBAGS)
                messages[topics.RIGHT_CAMERA_INFO] = intrinsics_to_camera_info(
                    sequence.right_intrinsics, stamp_ns=stamp, frame_id=right_id)
            for topic, message in messages.items():
                writer.write(connections[topic], stamp, serialize(message))
            if progress is not None:
                progress(frame.index + 1, len(sequence))
    return len(sequence)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-bag-from-endonerf',
        description='Convert an EndoNeRF-format folder into a rosbag2 of the input topics '
        '(left/right image_rect and camera_info, depth/image as 32FC1 metres, mask/image).')
    parser.add_argument('dir', type=Path, help='EndoNeRF-format sequence folder')
    parser.add_argument('out', type=Path, help='output bag folder (must not exist)')
    parser.add_argument('--fps', type=float, default=15.0, help='frame rate (default 15)')
    parser.add_argument('--start-stamp', type=float, default=1000.0,
                        help='stamp of frame 0 in seconds (default 1000.0)')
    parser.add_argument('--storage', choices=sorted(STORAGES), default='mcap',
                        help='storage plugin (default mcap)')
    parser.add_argument('--namespace', default=topics.DEFAULT_NAMESPACE,
                        help=f'topic namespace (default {topics.DEFAULT_NAMESPACE})')
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    count = convert(args.dir, args.out, fps=args.fps, start_stamp_s=args.start_stamp,
                    storage=args.storage, namespace=args.namespace,
                    progress=ProgressBar('bag'))
    print(f'{args.out}: {count} frames')
    return 0


def main() -> None:
    sys.exit(run_command(_main))
