import pytest

from tadf_ros.errors import ConfigError
from tadf_ros.nodes.launch_parameters import node_parameters


def _file(tmp_path, text: str):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return path


def test_every_key_that_addresses_the_node_applies_the_later_ones_winning(tmp_path):
    path = _file(
        tmp_path,
        '/**:\n  ros__parameters:\n    grid: {rows: 12, margin_px: 4}\n    fit.track_px: 0.7\n'
        '/**/tadf_tracker:\n  ros__parameters:\n    grid.rows: 14\n'
        'tadf_tracker:\n  ros__parameters:\n    grid.cols: 10\n'
        '/other/tadf_tracker:\n  ros__parameters:\n    grid.cols: 99\n'
        'tadf_deformation:\n  ros__parameters:\n    fit.track_px: 0.9\n',
    )
    values = node_parameters(path, 'tadf_tracker', '/endoscope')
    # nested keys flattened; an integer for a float parameter made a float; the deformation
    # node's fit.track_px under /** skipped for the tracker; another namespace's key ignored
    assert values == {'grid.rows': 14, 'grid.margin_px': 4.0, 'grid.cols': 10}
    assert isinstance(values['grid.margin_px'], float)
    assert node_parameters(path, 'tadf_deformation', 'endoscope')['fit.track_px'] == 0.9


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('/**:\n  ros__parameters:\n    grid.rows: sixteen\n', 'grid.rows must be of type int'),
        ('/**:\n  ros__parameters:\n    grid.rows: 100000\n', 'grid.rows must be within'),
        ('/**:\n  ros__parameters:\n    backend: magic\n', 'backend must be one of'),
        ('/**:\n  ros__parameters:\n    grid.rowz: 3\n', 'has no parameter grid.rowz'),
        ('tadf_tracker:\n  ros__parameters:\n    fit.track_px: 1.0\n', 'no parameter fit.track_px'),
        ('tadf_tracker:\n  grid.rows: 3\n', 'holds no ros__parameters'),
        ('- a list\n', 'expected node keys'),
        ('/**: [unclosed\n', 'cannot be read'),
    ],
)
def test_a_file_the_node_would_refuse_is_refused_with_the_file_and_key(tmp_path, text, message):
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as error:
        node_parameters(path, 'tadf_tracker', '/endoscope')
    assert str(path) in str(error.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match='does not exist'):
        node_parameters(tmp_path / 'nowhere.yaml', 'tadf_tracker', '/endoscope')
