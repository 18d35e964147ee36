"""The deformation node's model.* parameters: each fills a field of the session's model
configuration (the live preset, or ``model.config_file``'s)."""

from __future__ import annotations

from dataclasses import replace

from tadf_ros.model.config import TADFConfig, live_config
from tadf_ros.nodes.session_filling import field_at, filling
from tadf_ros.ros.parameters import ParameterSpec

MODEL_CONFIG_FILE = ParameterSpec(
    'model.config_file',
    '',
    "model configuration YAML: its values are the model.* parameters' defaults, so a parameter "
    'given wins over it (empty: the live preset)',
)

MODEL_PARAMETERS = [
    filling('model.enabled', 'model_enabled'),
    MODEL_CONFIG_FILE,
    filling('model.use_tracks', 'model.deformation.use_tracks'),
    filling('model.device', 'model.trainer.device'),
    filling('model.track_loss_weight', 'model.loss.track'),
    filling('model.samples_near_surface', 'model.renderer.samples_near_surface'),
    filling('model.samples_uniform', 'model.renderer.samples_uniform'),
    filling(
        'model.width',
        ('model.deformation.width', 'model.sdf.width', 'model.radiance.width'),
        'width of the field MLPs',
        8,
        1024,
    ),
    filling('model.rays_per_batch', 'model.trainer.rays_per_batch'),
    filling('model.frame_rate_hz', 'schedule.frame_rate_hz'),
    filling('model.iterations_per_frame', 'schedule.iterations_per_frame'),
    filling('model.buffer_frames', 'model.trainer.max_frames'),
    filling('model.takeover_iterations', 'schedule.takeover_iterations'),
    filling('model.takeover_agreement_m', 'takeover_agreement_m', read_only=False),
    filling('model.takeover_image_agreement_px', 'takeover_image_agreement_px', read_only=False),
    filling('model.takeover_window_frames', 'takeover_window_frames'),
    filling('model.fill_without_depth', 'fill_without_depth'),
    filling('model.training_process', 'training_process'),
    filling('model.torch_threads', 'schedule.torch_threads'),
    filling('model.training_nice', 'schedule.nice'),
    filling('model.training_idle_policy', 'schedule.idle_policy'),
    filling('model.seed', 'model.trainer.seed'),
]


def with_model_file(specs: list[ParameterSpec], path: str) -> list[ParameterSpec]:
    """``specs`` with the model.* parameters' defaults taken from the model configuration file
    ``path`` (none: as they are), so that a parameter given wins over the file whatever its
    value; ConfigError for a file that cannot be read or has unknown keys."""
    if not path:
        return specs
    config = TADFConfig.from_yaml(path)
    return [
        replace(spec, default=type(spec.default)(field_at(config, spec.fills[0][len('model.') :])))
        if spec.fills and spec.fills[0].startswith('model.')
        else spec
        for spec in specs
    ]


def model_file_config(path: str) -> TADFConfig:
    """The model configuration the model.* parameters start from: the file, or the live
    preset."""
    return TADFConfig.from_yaml(path) if path else live_config()
