"""An EndoNeRF-format sequence as a rosbag2 of the contract's input topics."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from bags.qos import bag_qos
from msg_adapters import (
    array_to_compressed_image,
    array_to_image,
    depth_to_compressed_depth,
    intrinsics_to_camera_info,
    matrix_to_pose_stamped,
    serialize,
)
from msg_adapters.flavours import TYPESTORE
from tadf_ros import contract
from tadf_ros.contract import frame_stamp_ns, stream_topic
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.errors import BagError, ConfigError

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
# what --compressed writes: a recorded surgery's usual transports
COMPRESSED_TRANSPORTS = {
    'image': 'compressed',
    'right_image': 'compressed',
    'mask': 'compressed',
    'depth': 'compressedDepth',
}
JPEG_QUALITY = 95
# camera/pose (from camera_poses.npy) is the left camera's pose in this fixed frame
POSE_FRAME_ID = 'world'


def _image(rgb: np.ndarray, compressed: bool, stamp: int, frame_id: str) -> Any:
    if compressed:
        return array_to_compressed_image(
            rgb, 'jpeg', stamp_ns=stamp, frame_id=frame_id, jpeg_quality=JPEG_QUALITY
        )
    return array_to_image(rgb, 'rgb8', stamp_ns=stamp, frame_id=frame_id)


def convert(
    sequence_dir: Path,
    out: Path,
    *,
    fps: float = 15.0,
    start_stamp_s: float = 1000.0,
    storage: str = 'mcap',
    namespace: str = contract.DEFAULT_NAMESPACE,
    compressed: bool = False,
    progress=None,
) -> int:
    """Write the bag; returns the number of frames written. ``compressed``: images as jpeg,
    the mask as png and the depth as 16UC1 compressedDepth (millimetres, as the folder holds)."""
    if fps <= 0:
        raise ConfigError(f'--fps must be positive, got {fps}')
    if out.exists():
        raise BagError(f'{out} exists already')
    sequence = EndoNerfSequence(sequence_dir, clean=False)
    streams = (
        ['image', 'camera_info', 'depth']
        + (['mask'] if sequence.has_masks else [])
        + (['right_image', 'right_camera_info'] if sequence.has_right else [])
        + (['camera_pose'] if sequence.camera_poses is not None else [])
    )
    transports = COMPRESSED_TRANSPORTS if compressed else {}
    with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
        connections = {}
        for stream in streams:
            topic, msgtype = stream_topic(stream, transports.get(stream, 'raw'))
            connections[stream] = writer.add_connection(
                contract.in_namespace(namespace, topic),
                msgtype,
                typestore=TYPESTORE,
                offered_qos_profiles=[bag_qos()],
            )
        left_id, right_id = contract.LEFT_FRAME_ID, contract.RIGHT_FRAME_ID
        for frame in sequence:
            stamp = frame_stamp_ns(frame.index, fps, start_stamp_s)
            messages = {
                'image': _image(frame.rgb, compressed, stamp, left_id),
                'camera_info': intrinsics_to_camera_info(
                    sequence.intrinsics, stamp_ns=stamp, frame_id=left_id
                ),
                'depth': (
                    depth_to_compressed_depth(
                        frame.depth_m, '16UC1', stamp_ns=stamp, frame_id=left_id
                    )
                    if compressed
                    else array_to_image(frame.depth_m, '32FC1', stamp_ns=stamp, frame_id=left_id)
                ),
            }
            if sequence.has_masks:
                mask = frame.tool_mask.astype(np.uint8) * 255
                messages['mask'] = (
                    array_to_compressed_image(mask, 'png', stamp_ns=stamp, frame_id=left_id)
                    if compressed
                    else array_to_image(mask, 'mono8', stamp_ns=stamp, frame_id=left_id)
                )
            if frame.camera_pose is not None:
                messages['camera_pose'] = matrix_to_pose_stamped(
                    frame.camera_pose, stamp_ns=stamp, frame_id=POSE_FRAME_ID
                )
            if frame.right_rgb is not None:
                messages['right_image'] = _image(frame.right_rgb, compressed, stamp, right_id)
                messages['right_camera_info'] = intrinsics_to_camera_info(
                    sequence.right_intrinsics, stamp_ns=stamp, frame_id=right_id
                )
            for stream, message in messages.items():
                writer.write(connections[stream], stamp, serialize(message))
            if progress is not None:
                progress(frame.index + 1, len(sequence))
    return len(sequence)
