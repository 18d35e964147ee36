"""Both nodes are managed nodes: a supervisor drives their transitions over DDS (lifecycle_msgs
services), frames come out only while active, deactivate keeps the deformation node's
reference, cleanup tears down, and SIGINT ends either with exit status 0."""

from pathlib import Path

import numpy as np
import pytest

from msg_adapters import array_to_image, intrinsics_to_camera_info, serialize
from msg_adapters.flavours import rclpy_class
from ros_helpers import DIAGNOSTICS, PARAMS, Collector, spin_until, start, stop
from tadf_ros.camera import CameraIntrinsics

pytestmark = pytest.mark.ros

KEYPOINTS = '/endoscope/tracking/keypoints'
POINTS = '/endoscope/deformation/points'
SIZE = (48, 64)
INTRINSICS = CameraIntrinsics.pinhole(64, 48, 60.0, 60.0, 31.5, 23.5)


def _args(params_file: str, *overrides: str) -> list[str]:
    return [
        '--ros-args',
        '--params-file',
        str(PARAMS / params_file),
        '-r',
        '__ns:=/endoscope',
        '-p',
        'lifecycle.autostart:=false',
        '-p',
        'qos.reliability:=reliable',
        '-p',
        'inputs.use_mask:=false',
        '-p',
        'grid.rows:=4',
        '-p',
        'grid.cols:=4',
        *overrides,
    ]


def _transition(node, executor, name: str, transition: str) -> bool:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    client = node.create_client(ChangeState, f'/endoscope/{name}/change_state')
    assert client.wait_for_service(timeout_sec=20), f'{name} has no change_state service'
    request = ChangeState.Request()
    request.transition.id = getattr(Transition, f'TRANSITION_{transition.upper()}')
    future = client.call_async(request)
    assert spin_until(executor, future.done, 30), f'{transition} of {name} timed out'
    node.destroy_client(client)
    return bool(future.result().success)


def _state(node, executor, name: str) -> str:
    from lifecycle_msgs.srv import GetState

    client = node.create_client(GetState, f'/endoscope/{name}/get_state')
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(GetState.Request())
    assert spin_until(executor, future.done, 10)
    node.destroy_client(client)
    return future.result().current_state.label


def test_a_supervisor_drives_the_tracker_through_its_states(ros_node, capfd):
    from rclpy.qos import QoSProfile

    node, executor = ros_node
    collector = Collector(
        node,
        {
            KEYPOINTS: 'sensor_msgs/msg/PointCloud2',
            DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
        },
    )
    image = node.create_publisher(
        rclpy_class('sensor_msgs/msg/Image'), '/endoscope/left/image_rect', QoSProfile(depth=10)
    )
    info = node.create_publisher(
        rclpy_class('sensor_msgs/msg/CameraInfo'),
        '/endoscope/left/camera_info',
        QoSProfile(depth=10),
    )
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8)
    stamp = [10**9]

    def send(frames: int) -> None:
        for _ in range(frames):
            stamp[0] += 10**8
            info.publish(
                serialize(
                    intrinsics_to_camera_info(INTRINSICS, stamp_ns=stamp[0], frame_id='camera')
                )
            )
            image.publish(
                serialize(array_to_image(rgb, 'rgb8', stamp_ns=stamp[0], frame_id='camera'))
            )
            spin_until(executor, lambda: False, 0.1)

    tracker = start('tadf-tracker', *_args('tracker.yaml'))
    try:
        assert _state(node, executor, 'tadf_tracker') == 'unconfigured'
        assert spin_until(
            executor,
            lambda: collector.last_status('tadf_tracker').get('lifecycle_state') == 'unconfigured',
            10,
        )
        send(3)
        assert collector.count(KEYPOINTS) == 0
        assert _transition(node, executor, 'tadf_tracker', 'configure')
        assert _state(node, executor, 'tadf_tracker') == 'inactive'
        assert spin_until(executor, lambda: image.get_subscription_count() >= 1, 10)
        send(3)
        assert collector.count(KEYPOINTS) == 0  # configured, not publishing
        assert _transition(node, executor, 'tadf_tracker', 'activate')
        send(4)
        assert spin_until(executor, lambda: collector.count(KEYPOINTS) >= 3, 10), str(
            collector.last_status('tadf_tracker')
        )
        assert _transition(node, executor, 'tadf_tracker', 'deactivate')
        spin_until(executor, lambda: False, 0.5)
        published = collector.count(KEYPOINTS)
        send(3)
        spin_until(executor, lambda: False, 0.5)
        assert collector.count(KEYPOINTS) == published
        assert spin_until(
            executor,
            lambda: int(collector.last_status('tadf_tracker').get('frames_while_inactive', 0)) >= 3,
            10,
        )
        assert _transition(node, executor, 'tadf_tracker', 'cleanup')
        assert _state(node, executor, 'tadf_tracker') == 'unconfigured'
        assert spin_until(executor, lambda: image.get_subscription_count() == 0, 10)
        assert _transition(node, executor, 'tadf_tracker', 'configure')
        assert _transition(node, executor, 'tadf_tracker', 'activate')
        send(3)
        assert spin_until(executor, lambda: collector.count(KEYPOINTS) > published, 10)
    finally:
        log = stop(tracker)
    assert tracker.returncode == 0, log
    assert 'Traceback' not in log, log
    # this test's camera_info publisher is volatile, as most drivers': no warning in its log
    assert 'incompatible QoS' not in capfd.readouterr().err


