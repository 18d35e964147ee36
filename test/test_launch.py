"""The launch file as `ros2 launch tadf_ros tadf.launch.py` runs it: the real Jazzy launch and
launch_ros (../shared/peers/launch), the package found through the ament index of an install
laid out as `pip install .` lays it out (share/ and the ament index entry, the console scripts
in bin/)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import shared_dir, shared_missing
from ros_helpers import BIN

ROOT = Path(__file__).resolve().parents[1]
PEERS = ('launch', 'launch_ros', 'ros2launch', 'osrf_pycommon')
pytestmark = [pytest.mark.ros, pytest.mark.slow]
# what `ros2 launch PKG FILE ARGS` runs (ros2launch's command, without ros2cli)
RUN = (
    'import sys; from ros2launch.api import get_share_file_path_from_package, '
    'launch_a_launch_file; sys.exit(launch_a_launch_file(launch_file_path='
    "get_share_file_path_from_package(package_name='tadf_ros', file_name='tadf.launch.py'), "
    'launch_file_arguments=sys.argv[1:], noninteractive=True))'
)
STARTED = re.compile(r'\[(tadf-\w+)-\d+\]: process started with pid \[(\d+)\]')


@pytest.fixture(scope='module')
def launch_environment(tmp_path_factory) -> dict[str, str]:
    peers = shared_dir() / 'peers' / 'launch'
    if not (peers / 'launch_ros').is_dir():
        shared_missing(peers)
    root = tmp_path_factory.mktemp('launch')
    prefix = root / 'prefix'
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'tadf_ros').touch()
    share = prefix / 'share' / 'tadf_ros'
    share.mkdir()
    shutil.copy(ROOT / 'package.xml', share)
    for name in ('launch', 'params', 'rviz'):
        shutil.copytree(ROOT / name, share / name)
    (prefix / 'bin').mkdir()
    for script in ('tadf-tracker', 'tadf-deformation'):
        (prefix / 'bin' / script).symlink_to(BIN / script)
    # launch_ros.actions imports composition_interfaces (no wheel here): its interface only
    stub = root / 'stubs' / 'composition_interfaces'
    stub.mkdir(parents=True)
    (stub / '__init__.py').touch()
    (stub / 'srv.py').write_text('class LoadNode:\n    Request = object\n    Response = object\n')
    environment = dict(os.environ)
    environment['PYTHONPATH'] = os.pathsep.join(
        [str(peers / name) for name in PEERS] + [str(root / 'stubs')]
    )
    environment['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix), *filter(None, [os.environ.get('AMENT_PREFIX_PATH')])]
    )
    environment['ROS_DOMAIN_ID'] = str(60 + os.getpid() % 40)
    return environment


def _launch(environment: dict[str, str], *arguments: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-c', RUN, *arguments],
        env=environment,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _read_until(process: subprocess.Popen, pattern: re.Pattern, count: int, timeout_s: float):
    """Lines of the launch's output until ``count`` lines matched ``pattern`` (the matches)."""
    import selectors

    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    matches, lines = [], []
    deadline = time.monotonic() + timeout_s
    while len(matches) < count and time.monotonic() < deadline:
        if not selector.select(timeout=0.5):
            continue
        line = process.stdout.readline()
        if not line:
            break
        lines.append(line)
        found = pattern.search(line)
        if found:
            matches.append(found)
    return matches, ''.join(lines)


def _finish(process: subprocess.Popen, timeout_s: float = 60) -> str:
    """SIGINT the launch (a terminal's Ctrl-C) unless it ended, and what it printed after."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        output, _ = process.communicate()
    return output


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f'/proc/{pid}/stat').read_text().split()[2] != 'Z'


def test_a_params_file_the_nodes_would_refuse_stops_the_launch_before_any_node(
    launch_environment, tmp_path
):
    wrong_type = tmp_path / 'wrong_type.yaml'
    wrong_type.write_text('/**:\n  ros__parameters:\n    grid.rows: sixteen\n')
    misspelt = tmp_path / 'misspelt.yaml'
    misspelt.write_text('tadf_tracker:\n  ros__parameters:\n    grid.rowz: 16\n')
    for path, expected in (
        (wrong_type, 'parameter grid.rows must be of type int'),
        (misspelt, 'tadf_tracker has no parameter grid.rowz'),
        (tmp_path / 'missing.yaml', 'does not exist'),
    ):
        process = _launch(launch_environment, f'params_file:={path}')
        try:
            output, _ = process.communicate(timeout=90)
        finally:
            _finish(process)
        assert process.returncode == 1, output
        assert expected in output and str(path) in output, output
        assert 'process started' not in output, output


def test_a_plain_node_key_applies_and_the_command_line_beats_the_file(launch_environment, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text(
        'tadf_deformation:\n  ros__parameters:\n    lifecycle.autostart: true\n'
        '/**:\n  ros__parameters:\n    grid.rows: 12\n    grid.cols: 16\n'
    )
    process = _launch(
        launch_environment, f'params_file:={params}', 'autostart:=false', 'rviz:=true'
    )
    try:
        started, output = _read_until(process, STARTED, 2, 60)
        assert len(started) == 2, output
        assert 'rviz2 is not installed: left out' in output, output
        import rclpy
        import rclpy.executors
        from rclpy.context import Context

        context = Context()
        rclpy.init(context=context, domain_id=int(launch_environment['ROS_DOMAIN_ID']))
        node = rclpy.create_node('launch_probe', context=context)
        try:
            from lifecycle_msgs.srv import GetState
            from rcl_interfaces.srv import GetParameters

            executor = rclpy.executors.SingleThreadedExecutor(context=context)
            executor.add_node(node)
            answers = {}
            for name in ('tadf_tracker', 'tadf_deformation'):
                client = node.create_client(GetState, f'/endoscope/{name}/get_state')
                assert client.wait_for_service(timeout_sec=30), output
                future = client.call_async(GetState.Request())
                executor.spin_until_future_complete(future, timeout_sec=10)
                answers[name] = future.result().current_state.label
            parameters = node.create_client(GetParameters, '/endoscope/tadf_tracker/get_parameters')
            assert parameters.wait_for_service(timeout_sec=10)
            future = parameters.call_async(GetParameters.Request(names=['grid.rows']))
            executor.spin_until_future_complete(future, timeout_sec=10)
            rows = future.result().values[0].integer_value
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        # autostart:=false on the command line wins over the file's true
        assert answers == {'tadf_tracker': 'unconfigured', 'tadf_deformation': 'unconfigured'}
        assert rows == 12
    finally:
        output += _finish(process)
    assert process.returncode == 0, output
    assert 'Traceback' not in output, output


def test_a_node_that_dies_ends_the_launch_with_an_error(
    launch_environment,
):
    process = _launch(launch_environment)
    try:
        started, output = _read_until(process, STARTED, 2, 60)
        pids = {match.group(1): int(match.group(2)) for match in started}
        assert set(pids) == {'tadf-tracker', 'tadf-deformation'}, output
        time.sleep(3.0)
        os.kill(pids['tadf-deformation'], signal.SIGKILL)
        process.wait(timeout=60)
    finally:
        output += _finish(process)
    assert process.returncode == 1, output
    assert 'tadf_deformation exited with status -9' in output or 'exited with status' in output
    assert not _alive(pids['tadf-tracker']), output  # the pair ends together
