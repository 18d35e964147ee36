"""Bad input mixed into a good stream, into both nodes over DDS: every good frame is published,
each bad kind is skipped under a named cause (or is stale), no glitching stamp resets the
reference, and the nodes stay up."""

import numpy as np
import pytest

from msg_adapters import (
    array_to_image,
    intrinsics_to_camera_info,
    serialize,
    stamp_ns,
)
from msg_adapters.flavours import deserialize, rclpy_class
from ros_helpers import DIAGNOSTICS, SMALL_GRID, Collector, node_args, spin_until, start, stop
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.endonerf import EndoNerfSequence

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FRAME = 'endoscope_left_optical_frame'
POINTS = '/endoscope/deformation/points'
REFERENCE = '/endoscope/tracking/reference'
# a 100 Hz burst needs a slop under half its period
COMMON = ['-p', 'diagnostics_period_s:=0.3', '-p', 'sync.slop_s:=0.004']
TRACKER = node_args('tracker.yaml', *SMALL_GRID, *COMMON)
DEFORMATION = node_args('deformation.yaml', *COMMON, '-p', 'model.enabled:=false')
TOPICS = {
    'image': ('/endoscope/left/image_rect', 'sensor_msgs/msg/Image'),
    'camera_info': ('/endoscope/left/camera_info', 'sensor_msgs/msg/CameraInfo'),
    'depth': ('/endoscope/depth/image', 'sensor_msgs/msg/Image'),
    'mask': ('/endoscope/mask/image', 'sensor_msgs/msg/Image'),
}
SECOND = 10**9


def _good(sequence, frame, stamp):
    return {
        'camera_info': intrinsics_to_camera_info(
            sequence.intrinsics, stamp_ns=stamp, frame_id=FRAME
        ),
        'image': array_to_image(frame.rgb, 'rgb8', stamp_ns=stamp, frame_id=FRAME),
        'depth': array_to_image(frame.depth_m, '32FC1', stamp_ns=stamp, frame_id=FRAME),
        'mask': array_to_image(
            frame.excluded.astype(np.uint8) * 255, 'mono8', stamp_ns=stamp, frame_id=FRAME
        ),
    }


def _bad_kinds(sequence, frame, stamp, previous_stamp):
    """kind -> (messages of one set, the cause the deformation node counts it under)."""

    def variant(**changes):
        messages = _good(sequence, frame, changes.pop('stamp', stamp))
        messages.update(changes)
        return messages

    short = array_to_image(frame.rgb, 'rgb8', stamp_ns=stamp, frame_id=FRAME)
    short.data = short.data[:-7]
    empty = array_to_image(frame.rgb[:1, :1], 'rgb8', stamp_ns=stamp, frame_id=FRAME)
    empty.width = empty.height = 0
    empty.data = empty.data[:0]
    uncalibrated = intrinsics_to_camera_info(sequence.intrinsics, stamp_ns=stamp, frame_id=FRAME)
    uncalibrated.k[:] = 0
    uncalibrated.p[:] = 0
    big = CameraIntrinsics.pinhole(4096, 4096, 3000, 3000, 2048, 2048)
    depth = frame.depth_m.copy()
    return {
        'wrong encoding': (
            variant(
                image=array_to_image(
                    frame.rgb[..., 0].astype(np.float32), '32FC1', stamp_ns=stamp, frame_id=FRAME
                )
            ),
            'image_encoding',
        ),
        'data shorter than step x height': (variant(image=short), 'image_short'),
        'zero-size image': (variant(image=empty), 'image_empty'),
        # a frame without valid depth is estimated from its tracks, and counted
        'depth all NaN': (
            variant(
                depth=array_to_image(
                    np.full_like(depth, np.nan), '32FC1', stamp_ns=stamp, frame_id=FRAME
                )
            ),
            WITHOUT_DEPTH,
        ),
        'depth inf and negative': (
            variant(
                depth=array_to_image(
                    np.where(np.arange(depth.size).reshape(depth.shape) % 2, np.inf, -1.0).astype(
                        np.float32
                    ),
                    '32FC1',
                    stamp_ns=stamp,
                    frame_id=FRAME,
                )
            ),
            WITHOUT_DEPTH,
        ),
        'depth of another size': (
            variant(depth=array_to_image(depth[:-8], '32FC1', stamp_ns=stamp, frame_id=FRAME)),
            'size_mismatch',
        ),
        'camera_info all zero': (variant(camera_info=uncalibrated), 'camera_info'),
        'mask of another size': (
            variant(
                mask=array_to_image(
                    np.zeros((10, 10), np.uint8), 'mono8', stamp_ns=stamp, frame_id=FRAME
                )
            ),
            'size_mismatch',
        ),
        'stamp zero': (variant(stamp=0), 'stale'),
        'stamp an hour back': (variant(stamp=stamp - 3600 * SECOND), 'stale'),
        'duplicated stamp': (variant(stamp=previous_stamp), 'stale'),
        '4096 x 4096 image': (
            variant(
                image=array_to_image(
                    np.zeros((4096, 4096), np.uint8), 'mono8', stamp_ns=stamp, frame_id=FRAME
                ),
                camera_info=intrinsics_to_camera_info(big, stamp_ns=stamp, frame_id=FRAME),
            ),
            'size_mismatch',
        ),
    }


