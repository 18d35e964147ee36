"""Rewrite the README's parameter tables from the nodes' declared parameters.

Run after changing a ParameterSpec: .venv/bin/python tools/update_readme_parameters.py
(test/test_docs.py fails while the README and the specs disagree).
"""

from pathlib import Path

from tadf_ros.nodes.deformation_node import PARAMETERS as DEFORMATION
from tadf_ros.nodes.tracker_node import PARAMETERS as TRACKER
from tadf_ros.ros.parameters import markdown_table

README = Path(__file__).resolve().parents[1] / 'README.md'


def main() -> None:
    text = README.read_text()
    start = text.index('## Parameters\n')
    end = text.index('\n## ', start + 1)
    section = ('## Parameters\n\n### tadf-tracker (`params/tracker.yaml`)\n\n'
               f'{markdown_table(TRACKER)}\n\n'
               '### tadf-deformation (`params/deformation.yaml`)\n\n'
               f'{markdown_table(DEFORMATION)}\n')
    README.write_text(text[:start] + section + text[end:])


if __name__ == '__main__':
    main()
