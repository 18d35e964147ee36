"""The launch file as `ros2 launch tadf_ros tadf.launch.py` runs it: the real Jazzy launch and
launch_ros (../shared/peers/launch), the package found through the ament index of an install
laid out as `pip install .` lays it out (share/ and the ament index entry, the console scripts
in bin/)."""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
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
# a deformation node configured and active: it logs its DDS profile once autostart is done
NO_LINE = re.compile(r'(?!)')  # a pattern no line matches
UP = re.compile(r'\[tadf-deformation-\d+\].*DDS profile')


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
    # launch_ros writes each node's parameters to a temporary file it never removes
    (root / 'tmp').mkdir()
    environment['TMPDIR'] = str(root / 'tmp')
    return environment


class LaunchRun:
    """A running `ros2 launch` whose output a thread reads line by line (select() on the pipe
    under a buffered readline misses lines that came in one read with the one before)."""

    def __init__(self, environment: dict[str, str], *arguments: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, '-c', RUN, *arguments],
            env=environment,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def read_until(self, pattern: re.Pattern, count: int, timeout_s: float):
        """Lines of the output until ``count`` lines matched ``pattern`` (the matches)."""
        matches, lines = [], []
        deadline = time.monotonic() + timeout_s
        while len(matches) < count and time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                self._lines.put(None)  # the end stays the end
                break
            lines.append(line)
            found = pattern.search(line)
            if found:
                matches.append(found)
        return matches, ''.join(lines)

    def finish(self, timeout_s: float = 60) -> str:
        """SIGINT the launch (a terminal's Ctrl-C) unless it ended; what it printed since."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGINT)
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
        self._reader.join(timeout=10)
        _, rest = self.read_until(NO_LINE, 1, 0.5)  # to the end
        return rest

    @property
    def returncode(self) -> int | None:
        return self.process.returncode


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
        run = LaunchRun(launch_environment, f'params_file:={path}')
        try:
            run.process.wait(timeout=90)
        finally:
            output = run.finish()
        assert run.returncode == 1, output
        assert expected in output and str(path) in output, output
        assert 'process started' not in output, output


def test_a_plain_node_key_applies_and_the_command_line_beats_the_file(launch_environment, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text(
        'tadf_deformation:\n  ros__parameters:\n    lifecycle.autostart: true\n'
        '/**:\n  ros__parameters:\n    grid.rows: 12\n    grid.cols: 16\n'
    )
    run = LaunchRun(launch_environment, f'params_file:={params}', 'autostart:=false', 'rviz:=true')
    try:
        started, output = run.read_until(STARTED, 2, 60)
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
        output += run.finish()
    assert run.returncode == 0, output
    assert 'Traceback' not in output, output


def test_a_node_that_dies_ends_the_launch_with_an_error(
    launch_environment,
):
    run = LaunchRun(launch_environment)
    try:
        started, output = run.read_until(STARTED, 2, 60)
        pids = {match.group(1): int(match.group(2)) for match in started}
        assert set(pids) == {'tadf-tracker', 'tadf-deformation'}, output
        time.sleep(3.0)
        os.kill(pids['tadf-deformation'], signal.SIGKILL)
        run.process.wait(timeout=60)
    finally:
        output += run.finish()
    assert run.returncode == 1, output
    assert 'tadf_deformation exited with status -9' in output or 'exited with status' in output
    assert not _alive(pids['tadf-tracker']), output  # the pair ends together


def test_with_respawn_a_killed_node_comes_back_and_the_launch_goes_on(launch_environment):
    run = LaunchRun(launch_environment, 'respawn:=true')
    try:
        started, output = run.read_until(STARTED, 2, 60)
        pids = {match.group(1): int(match.group(2)) for match in started}
        up, more = run.read_until(UP, 1, 90)
        output += more
        assert up, output
        os.kill(pids['tadf-deformation'], signal.SIGKILL)
        killed = time.monotonic()
        again, more = run.read_until(STARTED, 1, 30)
        output += more
        assert again and again[0].group(1) == 'tadf-deformation', output
        up, more = run.read_until(UP, 1, 90)
        output += more
        assert up and run.process.poll() is None, output  # the launch goes on
        print(f'killed deformation node active again after {time.monotonic() - killed:.1f} s')
    finally:
        output += run.finish()
    assert run.returncode == 0, output
