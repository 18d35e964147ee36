"""Both tadf_ros nodes in /endoscope with the installed parameter files (ROS installations)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description():
    params = os.path.join(get_package_share_directory('tadf_ros'), 'params')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='/endoscope',
                              description='namespace of the input and output topics'),
        Node(package='tadf_ros', executable='tadf-tracker', name='tadf_tracker',
             namespace=namespace, parameters=[os.path.join(params, 'tracker.yaml')],
             output='screen'),
        Node(package='tadf_ros', executable='tadf-deformation', name='tadf_deformation',
             namespace=namespace, parameters=[os.path.join(params, 'deformation.yaml')],
             output='screen'),
    ])
