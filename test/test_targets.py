"""Targets (deformation/targets/add -> deformation/targets) followed against ground truth, and
a mesh that visualisers keep up with (mesh.publish_rate_hz, mesh.max_triangles), over DDS."""

import numpy as np
import pytest

from msg_adapters import (
    ROSBAGS,
    array_to_image,
    header,
    intrinsics_to_camera_info,
    mesh_from_marker_cdr,
    serialize,
    stamp_ns,
    target_positions,
)
from msg_adapters.flavours import deserialize, rclpy_class
from ros_helpers import DIAGNOSTICS, SMALL_GRID, Collector, node_args, spin_until, start, stop
from tadf_ros.contract import frame_stamp_ns
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import load_ground_truth
from tadf_ros.geometry.pinhole import depth_to_points

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TARGETS = '/endoscope/deformation/targets'
MESH = '/endoscope/deformation/mesh'
FRAME = 'endoscope_left_optical_frame'
TRACKER = node_args('tracker.yaml', *SMALL_GRID)
DEFORMATION = node_args(
    'deformation.yaml',
    '-p',
    'model.enabled:=false',
    '-p',
    'mesh.max_triangles:=300',
    '-p',
    'mesh.publish_rate_hz:=4.0',
)
INPUT_TYPES = {
    'left/image_rect': 'sensor_msgs/msg/Image',
    'left/camera_info': 'sensor_msgs/msg/CameraInfo',
    'depth/image': 'sensor_msgs/msg/Image',
    'mask/image': 'sensor_msgs/msg/Image',
}
ADDED_AT = 2
TARGET_PIXELS = [(60, 50), (100, 70), (80, 90)]  # (u, v) on tissue in the reference frame


def _frame_messages(sequence, frame, stamp):
    return {
        'left/image_rect': array_to_image(frame.rgb, 'rgb8', stamp_ns=stamp, frame_id=FRAME),
        'left/camera_info': intrinsics_to_camera_info(
            sequence.intrinsics, stamp_ns=stamp, frame_id=FRAME
        ),
        'depth/image': array_to_image(frame.depth_m, '32FC1', stamp_ns=stamp, frame_id=FRAME),
        'mask/image': array_to_image(
            frame.excluded.astype(np.uint8) * 255, 'mono8', stamp_ns=stamp, frame_id=FRAME
        ),
    }


