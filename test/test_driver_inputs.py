"""Inputs as real drivers publish them, over DDS into both nodes: compressed transport, no
mask topic, one latched camera_info whose K is not the rectified P, depth two frames late."""

import numpy as np
import pytest

from msg_adapters import (
    array_to_compressed_image,
    depth_to_compressed_depth,
    intrinsics_to_camera_info,
    pointcloud_to_array,
    serialize,
    stamp_ns,
)
from msg_adapters.flavours import deserialize, rclpy_class
from ros_helpers import DIAGNOSTICS, SMALL_GRID, Collector, node_args, spin_until, start, stop
from tadf_ros.contract import frame_stamp_ns
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import load_ground_truth
from tadf_ros.evaluation.paper_metrics import ground_truth_errors

pytestmark = pytest.mark.ros

POINTS = '/endoscope/deformation/points'
IMAGE = '/endoscope/left/image_rect/compressed'
DEPTH = '/endoscope/depth/image/compressedDepth'
CAMERA_INFO = '/endoscope/left/camera_info'
COMMON = ['-p', 'inputs.use_mask:=false', '-p', 'transport.image:=compressed']
TRACKER = node_args('tracker.yaml', *SMALL_GRID, *COMMON)
DEFORMATION = node_args(
    'deformation.yaml',
    *COMMON,
    '-p',
    'model.enabled:=false',
    '-p',
    'transport.depth:=compressedDepth',
)
LATE_BY = 2


def _latched_camera_info(node, sequence):
    """One camera_info, published once on a latched publisher; its K is a raw camera's (30 %
    longer focal length), its P the rectified intrinsics the images have."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    message = intrinsics_to_camera_info(sequence.intrinsics, stamp_ns=1, frame_id='other')
    message.k[[0, 4]] *= 1.3
    publisher = node.create_publisher(
        rclpy_class('sensor_msgs/msg/CameraInfo'),
        CAMERA_INFO,
        QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        ),
    )
    publisher.publish(serialize(message))
    return publisher


@pytest.mark.slow
def test_compressed_inputs_latched_camera_info_and_late_depth(small_phantom, ros_node):
    from rclpy.qos import QoSProfile

    node, executor = ros_node
    sequence = EndoNerfSequence(small_phantom)
    frames = list(sequence)
    stamps = [frame_stamp_ns(frame.index, 15.0, 1000.0) for frame in frames]
    camera_info = _latched_camera_info(node, sequence)
    collector = Collector(
        node,
        {POINTS: 'sensor_msgs/msg/PointCloud2', DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'},
    )
    image_publisher, depth_publisher = (
        node.create_publisher(
            rclpy_class('sensor_msgs/msg/CompressedImage'), topic, QoSProfile(depth=50)
        )
        for topic in (IMAGE, DEPTH)
    )
    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION)
    try:
        ready = spin_until(
            executor,
            lambda: (
                image_publisher.get_subscription_count() >= 2
                and depth_publisher.get_subscription_count() >= 1
                and camera_info.get_subscription_count() >= 4
                and collector.deformation_sees_tracker()
            ),
            30,
        )
        assert ready, stop(deformation)
        spin_until(executor, lambda: False, 1.0)
        depths = [
            serialize(
                depth_to_compressed_depth(
                    frame.depth_m, '16UC1', stamp_ns=stamp, frame_id='endoscope_left_optical_frame'
                )
            )
            for frame, stamp in zip(frames, stamps, strict=True)
        ]
        for index, (frame, stamp) in enumerate(zip(frames, stamps, strict=True)):
            image_publisher.publish(
                serialize(
                    array_to_compressed_image(
                        frame.rgb,
                        'jpeg',
                        stamp_ns=stamp,
                        frame_id='endoscope_left_optical_frame',
                        jpeg_quality=95,
                    )
                )
            )
            if index >= LATE_BY:
                depth_publisher.publish(depths[index - LATE_BY])
            spin_until(executor, lambda: False, 1 / 15)
        for depth in depths[-LATE_BY:]:
            depth_publisher.publish(depth)
            spin_until(executor, lambda: False, 1 / 15)
        spin_until(executor, lambda: collector.count(POINTS) >= len(frames), 60)
    finally:
        log = stop(deformation, timeout=30)
        tracker_log = stop(tracker)
    clouds = [deserialize(d, 'sensor_msgs/msg/PointCloud2') for d in collector.messages[POINTS]]
    assert [stamp_ns(c) for c in clouds] == stamps, (log, tracker_log)
    points = [pointcloud_to_array(c) for c in clouds]
    x_ref = np.stack([points[0][n] - points[0]['d' + n] for n in 'xyz'], -1)
    known = np.isfinite(x_ref).all(axis=1)
    assert known.mean() > 0.5
    p = sequence.intrinsics.p
    u0, v0 = points[0]['u0'][known], points[0]['v0'][known]
    z = x_ref[known, 2]
    np.testing.assert_allclose(x_ref[known, 0], (u0 - p[0, 2]) / p[0, 0] * z, atol=1e-5)
    np.testing.assert_allclose(x_ref[known, 1], (v0 - p[1, 2]) / p[1, 1] * z, atol=1e-5)
    gt = load_ground_truth(small_phantom)
    row, column = np.rint(points[0]['v0']).astype(int), np.rint(points[0]['u0']).astype(int)
    true = np.asarray(gt['deformation'][:, row, column], np.float64)
    estimated = np.stack([np.stack([q['dx'], q['dy'], q['dz']], -1) for q in points])
    direct = ground_truth_errors(estimated[1:], true[1:])
    zero = ground_truth_errors(np.zeros_like(true[1:]), true[1:])
    assert direct['median_mm'] < 0.8 * zero['median_mm'], (direct, zero)
