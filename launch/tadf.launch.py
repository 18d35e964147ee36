"""Both tadf_ros nodes with the installed parameter files (ROS installations), optionally RViz2.

ros2 launch tadf_ros tadf.launch.py [namespace:=/endoscope] [params_file:=FILE]
    [use_sim_time:=false] [rviz:=false] [autostart:=true] [log_level:=info] [respawn:=false]
    [dds_profile:=project|default|FILE] [left_image:=/ecm/left/image_rect_color] ...

Each input topic can be remapped from an argument (its image_transport topics follow).
"""

import os
from pathlib import Path

from ament_index_python.packages import (
    PackageNotFoundError,
    get_package_prefix,
    get_package_share_directory,
)
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.logging import get_logger
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from tadf_ros.nodes.launch_parameters import node_parameters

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
# with respawn:=true, the wait before a node that exited starts again: its orphaned trainer
# process ends first (it sees its parent gone within a second or a training step), and a node
# that fails as it starts is not restarted in a tight loop
RESPAWN_DELAY_S = 3.0


def _true(value: str) -> bool:
    return value.strip().lower() in ('true', '1', 'yes')


def _executable(name: str) -> dict:
    """Where the node's executable is: lib/tadf_ros/ of the package's prefix (colcon, a
    ROS install), else bin/ (pip install into a venv)."""
    prefix = get_package_prefix('tadf_ros')
    if os.access(os.path.join(prefix, 'lib', 'tadf_ros', name), os.X_OK):
        return {'package': 'tadf_ros', 'executable': name}
    in_bin = os.path.join(prefix, 'bin', name)
    if os.access(in_bin, os.X_OK):
        return {'executable': in_bin}
    raise RuntimeError(
        f'{name} is neither in {prefix}/lib/tadf_ros (colcon build) nor in {prefix}/bin '
        '(pip install .): install the package as the README says'
    )


def _log_levels(namespace: str, name: str, level: str) -> list[str]:
    """--log-level arguments: the node's own logger at ``level``; rcl and the middleware at
    it too, but never below info (their debug is thousands of wait-set lines a minute)."""
    logger = '.'.join([*filter(None, namespace.strip('/').split('/')), name])
    overall = 'info' if level.lower() == 'debug' else level
    return ['--log-level', overall, '--log-level', f'{logger}:={level}']


def _rviz_available() -> bool:
    try:
        get_package_prefix('rviz2')
    except PackageNotFoundError:
        return False
    return True


def _nodes(context):
    share = get_package_share_directory('tadf_ros')
    namespace = LaunchConfiguration('namespace').perform(context)
    extra = LaunchConfiguration('params_file').perform(context)
    rviz = _true(LaunchConfiguration('rviz').perform(context))
    if rviz and not _rviz_available():
        # checked before anything starts: no node outlives a launch that fails on RViz
        get_logger('tadf.launch').warning('rviz:=true, but rviz2 is not installed: left out')
        rviz = False
    # what the command line gives wins over the params file; what it leaves out, the file sets
    explicit = {
        parameter: _true(value)
        for parameter, value in (
            ('use_sim_time', LaunchConfiguration('use_sim_time').perform(context)),
            ('lifecycle.autostart', LaunchConfiguration('autostart').perform(context)),
        )
        if value
    }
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
    respawn = _true(LaunchConfiguration('respawn').perform(context))
    log_level = LaunchConfiguration('log_level').perform(context)
    actions = [
        Node(
            **_executable(executable),
            name=name,
            namespace=namespace,
            parameters=[
                os.path.join(share, 'params', defaults),
                *([node_parameters(Path(extra), name, namespace)] if extra else []),
                explicit,
            ],
            remappings=remappings,
            additional_env=environment,
            respawn=respawn,
            respawn_delay=RESPAWN_DELAY_S,
            ros_arguments=_log_levels(namespace, name, log_level),
            output='screen',
        )
        for executable, name, defaults in NODES
    ]
    if not respawn:
        # one node ending with an error ends the pair (a tracker without its deformation node,
        # or the reverse, is no use to anyone), and the launch with a non-zero status
        actions += [
            RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_stop_on_error))
            for node in list(actions)
        ]
    if rviz:
        actions.append(
            Node(
                package='rviz2',
                executable='rviz2',
                name='rviz2',
                namespace=namespace,
                arguments=['-d', os.path.join(share, 'rviz', 'tadf.rviz')],
                parameters=[{'use_sim_time': explicit.get('use_sim_time', False)}],
                output='screen',
            )
        )
    return actions


class NodeExitError(RuntimeError):
    """A node exited with an error: raised in the launch, which then shuts down and exits 1."""


def _stop_on_error(event, context):
    if event.returncode not in (0, None) and not context.is_shutdown:
        raise NodeExitError(f'{event.action.name} exited with status {event.returncode}')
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
                description='a parameters YAML applied to both nodes after the installed '
                'defaults (keys /**, /**/NODE, NAMESPACE/NODE or NODE), checked against '
                'the nodes before they start',
            ),
            DeclareLaunchArgument(
                'use_sim_time',
                default_value='',
                description='use /clock (tadf-play --clock) instead of wall time (empty: '
                'the params file decides, else false); wins over the params file',
            ),
            DeclareLaunchArgument(
                'autostart',
                default_value='',
                description='the nodes configure and activate themselves (false: they '
                'wait unconfigured for a lifecycle manager; empty: the params file decides, '
                'else true); wins over the params file',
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
                'respawn',
                default_value='false',
                description='start a node again 3 s after it exits (else a node that exits '
                'with an error ends the launch, with status 1)',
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
