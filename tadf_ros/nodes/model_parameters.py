"""The deformation node's model.* parameters, and the model configuration they make."""

from __future__ import annotations

from typing import Any

from tadf_ros.model.config import TADFConfig
from tadf_ros.nodes.session_filling import filling
from tadf_ros.ros.parameters import ParameterSpec

MODEL_PARAMETERS = [
    filling(
        'model.enabled', 'model_enabled', 'train the TADF model (false: the live estimate only)'
    ),
    ParameterSpec(
        'model.use_tracks', True, 'feed P̂_t to the deformation field (false: the EndoSurf baseline)'
    ),
    ParameterSpec('model.device', 'auto', 'torch device', choices=('auto', 'cpu', 'cuda')),
    ParameterSpec(
        'model.config_file',
        '',
        'model configuration YAML, merged: model.* parameters left at their defaults keep '
        'its values (empty: defaults)',
    ),
    ParameterSpec(
        'model.track_loss_weight',
        3.0,
        'weight of the loss that ties the '
        'deformation field to back-projected tracked points (not in the paper; 0: '
        'off)',
        0.0,
        1000.0,
    ),
    ParameterSpec(
        'model.samples_near_surface',
        8,
        'samples per ray in the band around the measured depth (the offline configuration has 16)',
        1,
        256,
    ),
    ParameterSpec(
        'model.samples_uniform',
        4,
        'samples per ray spread between near and far (the offline configuration has 8)',
        0,
        256,
    ),
    ParameterSpec('model.width', 64, 'width of the field MLPs', 8, 1024),
    ParameterSpec('model.rays_per_batch', 1024, 'rays per training iteration', 64, 65536),
    filling(
        'model.frame_rate_hz',
        'schedule.frame_rate_hz',
        'largest rate, by their stamps, of the frames offered to training (Hz; 0: every '
        'frame): reducing one costs the live worker 5-8 ms at 640 x 512',
        0.0,
        1000.0,
    ),
    filling(
        'model.iterations_per_frame',
        'schedule.iterations_per_frame',
        'training iterations allowed per received frame (0: train continuously)',
        0,
        100000,
    ),
    ParameterSpec(
        'model.buffer_frames',
        200,
        'frames kept for training (reference always kept; older frames replaced at random)',
        2,
        100000,
    ),
    filling(
        'model.takeover_iterations',
        'schedule.takeover_iterations',
        'iterations after which the model may replace the live estimate',
        1,
        10000000,
    ),
    filling(
        'model.takeover_agreement_m',
        'takeover_agreement_m',
        'the model takes over only while its '
        'median difference from the live estimate is below this (m; it hands back '
        'above twice this)',
        0.0,
        1.0,
        read_only=False,
    ),
    filling(
        'model.takeover_image_agreement_px',
        'takeover_image_agreement_px',
        'and only while its points lie '
        'within this of the tracked pixels, median over the window and in the frame '
        '(px; 0: not checked; it hands back above 1.5 x this)',
        0.0,
        1000.0,
        read_only=False,
    ),
    filling(
        'model.takeover_window_frames',
        'takeover_window_frames',
        'frames over which the image distance of model.takeover_image_agreement_px is taken',
        1,
        10000,
    ),
    filling(
        'model.fill_without_depth',
        'fill_without_depth',
        'reference points without measured depth are placed where their pixel ray meets '
        "the model's surface (not those on an excluded pixel of the reference frame): with "
        'the fit once that surface agrees with the measured reference depth (else they stay '
        "on the fit's own surface through it), with direct once the model is in use (else "
        'they are not estimated)',
    ),
    filling(
        'model.training_process',
        'training_process',
        'train in a child process of its own, one for '
        "the node's life (false: a thread of the node, which shares the interpreter "
        'lock with its work)',
    ),
    filling(
        'model.torch_threads',
        'schedule.torch_threads',
        'CPU threads for training (0: torch default)',
        0,
        256,
    ),
    filling(
        'model.training_nice',
        'schedule.nice',
        'niceness of the training thread or process '
        '(0..19), so that inputs and outputs go first on a busy CPU',
        0,
        19,
    ),
    filling(
        'model.training_idle_policy',
        'schedule.idle_policy',
        "run the trainer process under Linux's "
        'SCHED_IDLE policy: it trains only on CPU time the nodes leave (false: by its '
        'niceness alone)',
    ),
    ParameterSpec('model.seed', 0, 'seed of the model and its sampling', 0, 2**31 - 1),
]


def _set_model_width(config: TADFConfig, width: int) -> None:
    for field_config in (config.deformation, config.sdf, config.radiance):
        field_config.width = width


# model.* parameter -> how it sets the model configuration
MODEL_FIELDS: dict[str, Any] = {
    'model.use_tracks': lambda c, v: setattr(c.deformation, 'use_tracks', bool(v)),
    'model.track_loss_weight': lambda c, v: setattr(c.loss, 'track', float(v)),
    'model.samples_near_surface': lambda c, v: setattr(c.renderer, 'samples_near_surface', int(v)),
    'model.samples_uniform': lambda c, v: setattr(c.renderer, 'samples_uniform', int(v)),
    'model.width': lambda c, v: _set_model_width(c, int(v)),
    'model.device': lambda c, v: setattr(c.trainer, 'device', v),
    'model.rays_per_batch': lambda c, v: setattr(c.trainer, 'rays_per_batch', int(v)),
    'model.buffer_frames': lambda c, v: setattr(c.trainer, 'max_frames', int(v)),
    'model.seed': lambda c, v: setattr(c.trainer, 'seed', int(v)),
}


def model_config(values: dict[str, Any]) -> TADFConfig:
    """The node's model configuration: without ``model.config_file`` the defaults with every
    model.* parameter; with one, that file (unknown keys fail) with the model.* parameters set
    to something else than their defaults (a parameter left at its default keeps the file's
    value)."""
    path = values['model.config_file']
    config = TADFConfig.from_yaml(path) if path else TADFConfig()
    defaults = {spec.name: spec.default for spec in MODEL_PARAMETERS}
    for name, apply in MODEL_FIELDS.items():
        if not path or values[name] != defaults[name]:
            apply(config, values[name])
    return config
