"""The README and the params files document every declared parameter with its default."""

from pathlib import Path

import pytest
import yaml

from tadf_ros.nodes.deformation_node import PARAMETERS as DEFORMATION
from tadf_ros.nodes.tracker_node import PARAMETERS as TRACKER
from tadf_ros.ros.parameters import markdown_table

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('specs, params_file', [(TRACKER, 'tracker.yaml'),
                                                 (DEFORMATION, 'deformation.yaml')])
def test_parameters_are_documented_and_in_the_params_file(specs, params_file):
    assert markdown_table(specs) in (ROOT / 'README.md').read_text()
    values = yaml.safe_load((ROOT / 'params' / params_file).read_text())['/**'][
        'ros__parameters']
    assert values == {spec.name: spec.default for spec in specs}
