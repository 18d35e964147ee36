"""Rewrite docs/interfaces.md's parameter tables and params/*.yaml from the nodes' parameters.

Run after changing a ParameterSpec: .venv/bin/python tools/update_parameter_docs.py
(test/test_docs.py fails while docs/interfaces.md, the params files and the specs disagree).
"""

import json
from pathlib import Path

from tadf_ros.nodes.deformation_node import PARAMETERS as DEFORMATION
from tadf_ros.nodes.tracker_node import PARAMETERS as TRACKER
from tadf_ros.ros.parameters import ParameterSpec, markdown_table

ROOT = Path(__file__).resolve().parents[1]
NODES = (
    ('tadf-tracker', 'tadf_tracker', 'tracker.yaml', TRACKER),
    ('tadf-deformation', 'tadf_deformation', 'deformation.yaml', DEFORMATION),
)


def _yaml_value(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if value else json.dumps(value)
    return repr(value)


def params_file(command: str, node: str, specs: list[ParameterSpec]) -> str:
    lines = [
        f'# Parameters of {command} ({node} node); docs/interfaces.md documents each one.',
        '/**:',
        '  ros__parameters:',
    ]
    lines += [f'    {spec.name}: {_yaml_value(spec.default)}' for spec in specs]
    return '\n'.join(lines) + '\n'


def main() -> None:
    readme = ROOT / 'docs' / 'interfaces.md'
    text = readme.read_text()
    start = text.index('## Parameters\n')
    end = text.index('\n## ', start + 1)
    section = (
        '## Parameters\n\n'
        'A node refuses to start on a value of the wrong type or out of range, naming the '
        'parameter; a parameter it was given and does not declare (a misspelt key in a params '
        'file) is logged as a warning at start and ignored.\n'
    )
    for command, node, name, specs in NODES:
        section += f'\n### {command} (`params/{name}`)\n\n{markdown_table(specs)}\n'
        (ROOT / 'params' / name).write_text(params_file(command, node, specs))
    readme.write_text(text[:start] + section + text[end:])


if __name__ == '__main__':
    main()
