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
    decoded = camera_info_to_intrinsics(
        deserialize(serialize(message), 'sensor_msgs/msg/CameraInfo')
    )
    np.testing.assert_allclose(decoded.k, right.k)
    assert decoded.p[0, 3] == pytest.approx(-569.47 * 0.005)
    assert decoded.baseline_m == pytest.approx(0.005)
    assert (decoded.fx, decoded.fy, decoded.cx, decoded.cy) == (569.47, 570.0, 319.5, 255.5)
    assert (decoded.width, decoded.height) == (640, 512)


def test_a_message_does_not_share_its_arrays_with_the_camera():
    camera = CameraIntrinsics.pinhole(640, 512, 569.47, 570.0, 319.5, 255.5)
    message = intrinsics_to_camera_info(camera, stamp_ns=5, frame_id='left')
    message.k[:] = 0  # what a test of uncalibrated input does to the message
    message.p[:] = 0
    assert camera.fx == 569.47 and camera.p[0, 0] == 569.47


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


def test_binning_and_a_region_of_interest_give_the_sent_image_s_intrinsics():
    full = CameraIntrinsics.pinhole(1280, 1024, 1000.0, 1000.0, 639.5, 511.5, baseline_m=0.005)
    message = intrinsics_to_camera_info(full, stamp_ns=0, frame_id='c')
    message.binning_x = message.binning_y = 2
    binned = camera_info_to_intrinsics(message)
    assert (binned.width, binned.height) == (640, 512)
    assert binned.fx == binned.fy == 500.0 and (binned.cx, binned.cy) == (319.75, 255.75)
    assert binned.baseline_m == pytest.approx(0.005)
    message.binning_x = message.binning_y = 0  # 0 means 1, as in sensor_msgs
    message.roi.x_offset, message.roi.y_offset = 100, 50
    message.roi.width, message.roi.height = 640, 480
    cropped = camera_info_to_intrinsics(message)
    assert (cropped.width, cropped.height) == (640, 480)
    assert cropped.fx == 1000.0 and (cropped.cx, cropped.cy) == (539.5, 461.5)
