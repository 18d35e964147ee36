"""The architecture as rules: which layer may import which, no cycles, a ROS-free core."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASE = {
    'tadf_ros.errors',
    'tadf_ros.contract',
    'tadf_ros.camera',
    'tadf_ros.torch_device',
    'tadf_ros.resources',
    'tadf_ros.allocator',
    'tadf_ros.described',
}
# layer -> the layers it may import (besides BASE and itself)
ALLOWED = {
    'tadf_ros.geometry': set(),
    'tadf_ros.tracking': {'tadf_ros.geometry'},
    'tadf_ros.model': {'tadf_ros.geometry'},
    'tadf_ros.data': {'tadf_ros.geometry'},
    'tadf_ros.pipeline': {
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
    },
    'tadf_ros.evaluation': {
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
        'tadf_ros.pipeline',
    },
    'msg_adapters': set(),
    'bags': {'msg_adapters', 'tadf_ros.geometry', 'tadf_ros.data', 'tadf_ros.ros.dds'},
    'tadf_ros.ros': {
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
        'tadf_ros.pipeline',
        'msg_adapters',
    },
    'tadf_ros.nodes': {
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
        'tadf_ros.pipeline',
        'tadf_ros.ros',
        'msg_adapters',
    },
    'tadf_ros.reports': {
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
        'tadf_ros.evaluation',
        'msg_adapters',
        'bags',
    },
    'tadf_ros.cli': {
        'tadf_ros.nodes',
        'tadf_ros.geometry',
        'tadf_ros.tracking',
        'tadf_ros.model',
        'tadf_ros.data',
        'tadf_ros.pipeline',
        'tadf_ros.evaluation',
        'tadf_ros.reports',
        'tadf_ros.ros',
        'msg_adapters',
        'bags',
    },
}
ROS_FREE = [
    'tadf_ros.geometry',
    'tadf_ros.tracking',
    'tadf_ros.model',
    'tadf_ros.data',
    'tadf_ros.pipeline',
    'tadf_ros.evaluation',
]


def _modules() -> dict[str, Path]:
    modules = {}
    for package in ('tadf_ros', 'msg_adapters', 'bags'):
        for path in (ROOT / package).rglob('*.py'):
            parts = path.relative_to(ROOT).with_suffix('').parts
            name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
            modules[name] = path
    return modules


def _imports(path: Path) -> set[str]:
    """Project modules imported anywhere in ``path`` (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f'{node.module}.{alias.name}' for alias in node.names)
    return found


def _layer(module: str) -> str | None:
    if module in BASE or module == 'tadf_ros':
        return None
    return max(
        (layer for layer in ALLOWED if module == layer or module.startswith(layer + '.')),
        key=len,
        default=None,
    )


def test_every_module_belongs_to_a_layer():
    loose = [m for m in _modules() if m not in BASE | {'tadf_ros'} and _layer(m) is None]
    assert not loose, f'modules outside every layer: {loose}'


def test_imports_point_down_the_layers():
    modules = _modules()
    wrong = []
    for name, path in modules.items():
        layer = _layer(name)
        if layer is None:
            allowed_prefixes = BASE | {'tadf_ros'}
        else:
            allowed_prefixes = BASE | ALLOWED[layer] | {layer, 'tadf_ros'}
        for imported in _imports(path) & set(modules):
            if imported in allowed_prefixes or any(
                imported.startswith(p + '.') for p in allowed_prefixes - {'tadf_ros'}
            ):
                continue
            wrong.append(f'{name} imports {imported}')
    assert not wrong, '\n'.join(wrong)


def test_no_import_cycles_between_modules():
    modules = _modules()
    graph = {
        name: {
            i for i in _imports(path) if i in modules and i != name and not name.startswith(i + '.')
        }
        for name, path in modules.items()
    }
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> list[str] | None:
        state[node] = 1
        for successor in sorted(graph[node]):
            if (
                state.get(successor) == 1
                and not successor.startswith(node + '.')
                and modules[successor].name != '__init__.py'
            ):
                return [*trail, node, successor]
            if successor not in state:
                cycle = visit(successor, [*trail, node])
                if cycle:
                    return cycle
        state[node] = 2
        return None

    for name in sorted(graph):
        if name not in state:
            cycle = visit(name, [])
            assert cycle is None, ' -> '.join(cycle)


def test_the_core_imports_neither_rclpy_nor_rosbags():
    modules = [
        m for m in _modules() if any(m == layer or m.startswith(layer + '.') for layer in ROS_FREE)
    ]
    code = (
        'import importlib, sys\n'
        f'for name in {modules!r}:\n    importlib.import_module(name)\n'
        'print(sorted({m.split(".")[0] for m in sys.modules} & {"rclpy", "rosbags", '
        '"msg_adapters", "bags"}))'
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]', result.stdout


def test_the_nodes_parameter_tables_import_without_rclpy():
    """tadf-eval takes the deformation node's parameters from the node's own table."""
    code = (
        'import sys, tadf_ros.nodes.deformation_parameters, tadf_ros.cli.eval\n'
        'print("rclpy" in sys.modules)'
    )
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'False'


MAX_MODULE_LINES = 350


def test_no_module_is_longer_than_a_reader_can_hold():
    """A module over MAX_MODULE_LINES lines does more than one job."""
    long = {
        str(path.relative_to(ROOT)): lines
        for folder in ('tadf_ros', 'msg_adapters', 'bags')
        for path in (ROOT / folder).rglob('*.py')
        if (lines := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f'modules over {MAX_MODULE_LINES} lines: {long}'
