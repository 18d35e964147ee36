"""A user's parameters file as the launch file passes it to each node: read, merged for the
node and checked against the node's declared parameters before any process starts, so that a
wrong key, type or value stops the launch with the file and the key named (rcl would drop a
value whose type differs from the installed defaults', or apply none of a plain node key)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from tadf_ros.errors import ConfigError
from tadf_ros.nodes.deformation_parameters import PARAMETERS as DEFORMATION
from tadf_ros.nodes.tracker_node import PARAMETERS as TRACKER
from tadf_ros.ros.parameters import ParameterSpec

NODE_PARAMETERS: dict[str, list[ParameterSpec]] = {
    'tadf_tracker': TRACKER,
    'tadf_deformation': DEFORMATION,
}
# parameters every node has besides its declared ones
ROS_PARAMETERS = ('use_sim_time',)


def _flattened(values: dict, prefix: str = '') -> dict[str, Any]:
    flat = {}
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flattened(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def _sections(node: str, namespace: str) -> list[str]:
    """The keys of a parameters file that address ``node`` in ``namespace``, in the order they
    apply (a later one wins): every node, the node in any namespace, the node in this one."""
    namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return ['/**', '**', f'/**/{node}', node, f'/{node}', f'{namespace}/{node}']


def node_parameters(path: Path, node: str, namespace: str) -> dict[str, Any]:
    """The values ``path`` gives ``node`` in ``namespace`` (a plain node key too), each
    checked as the node checks it; ConfigError naming the file for a file that cannot be
    read, a section without ``ros__parameters``, an unknown key or a value the node refuses."""
    try:
        content = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f'params_file {path} does not exist') from None
    except (OSError, yaml.YAMLError) as error:
        raise ConfigError(f'params_file {path} cannot be read: {error}') from None
    if not isinstance(content, dict):
        raise ConfigError(f'params_file {path}: expected node keys with ros__parameters')
    specs = {spec.name: spec for spec in NODE_PARAMETERS[node]}
    merged: dict[str, Any] = {}
    for key in dict.fromkeys(_sections(node, namespace)):
        if key not in content:
            continue
        section = content[key]
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise ConfigError(f'params_file {path}: {key} holds no ros__parameters mapping')
        for name, value in _flattened(section['ros__parameters']).items():
            if name in ROS_PARAMETERS or name.startswith('qos_overrides.'):
                merged[name] = value
                continue
            if name not in specs:
                if key.endswith(node) or not any(
                    name == spec.name for other in NODE_PARAMETERS.values() for spec in other
                ):
                    raise ConfigError(f'params_file {path}: {key}: {node} has no parameter {name}')
                continue  # under a key for every node: the other node's parameter
            try:
                merged[name] = specs[name].check(value)
            except ConfigError as error:
                raise ConfigError(f'params_file {path}: {key}: {error}') from None
    return merged