def _trainer_children(pid: int) -> list[str]:
    """The command lines of the process's children that are multiprocessing workers."""
    import subprocess

    children = subprocess.run(['pgrep', '-P', str(pid)], capture_output=True, text=True)
    commands = []
    for child in children.stdout.split():
        try:
            commands.append(Path(f'/proc/{child}/cmdline').read_text())
        except OSError:
            continue
    return [command for command in commands if 'spawn_main' in command]


def test_a_deformation_node_that_cannot_configure_says_why_and_stays_unconfigured(
    ros_node, tmp_path
):
    node, executor = ros_node
    missing = tmp_path / 'missing.pt'
    deformation = start(
        'tadf-deformation',
        *_args('deformation.yaml', '-p', f'checkpoint.resume_path:={missing}'),
    )
    try:
        assert not _transition(node, executor, 'tadf_deformation', 'configure')
        assert _state(node, executor, 'tadf_deformation') == 'unconfigured'
        # the trainer process the failed configure had started ends with it
        assert spin_until(executor, lambda: not _trainer_children(deformation.pid), 20)
    finally:
        log = stop(deformation)
    assert 'configure failed' in log and str(missing) in log, log
    assert deformation.returncode == 0 and 'Traceback' not in log, log


def test_autostart_off_and_a_failed_configure_at_start_exit_cleanly():
    from ros_helpers import run

    result = run(
        'tadf-deformation',
        '--ros-args',
        '-p',
        'model.enabled:=false',
        '-p',
        'checkpoint.resume_path:=/nonexistent/checkpoint.pt',
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().count('\n') == 0 and 'error:' in result.stderr, result.stderr


def test_qos_is_overridden_per_topic_the_ros_way(ros_node):
    from rclpy.qos import ReliabilityPolicy

    node, executor = ros_node
    tracker = start(
        'tadf-tracker',
        '--ros-args',
        '-r',
        '__ns:=/endoscope',
        '-p',
        'qos_overrides./endoscope/left/image_rect.subscription.reliability:=reliable',
        '-p',
        'qos_overrides./endoscope/tracking/keypoints.publisher.depth:=3',
    )
    try:

        def infos(topic: str, kind: str) -> list:
            getter = getattr(node, f'get_{kind}_info_by_topic')
            return [i for i in getter(topic) if i.node_name == 'tadf_tracker']

        assert spin_until(
            executor,
            lambda: (
                infos('/endoscope/left/image_rect', 'subscriptions')
                and infos('/endoscope/mask/image', 'subscriptions')
                and infos(KEYPOINTS, 'publishers')
            ),
            20,
        )
        image = infos('/endoscope/left/image_rect', 'subscriptions')[0].qos_profile
        mask = infos('/endoscope/mask/image', 'subscriptions')[0].qos_profile
        assert image.reliability == ReliabilityPolicy.RELIABLE
        assert mask.reliability == ReliabilityPolicy.BEST_EFFORT  # qos.reliability's default
    finally:
        log = stop(tracker)
    assert tracker.returncode == 0 and 'unknown parameter' not in log, log


def test_a_bug_in_the_work_is_counted_and_its_traceback_logged_once(ros_context, capfd):
    """What no input can cause (bad input raises InputError, counted by its cause) is a bug:
    the node goes on, counts it as internal_error and logs its traceback, once per place."""
    import time

    from rclpy.parameter import Parameter

    from tadf_ros.nodes.tracker_node import TrackerNode

    node = TrackerNode(
        context=ros_context,
        parameter_overrides=[Parameter('grid.rows', value=4), Parameter('grid.cols', value=4)],
    )
    assert node.lifecycle_state == 'unconfigured' and node.worker is None  # built, not started
    node.autostart()
    assert node.lifecycle_state == 'active'
    try:
        for stamp in (1, 2, 3):
            node.worker.put((stamp, {}, time.monotonic()))  # a set without its image
            time.sleep(0.2)
        deadline = time.monotonic() + 10
        while node.drops.counts['internal_error'] < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.drops.counts['internal_error'] == 3
    finally:
        node.finish()
        node.destroy_node()
    log = capfd.readouterr().err
    assert log.count('Traceback (most recent call last)') == 1, log
    assert "KeyError: 'image'" in log and 'skipped.internal_error' in log


def test_a_model_file_gives_the_model_parameters_their_values_and_a_given_one_wins(
    ros_context, tmp_path
):
    """``ros2 param get`` shows what the node trains with: the file's values where no parameter
    is given, and a given parameter even where it equals the built-in default."""
    import yaml
    from rclpy.parameter import Parameter

    from tadf_ros.nodes.deformation_node import DeformationNode

    path = tmp_path / 'model.yaml'
    path.write_text(
        yaml.safe_dump({'renderer': {'samples_near_surface': 24}, 'trainer': {'seed': 7}})
    )
    node = DeformationNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('model.config_file', value=str(path)),
            Parameter('model.seed', value=0),
            Parameter('model.training_process', value=False),
        ],
    )
    try:
        assert node.get_parameter('model.samples_near_surface').value == 24
        assert node.get_parameter('model.seed').value == 0
        node.autostart()
        model = node.session.config.model
        assert (model.renderer.samples_near_surface, model.trainer.seed) == (24, 0)
    finally:
        node.finish()
        node.destroy_node()


def test_a_node_names_the_parameters_it_was_given_and_does_not_declare(ros_context, capfd):
    """A misspelt key is logged, not silently dropped; a given value keeps its parameter's
    descriptor (read-only, its range); a value of the wrong type is refused by name."""
    from rclpy.parameter import Parameter

    from tadf_ros.errors import ConfigError
    from tadf_ros.nodes.tracker_node import TrackerNode

    node = TrackerNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('grid.rows', value=6),
            Parameter('grid.rowz', value=3),
            Parameter('qos_overrides./left/image_rect.subscription.depth', value=3),
        ],
    )
    try:
        assert node.values['grid.rows'] == 6 and node.get_parameter('grid.rows').value == 6
        descriptor = node.describe_parameter('grid.rows')
        assert descriptor.read_only and descriptor.integer_range[0].to_value == 256
        assert not node.has_parameter('grid.rowz')
    finally:
        node.destroy_node()
    log = capfd.readouterr().err
    assert 'unknown parameter(s) ignored: grid.rowz' in log and 'qos_overrides' not in log, log
    with pytest.raises(ConfigError, match=r"grid.rows must be of type int .*got 'six' \(str\)"):
        TrackerNode(context=ros_context, parameter_overrides=[Parameter('grid.rows', value='six')])
