"""Both tadf_ros nodes with the installed parameter files (ROS installations), optionally RViz2.

ros2 launch tadf_ros tadf.launch.py [namespace:=/endoscope] [params_file:=FILE]
    [use_sim_time:=false] [rviz:=false] [autostart:=true] [log_level:=info] [respawn:=false]
    [dds_profile:=project|default|FILE] [left_image:=/ecm/left/image_rect_color] ...

Each input topic can be remapped from an argument (its image_transport topics follow).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

NODES = (
    ('tadf-tracker', 'tadf_tracker', 'tracker.yaml'),
    ('tadf-deformation', 'tadf_deformation', 'deformation.yaml'),
)
# launch argument -> the input topic it remaps (the contract's names)
INPUTS = {
    'left_image': 'left/image_rect',
    'left_camera_info': 'left/camera_info',
    'right_image': 'right/image_rect',
    'right_camera_info': 'right/camera_info',
    'depth_image': 'depth/image',
    'mask_image': 'mask/image',
    'camera_pose': 'camera/pose',
}
TRANSPORT_SUFFIXES = ('', '/compressed', '/compressedDepth')


def _true(value: str) -> bool:
    return value.strip().lower() in ('true', '1', 'yes')


def _nodes(context):
    share = get_package_share_directory('tadf_ros')
    namespace = LaunchConfiguration('namespace').perform(context)
    extra = LaunchConfiguration('params_file').perform(context)
    sim_time = _true(LaunchConfiguration('use_sim_time').perform(context))
    autostart = _true(LaunchConfiguration('autostart').perform(context))
    remappings = []
    for argument, topic in INPUTS.items():
        target = LaunchConfiguration(argument).perform(context)
        if target:
            remappings += [(topic + suffix, target + suffix) for suffix in TRANSPORT_SUFFIXES]
    profile = LaunchConfiguration('dds_profile').perform(context)
    environment = (
        {'TADF_DDS_PROFILE': '0'}
        if profile == 'default'
        else {}
        if profile == 'project'
        else {'FASTDDS_DEFAULT_PROFILES_FILE': profile}
    )
    actions = [
        Node(
            package='tadf_ros',
            executable=executable,
            name=name,
            namespace=namespace,
            parameters=[
                os.path.join(share, 'params', defaults),
                {'use_sim_time': sim_time, 'lifecycle.autostart': autostart},
                *([extra] if extra else []),
            ],
            remappings=remappings,
            additional_env=environment,
            respawn=_true(LaunchConfiguration('respawn').perform(context)),
            ros_arguments=['--log-level', LaunchConfiguration('log_level').perform(context)],
            output='screen',
        )
        for executable, name, defaults in NODES
    ]
    # one node ending with an error ends the pair (a tracker without its deformation node, or
    # the reverse, is no use to anyone)
    actions += [
        RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_stop_on_error))
        for node in list(actions)
    ]
    if _true(LaunchConfiguration('rviz').perform(context)):
        actions.append(
            Node(
                package='rviz2',
                executable='rviz2',
                name='rviz2',
                namespace=namespace,
                arguments=['-d', os.path.join(share, 'rviz', 'tadf.rviz')],
                parameters=[{'use_sim_time': sim_time}],
                output='screen',
            )
        )
    return actions


def _stop_on_error(event, context):
    if event.returncode not in (0, None):
        return [Shutdown(reason=f'{event.action.name} exited with status {event.returncode}')]
    return []


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'namespace',
                default_value='/endoscope',
                description='namespace of the input and output topics (the RViz '
                'configuration shows /endoscope)',
            ),
            DeclareLaunchArgument(
                'params_file',
                default_value='',
                description='a parameters YAML applied to both nodes after the '
                'installed defaults (keys under /** or the node names)',
            ),
            DeclareLaunchArgument(
                'use_sim_time',
                default_value='false',
                description='use /clock (tadf-play --clock) instead of wall time',
            ),
            DeclareLaunchArgument(
                'autostart',
                default_value='true',
                description='the nodes configure and activate themselves (false: '
                'they wait unconfigured for a lifecycle manager)',
            ),
            DeclareLaunchArgument(
                'rviz',
                default_value='false',
                description='also start RViz2 with the installed rviz/tadf.rviz',
            ),
            DeclareLaunchArgument(
                'log_level',
                default_value='info',
                description='log level of both nodes (debug, info, warn, error)',
            ),
            DeclareLaunchArgument(
                'respawn', default_value='false', description='start a node again when it exits'
            ),
            DeclareLaunchArgument(
                'dds_profile',
                default_value='project',
                description="the Fast DDS profile: project (the package's, large "
                "shared-memory segments), default (the middleware's) or a file",
            ),
            *[
                DeclareLaunchArgument(
                    argument,
                    default_value='',
                    description=f'the topic to read as {topic} (empty: {topic} in the namespace)',
                )
                for argument, topic in INPUTS.items()
            ],
            OpaqueFunction(function=_nodes),
        ]
    )
