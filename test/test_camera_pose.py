"""A moving endoscope (contract: camera/pose): with camera_pose.enabled the camera's own motion
is left out of the deformation, without it the camera motion shows as deformation."""

import json

import pytest

from ros_helpers import live_demo
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FRAMES = 12
SWEEP_M = 0.003


def _demo(sequence, out, *parameters):
    live_demo(sequence, out, *parameters)
    return json.loads((out / 'report.json').read_text())['summary']


def test_camera_motion_is_left_out_with_the_pose(tmp_path):
    moving = write_phantom(
        tmp_path / 'moving',
        PhantomConfig(
            frames=FRAMES,
            width=160,
            height=128,
            seed=3,
            camera_motion_m=SWEEP_M,
            camera_motion_period_frames=24,
        ),
    )
    assert (moving / 'camera_poses.npy').exists()
    with_pose = _demo(moving, tmp_path / 'with_pose', 'camera_pose.enabled:=true')
    without_pose = _demo(moving, tmp_path / 'without_pose')
    errors = {
        name: report['causal']['rmse_mm']
        for name, report in (('with_pose', with_pose), ('without_pose', without_pose))
    }
    assert all(report['frames_with_points'] == FRAMES for report in (with_pose, without_pose)), (
        errors
    )
    # measured (RMSE, 3 mm sweep): the same phantom with a still camera 0.59, moving with the
    # pose 0.50, without 2.26 mm
    assert errors['with_pose'] < 1.0, errors
    assert errors['without_pose'] > 2 * errors['with_pose'] + 0.5, errors
