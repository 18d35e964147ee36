"""An EndoNeRF-format sequence as a rosbag2 of the contract's input topics."""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer

from bags.qos import bag_qos
from msg_adapters import ROSBAGS, array_to_image, intrinsics_to_camera_info, serialize
from msg_adapters.flavours import TYPESTORE
from tadf_ros import contract
from tadf_ros.contract import frame_stamp_ns
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.errors import BagError, ConfigError

IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def convert(sequence_dir: Path, out: Path, *, fps: float = 15.0, start_stamp_s: float = 1000.0,
            storage: str = 'mcap', namespace: str = contract.DEFAULT_NAMESPACE,
            progress=None) -> int:
    """Write the bag; returns the number of frames written."""
    if fps <= 0:
        raise ConfigError(f'--fps must be positive, got {fps}')
    if out.exists():
        raise BagError(f'{out} exists already')
    sequence = EndoNerfSequence(sequence_dir, clean=False)
    streams = [(contract.LEFT_IMAGE, IMAGE), (contract.LEFT_CAMERA_INFO, CAMERA_INFO),
               (contract.DEPTH_IMAGE, IMAGE)]
    if sequence.has_masks:
        streams.append((contract.MASK_IMAGE, IMAGE))
    if sequence.has_right:
        streams += [(contract.RIGHT_IMAGE, IMAGE), (contract.RIGHT_CAMERA_INFO, CAMERA_INFO)]
    with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
        connections = {
            topic: writer.add_connection(contract.in_namespace(namespace, topic), msgtype,
                                         typestore=TYPESTORE, offered_qos_profiles=[bag_qos()])
            for topic, msgtype in streams}
        left_id, right_id = contract.LEFT_FRAME_ID, contract.RIGHT_FRAME_ID
        for frame in sequence:
            stamp = frame_stamp_ns(frame.index, fps, start_stamp_s)
            messages = {
                contract.LEFT_IMAGE: array_to_image(frame.rgb, 'rgb8', stamp_ns=stamp,
                                                  frame_id=left_id),
                contract.LEFT_CAMERA_INFO: intrinsics_to_camera_info(
                    sequence.intrinsics, stamp_ns=stamp, frame_id=left_id),
                contract.DEPTH_IMAGE: array_to_image(frame.depth_m, '32FC1', stamp_ns=stamp,
                                                   frame_id=left_id),
            }
            if sequence.has_masks:
                messages[contract.MASK_IMAGE] = array_to_image(
                    frame.tool_mask.astype('uint8') * 255, 'mono8', stamp_ns=stamp,
                    frame_id=left_id)
            if frame.right_rgb is not None:
                messages[contract.RIGHT_IMAGE] = array_to_image(
                    frame.right_rgb, 'rgb8', stamp_ns=stamp, frame_id=right_id, flavour=ROSBAGS)
                messages[contract.RIGHT_CAMERA_INFO] = intrinsics_to_camera_info(
                    sequence.right_intrinsics, stamp_ns=stamp, frame_id=right_id)
            for topic, message in messages.items():
                writer.write(connections[topic], stamp, serialize(message))
            if progress is not None:
                progress(frame.index + 1, len(sequence))
    return len(sequence)
