import numpy as np
import pytest

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    camera_info_to_intrinsics,
    deserialize,
    intrinsics_to_camera_info,
    serialize,
)
from tadf_ros.camera import CameraIntrinsics


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
def test_round_trip_keeps_k_p_and_baseline(flavour):
    right = CameraIntrinsics.pinhole(640, 512, 569.47, 570.0, 319.5, 255.5, baseline_m=0.005)
    message = intrinsics_to_camera_info(right, stamp_ns=5, frame_id='right', flavour=flavour)
    decoded = camera_info_to_intrinsics(deserialize(serialize(message),
                                                    'sensor_msgs/msg/CameraInfo'))
    np.testing.assert_allclose(decoded.k, right.k)
    assert decoded.p[0, 3] == pytest.approx(-569.47 * 0.005)
    assert decoded.baseline_m == pytest.approx(0.005)
    assert (decoded.fx, decoded.fy, decoded.cx, decoded.cy) == (569.47, 570.0, 319.5, 255.5)
    assert (decoded.width, decoded.height) == (640, 512)


def test_rectified_intrinsics_come_from_p_not_k():
    raw = CameraIntrinsics.pinhole(640, 512, 600.0, 600.0, 320.0, 256.0)
    rectified = CameraIntrinsics.pinhole(640, 512, 550.0, 550.0, 310.0, 250.0)
    message = intrinsics_to_camera_info(raw, stamp_ns=0, frame_id='left')
    message.p = rectified.p.reshape(12).copy()
    decoded = camera_info_to_intrinsics(message)
    assert (decoded.fx, decoded.fy, decoded.cx, decoded.cy) == (550.0, 550.0, 310.0, 250.0)
    message.p = np.zeros(12)
    assert camera_info_to_intrinsics(message).fx == 600.0  # no P: K as it is


def test_uncalibrated_camera_info_is_rejected():
    with pytest.raises(MessageConversionError, match='uncalibrated'):
        camera_info_to_intrinsics(ROSBAGS.new('sensor_msgs/msg/CameraInfo', width=4, height=4))
