"""rosdep can install the package: every key of package.xml resolves in rosdistro's database
for Jazzy (a copy in the shared folder), and every third-party module the code imports is
declared."""

import ast
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest
import yaml

from conftest import shared_dir, shared_missing

ROOT = Path(__file__).resolve().parents[1]
# imported module -> the rosdep key that provides it
MODULE_KEYS = {
    'numpy': 'python3-numpy',
    'cv2': 'python3-opencv',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'skimage': 'python3-skimage',
    'torch': 'python3-torch',
    'trimesh': 'python3-trimesh-pip',
    'rosbags': 'python3-rosbags-pip',
    'mcap': 'mcap-ros2-support',
    'rclpy': 'rclpy',
    'rcl_interfaces': 'rcl_interfaces',
    'ament_index_python': 'ament_index_python',
    'sensor_msgs': 'sensor_msgs',
    'visualization_msgs': 'visualization_msgs',
    'std_msgs': 'std_msgs',
    'geometry_msgs': 'geometry_msgs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'std_srvs': 'std_srvs',
    'builtin_interfaces': 'builtin_interfaces',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
}
OWN = {'tadf_ros', 'msg_adapters', 'bags'}


def _dependencies() -> dict[str, str]:
    root = ElementTree.parse(ROOT / 'package.xml').getroot()
    return {element.text.strip(): element.tag for element in root if element.tag.endswith('depend')}


@pytest.fixture(scope='module')
def rosdep_keys() -> tuple[dict, set[str]]:
    folder = shared_dir() / 'rosdep'
    if not (folder / 'base.yaml').is_file():
        shared_missing(folder)
    keys = {}
    for name in ('base.yaml', 'python.yaml'):
        keys.update(yaml.safe_load((folder / name).read_text()))
    packages = set((folder / 'jazzy_packages.txt').read_text().split())
    return keys, packages


def test_every_dependency_resolves_for_jazzy_on_ubuntu_and_debian(rosdep_keys):
    keys, packages = rosdep_keys
    unresolved = []
    for key in _dependencies():
        if key in packages:
            continue
        entry = keys.get(key)
        if not isinstance(entry, dict) or not ({'ubuntu', 'debian'} & set(entry)):
            unresolved.append(key)
    assert not unresolved, f'no rosdep key for Jazzy: {unresolved}'


def _imported_modules() -> set[str]:
    found = set()
    paths = [*ROOT.joinpath('launch').glob('*.py')]
    for package in OWN:
        paths += ROOT.joinpath(package).rglob('*.py')
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module.split('.')[0])
    return found - OWN - set(sys.stdlib_module_names)


def test_what_the_code_imports_is_declared():
    modules = _imported_modules()
    unknown = modules - set(MODULE_KEYS)
    assert not unknown, f'imported but not mapped to a rosdep key: {sorted(unknown)}'
    declared = set(_dependencies())
    missing = {MODULE_KEYS[module] for module in modules} - declared
    assert not missing, f'imported but not in package.xml: {sorted(missing)}'
