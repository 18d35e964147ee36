"""The deformation node's parameters fill the session's configuration once each, and a model
configuration file gives the model.* parameters their defaults (a parameter given wins)."""

from dataclasses import replace

import pytest
import yaml

from tadf_ros.errors import ConfigError
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.model.config import TADFConfig, live_config
from tadf_ros.nodes.deformation_parameters import PARAMETERS, parameter_values, session_config
from tadf_ros.nodes.session_filling import SESSION
from tadf_ros.ros.parameters import ParameterValues


def _defaults() -> ParameterValues:
    return parameter_values({})


def test_the_defaults_are_the_configs_the_model_the_live_preset():
    config = session_config(_defaults())
    assert config.model == live_config() != TADFConfig()
    fit = FitConfig()
    assert (config.fit.node_columns, config.fit.track_px, config.fit.iterations) == (
        fit.node_columns,
        fit.track_px,
        fit.iterations,
    )
    assert config.model.trainer.rays_per_batch == _defaults()['model.rays_per_batch']


def _field(config, target: str):
    for name in target.split('.'):
        config = getattr(config, name)
    return config


def test_each_session_parameter_defaults_to_its_field_and_sets_it():
    filling = [spec for spec in PARAMETERS if spec.fills]
    assert len(filling) > 20
    defaults = session_config(_defaults())
    assert defaults == replace(SESSION, model=defaults.model)
    for spec in filling:
        assert spec.default == _field(SESSION, spec.fills[0]), spec.name
        changed = _other_value(spec)
        config = session_config(parameter_values({spec.name: changed}))
        for target in spec.fills:
            assert _field(config, target) == changed, (spec.name, target)


def _other_value(spec):
    if spec.choices:
        return next(choice for choice in spec.choices if choice != spec.default)
    if isinstance(spec.default, bool):
        return not spec.default
    if spec.name == 'stereo.block_size':
        return spec.default + 2  # odd
    return spec.maximum if spec.maximum != spec.default else spec.minimum


def test_a_model_file_gives_the_defaults_and_a_parameter_given_wins_whatever_its_value(tmp_path):
    path = tmp_path / 'model.yaml'
    path.write_text(
        yaml.safe_dump(
            {'renderer': {'samples_near_surface': 24}, 'trainer': {'rays_per_batch': 256}}
        )
    )
    values = parameter_values({'model.config_file': str(path)})
    assert (values.model.samples_near_surface, values.model.rays_per_batch) == (24, 256)
    with pytest.raises(AttributeError, match='no parameter model.samples_near_surfce'):
        values.model.samples_near_surfce  # noqa: B018 - the lookup is what is tested
    config = session_config(values).model
    assert config.renderer.samples_near_surface == 24 and config.trainer.rays_per_batch == 256
    assert (
        config.loss.track == TADFConfig().loss.track
    )  # the file's (its default), not the preset's
    default = _defaults()['model.rays_per_batch']  # given at the parameter's default: it wins
    config = session_config(
        parameter_values({'model.config_file': str(path), 'model.rays_per_batch': default})
    ).model
    assert config.renderer.samples_near_surface == 24 and config.trainer.rays_per_batch == default
    path.write_text(yaml.safe_dump({'renderer': {'samples_near_surfce': 24}}))
    with pytest.raises(ConfigError, match='samples_near_surfce'):
        parameter_values({'model.config_file': str(path)})
