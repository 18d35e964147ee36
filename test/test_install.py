"""The package as ROS users build it: colcon into a temporary install space."""

import shutil
import subprocess
from pathlib import Path

import pytest

from tadf_ros.cli.commands import CONSOLE_SCRIPTS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.skipif(
    shutil.which('colcon') is None,
    reason='colcon is not installed (Debian: apt-get install colcon '
    'python3-colcon-ros; .ci/run installs them where it can)',
)
def test_colcon_builds_the_package_with_its_share_files_and_scripts(tmp_path):
    source = tmp_path / 'src' / 'tadf_ros'
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(
            '.venv', '.git', 'build', 'install', 'log', 'out', '*.egg-info', '__pycache__'
        ),
    )
    result = subprocess.run(
        [
            'colcon',
            'build',
            '--base-paths',
            str(tmp_path / 'src'),
            '--build-base',
            str(tmp_path / 'build'),
            '--install-base',
            str(tmp_path / 'install'),
            '--event-handlers',
            'console_direct-',
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    prefix = tmp_path / 'install' / 'tadf_ros'
    share = prefix / 'share' / 'tadf_ros'
    for name in (
        'package.xml',
        'launch/tadf.launch.py',
        'params/tracker.yaml',
        'params/deformation.yaml',
        'rviz/tadf.rviz',
        'foxglove/tadf.json',
    ):
        assert (share / name).is_file(), name
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'tadf_ros').is_file()
    scripts = prefix / 'lib' / 'tadf_ros'
    missing = [name for name in CONSOLE_SCRIPTS if not (scripts / name).is_file()]
    assert not missing, f'{scripts} lacks {missing}'
    profiles = list(prefix.rglob('tadf_ros/ros/fastdds_profile.xml'))
    assert profiles, 'the DDS profile was not installed with the package'
