from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'tadf_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['tadf_ros', 'tadf_ros.*', 'msg_adapters', 'msg_adapters.*',
                                    'bags', 'bags.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
        (f'share/{PACKAGE}/params', glob('params/*.yaml')),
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
        'console_scripts': [
            'tadf-tracker = tadf_ros.nodes.tracker_node:main',
            'tadf-deformation = tadf_ros.nodes.deformation_node:main',
            'tadf-bringup = tadf_ros.cli.bringup:main',
            'tadf-phantom = tadf_ros.cli.phantom:main',
            'tadf-eval = tadf_ros.cli.eval:main',
            'tadf-demo = tadf_ros.cli.demo:main',
            'tadf-bag-from-endonerf = tadf_ros.cli.bag_from_endonerf:main',
            'tadf-play = tadf_ros.cli.play:main',
            'tadf-record = tadf_ros.cli.record:main',
        ],
    },
)