WITHOUT_DEPTH = 'frames_without_depth'


def test_bad_input_is_named_and_counted_and_every_good_frame_comes_out(small_phantom, ros_node):
    from rclpy.qos import QoSProfile

    node, executor = ros_node
    sequence = EndoNerfSequence(small_phantom)
    frames = list(sequence)
    good_stamps = [5000 * SECOND + i * SECOND // 15 for i in range(len(frames))]
    collector = Collector(
        node,
        {
            POINTS: 'sensor_msgs/msg/PointCloud2',
            REFERENCE: 'std_msgs/msg/Header',
            DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
        },
    )
    publishers = {
        name: node.create_publisher(rclpy_class(msgtype), topic, QoSProfile(depth=50))
        for name, (topic, msgtype) in TOPICS.items()
    }
    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION)
    expected = {}
    published = list(good_stamps)  # and the frames without depth
    try:
        assert spin_until(
            executor,
            lambda: (
                publishers['image'].get_subscription_count() >= 2
                and publishers['depth'].get_subscription_count() >= 1
                and collector.deformation_sees_tracker()
            ),
            30,
        ), stop(deformation)
        spin_until(executor, lambda: False, 1.5)

        def send(messages, pause_s=0.12):
            for name, message in messages.items():
                publishers[name].publish(serialize(message))
            spin_until(executor, lambda: False, pause_s)

        for index, (frame, stamp) in enumerate(zip(frames, good_stamps, strict=True)):
            if index == 6:  # nothing for 5 s
                spin_until(executor, lambda: False, 5.0)
                expected_warning = 'nothing synchronised for'
            send(_good(sequence, frame, stamp))
            kinds = list(_bad_kinds(sequence, frame, stamp + SECOND // 30, stamp).items())
            if index < len(kinds):
                kind, (messages, cause) = kinds[index]
                send(messages)
                expected[kind] = cause
                if cause == WITHOUT_DEPTH:
                    published.append(stamp + SECOND // 30)
            if index == 5:
                publishers['image'].publish(b'\x00\x01 not CDR')
                expected['undecodable CDR'] = 'undecodable'
        for extra in range(8):  # a burst at 100 Hz after the last frame and its bad kind
            good_stamps.append(good_stamps[-1] + (10 if extra else 100) * SECOND // 1000)
            published.append(good_stamps[-1])
            send(_good(sequence, frames[-1], good_stamps[-1]), pause_s=0.01)
        assert spin_until(executor, lambda: collector.count(POINTS) >= len(published), 30)
        spin_until(executor, lambda: False, 1.0)
    finally:
        logs = [stop(deformation), stop(tracker)]
    assert len(expected) >= 12
    assert expected_warning in logs[0]  # the gap was noticed, and nothing else happened
    clouds = [deserialize(d, 'sensor_msgs/msg/PointCloud2') for d in collector.messages[POINTS]]
    assert [stamp_ns(c) for c in clouds] == sorted(published), logs
    references = [
        stamp_ns(deserialize(d, 'std_msgs/msg/Header')) for d in collector.messages[REFERENCE]
    ]
    assert references == [good_stamps[0]], logs  # no glitching stamp reset it
    values = {name: collector.last_status(name) for name in ('tadf_tracker', 'tadf_deformation')}
    # a set the tracker skips never reaches the deformation node (it lacks key points)
    for kind, cause in expected.items():
        key = {'stale': 'sync_dropped_stale', WITHOUT_DEPTH: WITHOUT_DEPTH}.get(
            cause, f'skipped.{cause}'
        )
        assert any(int(node_values.get(key, 0)) >= 1 for node_values in values.values()), (
            kind,
            key,
            values,
        )
    for node_values in values.values():
        assert int(node_values['sync_dropped_stale']) >= 3
        assert int(node_values['time_jumps_back']) == 0
    assert deformation.returncode == 0 and tracker.returncode == 0, logs
