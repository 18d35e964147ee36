from glob import glob
from pathlib import Path
from runpy import run_path

from setuptools import find_packages, setup

PACKAGE = 'tadf_ros'
# one table of console scripts, read without importing the package (its dependencies)
CONSOLE_SCRIPTS = run_path(
    str(Path(__file__).resolve().parent / 'tadf_ros' / 'cli' / 'commands.py')
)['CONSOLE_SCRIPTS']

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(
        include=['tadf_ros', 'tadf_ros.*', 'msg_adapters', 'msg_adapters.*', 'bags', 'bags.*']
    ),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
        (f'share/{PACKAGE}/params', glob('params/*.yaml')),
        (f'share/{PACKAGE}/rviz', glob('rviz/*.rviz')),
        (f'share/{PACKAGE}/foxglove', glob('foxglove/*.json')),
    ],
    package_data={'tadf_ros.ros': ['fastdds_profile.xml']},
    python_requires='>=3.10',
    install_requires=[
        'numpy>=1.24',
        'opencv-python-headless>=4.8',
        'scipy>=1.10',
        'rosbags>=0.11.9',
        'mcap>=1.1',
        'pyyaml>=6.0',
        'matplotlib>=3.7',
        'trimesh>=4.0',
        'scikit-image>=0.21',
        'torch>=2.1',
    ],
    zip_safe=True,
    maintainer='tadf_ros developers',
    maintainer_email='tadf-ros@example.org',
    description='Tracking-Aware Deformation Field: live 3D soft-tissue deformation as ROS 2 nodes',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [f'{name} = {module}:main' for name, module in CONSOLE_SCRIPTS.items()],
    },
)
