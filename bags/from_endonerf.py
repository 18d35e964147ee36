"""An EndoNeRF-format sequence as a rosbag2 of the contract's input topics."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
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
    raw_camera_to_camera_info,
    serialize,
)
from msg_adapters.flavours import TYPESTORE
from tadf_ros import contract
from tadf_ros.camera import CameraIntrinsics, RawCamera
from tadf_ros.contract import frame_stamp_ns, stream_topic
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.errors import BagError, ConfigError
from tadf_ros.geometry.rectification import RawView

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


@dataclass(frozen=True)
class RawLens:
    """The sequence written as raw cameras see it: both distort with ``d`` (plumb_bob,
    OpenCV's k1 k2 p1 p2 k3) and the right camera is turned ``right_rotation_deg`` about
    its vertical axis from the rectified one; camera_info then holds K, D, R and P, and
    the images, the mask and the depth are the raw ones."""

    d: tuple[float, ...]
    right_rotation_deg: float = 0.0

    def camera(self, rectified: CameraIntrinsics, right: bool) -> RawCamera:
        angle = np.radians(self.right_rotation_deg) if right else 0.0
        rotation = np.array(
            [
                [np.cos(angle), 0.0, np.sin(angle)],
                [0.0, 1.0, 0.0],
                [-np.sin(angle), 0.0, np.cos(angle)],
            ]
        )
        return RawCamera(
            rectified.width,
            rectified.height,
            rectified.k,
            np.asarray(self.d, np.float64),
            rotation,
            rectified.p,
        )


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
    topics: Mapping[str, str] | None = None,
    leave_out: Collection[str] = (),
    raw_lens: RawLens | None = None,
    progress=None,
) -> int:
    """Write the bag; returns the number of frames written. ``compressed``: images as jpeg,
    the mask as png and the depth as 16UC1 compressedDepth (millimetres, as the folder holds).
    ``topics``: stream (a key of contract.STREAMS) -> its base topic instead of the
    contract's (the transport's suffix is added), as a recording names its own;
    ``leave_out``: streams not written (a recording without depth or mask); ``raw_lens``:
    the cameras' raw, distorted images instead of the rectified ones."""
    if fps <= 0:
        raise ConfigError(f'--fps must be positive, got {fps}')
    topics = dict(topics or {})
    unknown = sorted((set(topics) | set(leave_out)) - set(contract.STREAMS))
    if unknown:
        raise ConfigError(
            f'no stream {", ".join(unknown)}: the streams are {", ".join(contract.STREAMS)}'
        )
    if 'image' in leave_out or 'camera_info' in leave_out:
        raise ConfigError('the left image and its camera_info cannot be left out')
    if out.exists():
        raise BagError(f'{out} exists already')
    sequence = EndoNerfSequence(sequence_dir)
    streams = (
        ['image', 'camera_info', 'depth']
        + (['mask'] if sequence.has_masks else [])
        + (['right_image', 'right_camera_info'] if sequence.has_right else [])
        + (['camera_pose'] if sequence.camera_poses is not None else [])
    )
    streams = [stream for stream in streams if stream not in leave_out]
    transports = COMPRESSED_TRANSPORTS if compressed else {}
    left_camera = right_camera = None
    left_view = right_view = None
    if raw_lens is not None:
        left_camera = raw_lens.camera(sequence.intrinsics, right=False)
        left_view = RawView(left_camera)
        if sequence.has_right:
            right_camera = raw_lens.camera(sequence.right_intrinsics, right=True)
            right_view = RawView(right_camera)
    with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
        connections = {}
        for stream in streams:
            transport = transports.get(stream, 'raw')
            topic, msgtype = stream_topic(stream, transport)
            if stream in topics:
                topic = topics[stream] + contract.TRANSPORT_SUFFIXES[transport]
            connections[stream] = writer.add_connection(
                contract.in_namespace(namespace, topic),
                msgtype,
                typestore=TYPESTORE,
                offered_qos_profiles=[bag_qos()],
            )
        left_id, right_id = contract.LEFT_FRAME_ID, contract.RIGHT_FRAME_ID
        for frame in sequence:
            stamp = frame_stamp_ns(frame.index, fps, start_stamp_s)
            rgb, depth = frame.rgb, frame.depth_m.astype(np.float32)
            mask = frame.excluded.astype(np.uint8) * 255 if sequence.has_masks else None
            left_info = intrinsics_to_camera_info(
                sequence.intrinsics, stamp_ns=stamp, frame_id=left_id
            )
            if left_view is not None and left_camera is not None:
                rgb, depth = left_view.image(rgb), left_view.depth(depth)
                mask = None if mask is None else left_view.mask(mask)
                left_info = raw_camera_to_camera_info(left_camera, stamp_ns=stamp, frame_id=left_id)
            messages = {
                'image': _image(rgb, compressed, stamp, left_id),
                'camera_info': left_info,
                'depth': (
                    depth_to_compressed_depth(depth, '16UC1', stamp_ns=stamp, frame_id=left_id)
                    if compressed
                    else array_to_image(depth, '32FC1', stamp_ns=stamp, frame_id=left_id)
                ),
            }
            if mask is not None:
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
                right_rgb = frame.right_rgb
                right_info = intrinsics_to_camera_info(
                    sequence.right_intrinsics, stamp_ns=stamp, frame_id=right_id
                )
                if right_view is not None and right_camera is not None:
                    right_rgb = right_view.image(right_rgb)
                    right_info = raw_camera_to_camera_info(
                        right_camera, stamp_ns=stamp, frame_id=right_id
                    )
                messages['right_image'] = _image(right_rgb, compressed, stamp, right_id)
                messages['right_camera_info'] = right_info
            for stream, message in messages.items():
                if stream in connections:
                    writer.write(connections[stream], stamp, serialize(message))
            if progress is not None:
                progress(frame.index + 1, len(sequence))
    return len(sequence)
