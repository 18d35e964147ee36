"""The deformation node's parameters fill the session's configuration once each, and a model
configuration file is merged, not overwritten."""

from dataclasses import replace

import pytest
import yaml

from tadf_ros.errors import ConfigError
from tadf_ros.geometry.frame_fit import FitConfig
from tadf_ros.nodes.deformation_parameters import PARAMETERS, session_config
from tadf_ros.nodes.model_parameters import MODEL_FIELDS, model_config
from tadf_ros.nodes.session_filling import SESSION


def _defaults() -> dict:
    return {spec.name: spec.default for spec in PARAMETERS}


def test_every_model_parameter_sets_the_model_and_the_fit_defaults_are_the_configs():
    assert set(MODEL_FIELDS) <= set(_defaults())
    config = session_config(_defaults())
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
        config = session_config({**_defaults(), spec.name: changed})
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


def test_a_model_file_keeps_its_values_unless_a_parameter_says_otherwise(tmp_path):
    path = tmp_path / 'model.yaml'
    path.write_text(
        yaml.safe_dump(
            {'renderer': {'samples_near_surface': 24}, 'trainer': {'rays_per_batch': 256}}
        )
    )
    values = {**_defaults(), 'model.config_file': str(path)}
    config = model_config(values)
    assert config.renderer.samples_near_surface == 24 and config.trainer.rays_per_batch == 256
    config = model_config({**values, 'model.rays_per_batch': 2048})
    assert config.renderer.samples_near_surface == 24 and config.trainer.rays_per_batch == 2048
    path.write_text(yaml.safe_dump({'renderer': {'samples_near_surfce': 24}}))
    with pytest.raises(ConfigError, match='samples_near_surfce'):
        model_config(values)
