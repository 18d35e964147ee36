import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    clear_targets_markers,
    deserialize,
    matrix_to_pose_stamped,
    point_stamped_to_array,
    pose_stamped_to_matrix,
    serialize,
    stamp_ns,
    target_markers,
    target_positions,
)


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
@pytest.mark.parametrize('rotvec', [[0, 0, 0], [0.3, -0.2, 3.0], [np.pi, 0, 0]])
def test_pose_round_trip(rotvec, flavour):
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    matrix[:3, 3] = [0.01, -0.02, 0.3]
    message = deserialize(
        serialize(matrix_to_pose_stamped(matrix, stamp_ns=5, frame_id='world', flavour=flavour)),
        'geometry_msgs/msg/PoseStamped',
    )
    assert stamp_ns(message) == 5 and message.header.frame_id == 'world'
    np.testing.assert_allclose(pose_stamped_to_matrix(message), matrix, atol=1e-12)


def test_bad_pose_is_refused_and_targets_convert():
    message = matrix_to_pose_stamped(np.eye(4), stamp_ns=0, frame_id='world')
    message.pose.orientation.w = 0.0
    with pytest.raises(MessageConversionError, match='no valid orientation'):
        pose_stamped_to_matrix(message)
    positions = np.array([[0.01, 0.02, 0.08], [np.nan] * 3])
    array = deserialize(
        serialize(target_markers(positions, stamp_ns=3, frame_id='c')),
        'visualization_msgs/msg/MarkerArray',
    )
    found = target_positions(array)
    np.testing.assert_array_equal(found[0], positions[0])
    assert found[1] is None  # unknown: DELETE, not a NaN pose
    for marker in array.markers:
        values = [
            marker.pose.position.x,
            marker.pose.position.y,
            marker.pose.position.z,
            marker.pose.orientation.w,
            marker.scale.x,
            marker.color.a,
        ]
        assert np.isfinite(values).all() and marker.pose.orientation.w == 1.0
        assert marker.ns == 'targets' and marker.header.frame_id == 'c'
    cleared = deserialize(
        serialize(clear_targets_markers(stamp_ns=3, frame_id='c')),
        'visualization_msgs/msg/MarkerArray',
    )
    assert [m.action for m in cleared.markers] == [3]  # DELETEALL
    point = ROSBAGS.new(
        'geometry_msgs/msg/PointStamped',
        header=cleared.markers[0].header,
        point=ROSBAGS.new('geometry_msgs/msg/Point', x=1.0, y=2.0, z=3.0),
    )
    np.testing.assert_array_equal(point_stamped_to_array(point), [1, 2, 3])
