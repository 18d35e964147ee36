import os
import random
from pathlib import Path

# two pytest-xdist workers share the two cores: a test's torch, OpenMP and OpenBLAS pools (its
# own and its processes') take one thread each instead of one per core, never four on two
if int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1')) > 1:
    for _pool in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(_pool, '1')

import pytest  # noqa: E402

from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.ros.dds import project_profile_environment

SMALL = PhantomConfig(frames=12, width=160, height=128, seed=3)


def _domain_of_this_run() -> int:
    """A DDS domain in 1-100 drawn for this run; under pytest-xdist one per worker, the workers
    of one run never sharing one."""
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:])
    run = os.environ.get('PYTEST_XDIST_TESTRUNUID', str(os.getpid()))
    return 1 + random.Random(run).randrange(100 // workers) * workers + worker


@pytest.fixture(scope='session', autouse=True)
def isolated_dds():
    """A DDS domain of this run's own (concurrent runs on one machine do not hear each other),
    discovery on this host, the project's Fast DDS profile; undone after the session."""
    with pytest.MonkeyPatch.context() as patch:
        if not os.environ.get('ROS_DOMAIN_ID'):
            patch.setenv('ROS_DOMAIN_ID', str(_domain_of_this_run()))
        if not os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE'):
            patch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        for name, value in project_profile_environment(os.environ).items():
            patch.setenv(name, value)
        yield


def shared_dir() -> Path:
    """The project's shared folder: $TADF_SHARED, else ../shared beside the project root."""
    return Path(
        os.environ.get('TADF_SHARED', Path(__file__).resolve().parents[1] / '..' / 'shared')
    ).resolve()


def shared_missing(path: Path) -> None:
    """A test that needs the shared folder's ``path`` skips without it (a user's clone), and
    fails where TADF_REQUIRE_SHARED=1 (CI: nothing may be skipped there)."""
    reason = f"{path} is missing: set TADF_SHARED to the project's shared folder"
    if os.environ.get('TADF_REQUIRE_SHARED') == '1':
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope='session')
def hamlyn_invivo() -> Path:
    """The real in-vivo clip of the shared folder (read there, never copied into the repo)."""
    path = shared_dir() / 'real' / 'hamlyn_invivo'
    if not (path / 'images').is_dir():
        shared_missing(path)
    return path


@pytest.fixture(scope='session')
def small_phantom(tmp_path_factory) -> Path:
    return write_phantom(tmp_path_factory.mktemp('phantom') / 'seq', SMALL)


@pytest.fixture(scope='session')
def phantom_bag(small_phantom, tmp_path_factory) -> Path:
    from bags.from_endonerf import convert

    out = tmp_path_factory.mktemp('bag') / 'phantom_bag'
    convert(small_phantom, out, fps=15.0, start_stamp_s=1000.0)
    return out


@pytest.fixture(scope='session')
def ros_context():
    import rclpy

    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_node(ros_context, request):
    """A test node with its own executor, on the session's context."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node(
        f'test_{request.node.name}'[:60].replace('[', '_').replace(']', '_').replace('-', '_'),
        context=ros_context,
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    yield node, executor
    node.destroy_node()