def _set_parameter(node, executor, name, value):
    """The result of setting one parameter of the running deformation node."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = node.create_client(SetParameters, '/endoscope/tadf_deformation/set_parameters')
    assert client.wait_for_service(timeout_sec=10)
    kind, field = (
        (ParameterType.PARAMETER_DOUBLE, 'double_value')
        if isinstance(value, float)
        else (ParameterType.PARAMETER_INTEGER, 'integer_value')
    )
    request = SetParameters.Request(
        parameters=[Parameter(name=name, value=ParameterValue(type=kind, **{field: value}))]
    )
    future = client.call_async(request)
    assert spin_until(executor, future.done, 10)
    return future.result().results[0]


def test_targets_follow_the_tissue_and_the_mesh_is_limited(small_phantom, ros_node):
    from rclpy.qos import QoSProfile
    from std_srvs.srv import Trigger

    node, executor = ros_node
    sequence = EndoNerfSequence(small_phantom)
    frames = list(sequence)
    stamps = [frame_stamp_ns(frame.index, 15.0, 1000.0) for frame in frames]
    gt = load_ground_truth(small_phantom)
    x_ref = depth_to_points(frames[0].depth_m.astype(np.float64), sequence.intrinsics)
    truth = np.array(
        [
            [x_ref[v, u] + gt['deformation'][t, v, u] for u, v in TARGET_PIXELS]
            for t in range(len(frames))
        ]
    )
    assert np.isfinite(truth).all()
    collector = Collector(
        node,
        {
            TARGETS: 'visualization_msgs/msg/MarkerArray',
            MESH: 'visualization_msgs/msg/Marker',
            DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
        },
    )
    publishers = {
        topic: node.create_publisher(
            rclpy_class(msgtype), f'/endoscope/{topic}', QoSProfile(depth=50)
        )
        for topic, msgtype in INPUT_TYPES.items()
    }
    add = node.create_publisher(
        rclpy_class('geometry_msgs/msg/PointStamped'),
        '/endoscope/deformation/targets/add',
        QoSProfile(depth=10),
    )
    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION)
    try:
        assert spin_until(
            executor,
            lambda: (
                publishers['left/image_rect'].get_subscription_count() >= 2
                and add.get_subscription_count() >= 1
                and collector.deformation_sees_tracker()
            ),
            30,
        ), stop(deformation)
        spin_until(executor, lambda: False, 2.0)
        for index, (frame, stamp) in enumerate(zip(frames, stamps, strict=True)):
            for topic, message in _frame_messages(sequence, frame, stamp).items():
                publishers[topic].publish(serialize(message))
            spin_until(executor, lambda: False, 1 / 15)
            if index == ADDED_AT:
                assert spin_until(executor, lambda: collector.count(TARGETS) > ADDED_AT, 20)
                for point in truth[ADDED_AT]:
                    message = ROSBAGS.new(
                        'geometry_msgs/msg/PointStamped',
                        header=header(ROSBAGS, stamps[ADDED_AT], FRAME),
                        point=ROSBAGS.new(
                            'geometry_msgs/msg/Point', x=point[0], y=point[1], z=point[2]
                        ),
                    )
                    add.publish(serialize(message))
                spin_until(executor, lambda: False, 0.5)
        assert spin_until(executor, lambda: collector.count(TARGETS) >= len(frames), 30)
        client = node.create_client(Trigger, '/endoscope/tadf_deformation/clear_targets')
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10) and future.result().success
        assert future.result().message == '3 target(s) removed'
        assert _set_parameter(node, executor, 'mesh.publish_rate_hz', 0.0).successful
        assert _set_parameter(node, executor, 'model.takeover_agreement_m', 0.002).successful
        assert _set_parameter(node, executor, 'model.takeover_image_agreement_px', 2.0).successful
        assert _set_parameter(node, executor, 'instruments.max_saturation', 0.2).successful
        refused = _set_parameter(node, executor, 'points.stride_px', 4)
        assert not refused.successful and 'read-only' in refused.reason
        assert not _set_parameter(node, executor, 'alert_displacement_m', 5.0).successful
        meshes_before = collector.count(MESH)
        for topic, message in _frame_messages(sequence, frames[-1], stamps[-1] + 10**8).items():
            publishers[topic].publish(serialize(message))
        spin_until(
            executor,
            lambda: (
                collector.count(TARGETS) > len(frames) and collector.count(MESH) > meshes_before
            ),
            20,
        )
    finally:
        log = stop(deformation)
        stop(tracker)
    arrays = [
        deserialize(d, 'visualization_msgs/msg/MarkerArray') for d in collector.messages[TARGETS]
    ]
    cleared = [a for a in arrays if [m.action for m in a.markers] == [3]]  # one DELETEALL
    assert len(cleared) == 1, log
    arrays = [a for a in arrays if a is not cleared[0]]
    assert len(arrays) == len(stamps) + 1, log
    markers = [m for a in arrays for m in a.markers]
    assert {m.header.frame_id for m in markers} == {FRAME}
    assert all(m.ns == 'targets' and m.pose.orientation.w == 1.0 for m in markers)
    assert all(
        np.isfinite([m.pose.position.x, m.pose.position.y, m.pose.position.z]).all()
        for m in markers
    )
    assert [len(a.markers) for a in arrays[: ADDED_AT + 1]] == [0] * (ADDED_AT + 1)
    assert all(len(a.markers) == 3 for a in arrays[ADDED_AT + 1 : -1]) and not arrays[-1].markers
    assert [stamp_ns(a.markers[0]) for a in arrays[ADDED_AT + 1 : -1]] == stamps[ADDED_AT + 1 :]
    positions = [target_positions(a) for a in arrays[ADDED_AT + 1 : -1]]
    assert all(sorted(p) == [0, 1, 2] and all(v is not None for v in p.values()) for p in positions)
    positions = [np.array([p[i] for i in range(3)]) for p in positions]
    followed = np.array(positions)
    error = np.linalg.norm(followed - truth[ADDED_AT + 1 :], axis=2)
    still = np.linalg.norm(truth[ADDED_AT] - truth[ADDED_AT + 1 :], axis=2)
    # measured: mean error 0.55 mm (largest 2.1) while the targets move 2.1 mm on average
    assert still.mean() > 0.5e-3
    assert error.mean() < 0.5 * still.mean(), (error.mean(), still.mean())
    meshes = [mesh_from_marker_cdr(d) for d in collector.messages[MESH]]
    # 12 frames at 15 Hz, the mesh at most 4 Hz (and always with a new reference), then one
    assert 2 <= len(meshes) <= 7, [m.stamp_ns for m in meshes]
    assert meshes[-1].stamp_ns == stamps[-1] + 10**8  # every frame after the rate was set to 0
    assert meshes[0].stamp_ns == stamps[0]
    assert all(0 < len(m.points) <= 3 * 300 for m in meshes)
    assert all(len(m.points) == len(m.colors) for m in meshes)
