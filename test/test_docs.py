"""docs/interfaces.md and the params files document every declared parameter with its default,
and the interfaces page names every topic and point field of tadf_ros/contract.py."""

from pathlib import Path

import pytest
import yaml

from tadf_ros.nodes.deformation_node import PARAMETERS as DEFORMATION
from tadf_ros.nodes.tracker_node import PARAMETERS as TRACKER
from tadf_ros.ros.parameters import markdown_table

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    'specs, params_file', [(TRACKER, 'tracker.yaml'), (DEFORMATION, 'deformation.yaml')]
)
def test_parameters_are_documented_and_in_the_params_file(specs, params_file):
    assert markdown_table(specs) in (ROOT / 'docs' / 'interfaces.md').read_text()
    values = yaml.safe_load((ROOT / 'params' / params_file).read_text())['/**']['ros__parameters']
    assert values == {spec.name: spec.default for spec in specs}


def test_visualiser_configs_show_the_contract_topics():
    import json

    from tadf_ros import contract

    rviz = yaml.safe_load((ROOT / 'rviz' / 'tadf.rviz').read_text())['Visualization Manager']
    shown = {display['Topic']['Value'] for display in rviz['Displays']}
    # relative: RViz2 started in the nodes' namespace shows that endoscope's topics
    assert shown == {
        contract.LEFT_IMAGE,
        contract.TRACKING_HEATMAP,
        contract.DEFORMATION_POINTS,
        contract.DEFORMATION_MESH,
        contract.DEFORMATION_TARGETS,
    }
    expected = {contract.in_namespace(contract.DEFAULT_NAMESPACE, topic) for topic in shown}
    assert rviz['Global Options']['Fixed Frame'] == contract.LEFT_FRAME_ID
    publish_point = [tool for tool in rviz['Tools'] if tool['Class'].endswith('PublishPoint')]
    assert publish_point[0]['Topic']['Value'] == contract.DEFORMATION_TARGETS_ADD
    layout = json.loads((ROOT / 'foxglove' / 'tadf.json').read_text())
    panels = set(layout['configById'])
    text = json.dumps(layout['layout'])
    assert all(panel in text for panel in panels)
    assert set(layout['configById']['3D!tadf']['topics']) == expected - {
        contract.in_namespace(contract.DEFAULT_NAMESPACE, t)
        for t in (contract.LEFT_IMAGE, contract.TRACKING_HEATMAP)
    }


def test_visualisers_show_tissue_at_endoscope_distances_and_publish_targets():
    import json

    layout = json.loads((ROOT / 'foxglove' / 'tadf.json').read_text())['configById']
    camera = layout['3D!tadf']['cameraState']
    # Foxglove's default near plane is 0.5 m: tissue 5-20 cm away would be clipped
    assert 0 < camera['near'] <= 0.01 and camera['far'] >= 1.0
    assert layout['3D!tadf']['publish'] == {
        'type': 'point',
        'pointTopic': '/endoscope/deformation/targets/add',
    }
    assert all('title' not in config for config in layout.values())
    from tadf_ros import contract

    rviz = yaml.safe_load((ROOT / 'rviz' / 'tadf.rviz').read_text())['Visualization Manager']
    classes = {display['Topic']['Value']: display['Class'] for display in rviz['Displays']}
    assert classes[contract.DEFORMATION_TARGETS] == 'rviz_default_plugins/MarkerArray'


def test_the_diagnostics_analyzers_group_both_nodes_status():
    from tadf_ros.nodes.deformation_node import DeformationNode
    from tadf_ros.nodes.tracker_node import TrackerNode

    analyzers = yaml.safe_load((ROOT / 'params' / 'diagnostics_analyzers.yaml').read_text())[
        'analyzers'
    ]['ros__parameters']
    contains = {
        name: group['contains'] for name, group in analyzers.items() if isinstance(group, dict)
    }
    assert contains == {
        'tadf_tracker': [f'tadf_tracker: {TrackerNode.JOB}'],
        'tadf_deformation': [f'tadf_deformation: {DeformationNode.JOB}'],
    }


def test_the_interfaces_page_names_every_topic_and_field_of_the_contract():
    from tadf_ros import contract

    text = (ROOT / 'docs' / 'interfaces.md').read_text()
    topics = [
        value
        for name, value in vars(contract).items()
        if name.isupper()
        and isinstance(value, str)
        and '/' in value
        and not value.startswith(('sensor_msgs', 'geometry_msgs', 'std_msgs'))
    ]
    assert len(topics) >= 15
    missing = [
        topic for topic in topics if f'`{topic.lstrip("/")}' not in text and f'`{topic}' not in text
    ]
    assert not missing, missing
    assert ' '.join(contract.POINT_FIELDS) in text
    assert ' '.join(contract.KEYPOINT_FIELDS) in text
    assert len((ROOT / 'README.md').read_text().splitlines()) <= 250


def test_the_interfaces_page_explains_every_diagnostic_value_of_the_session():
    from tadf_ros.pipeline.session import SessionStatistics

    text = (ROOT / 'docs' / 'interfaces.md').read_text()
    keys = SessionStatistics().diagnostic_values()
    missing = [key for key in keys if f'`{key}`' not in text]
    assert len(keys) >= 10 and not missing, missing


@pytest.mark.parametrize(
    'module', ['bag_from_endonerf', 'bringup', 'demo', 'eval', 'phantom', 'play', 'record']
)
def test_the_interfaces_page_names_every_option_of_every_command(module):
    import importlib

    parser = importlib.import_module(f'tadf_ros.cli.{module}').build_parser()
    text = (ROOT / 'docs' / 'interfaces.md').read_text()
    options = {
        option
        for action in parser._actions
        for option in action.option_strings
        if option.startswith('--') and option != '--help'
    }
    missing = sorted(option for option in options if option not in text)
    assert not missing, f'{parser.prog}: {missing}'
