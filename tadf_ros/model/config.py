"""Configuration of the TADF / EndoSurf model: small dataclasses with a YAML form."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from tadf_ros.described import described
from tadf_ros.errors import ConfigError

Device = Literal['auto', 'cpu', 'cuda']


@dataclass
class DeformationConfig:
    use_tracks: bool = described(
        True, 'feed P̂_t to the deformation field (false: the EndoSurf baseline, Ψ_d(x_o, t))'
    )
    width: int = 64
    depth: int = 4
    position_frequencies: int = 6
    time_frequencies: int = 4
    track_frequencies: int = 4
    track_scale_px: float = 20.0  # P̂ is divided by this before encoding
    # Not in the paper: Ψ_d = network + the lateral move back along P̂ at the point's depth,
    # so that the network starts at the tracks and learns the rest (mostly the depth change)
    track_offset: bool = False


@dataclass
class SDFConfig:
    width: int = 64
    depth: int = 4
    position_frequencies: int = 6
    feature_size: int = 32
    init_radius: float = 0.6
    init_variance: float = 0.3


@dataclass
class RadianceConfig:
    width: int = 64
    depth: int = 2
    direction_frequencies: int = 2
    position_encoding: Literal['planes', 'frequency'] = 'planes'  # planes: fast; EndoSurf's
    position_frequencies: int = 10
    plane_resolution: int = 128
    plane_channels: int = 8


@dataclass
class RendererConfig:
    samples_near_surface: int = described(
        16, 'samples per ray in the band around the measured depth (offline 16, live 8)', 1, 256
    )
    samples_uniform: int = described(
        8, 'samples per ray spread between near and far (offline 8, live 4)', 0, 256
    )
    surface_band: float = 0.08  # half width of the depth-guided band, normalised units
    jvp_epsilon: float = 1e-3  # finite-difference step of (I + J) v


@dataclass
class LossConfig:
    color: float = 1.0
    depth: float = 1.0
    sdf_surface: float = 1.0
    eikonal: float = 0.1
    angle: float = 0.02
    # applies to TADF and EndoSurf alike
    track: float = described(
        0.0,
        'weight of the loss that ties the deformation field to back-projected tracked points '
        '(not in the paper; offline 0: off, live 3)',
        0.0,
        1000.0,
    )
    track_pairs_per_batch: int = 512
    # Not in the paper: track pairs without measured depth at the tracked pixel take the
    # model's own depth there, and from iteration track_model_depth_from on those without
    # reference depth take its reference surface (refreshed every track_model_depth_every
    # iterations; both detached), so that Ψ_d follows the tracks in the image where the
    # depth maps have none
    track_model_depth: bool = True
    track_model_depth_from: int = 50
    track_model_depth_every: int = 25


@dataclass
class TrainerConfig:
    rays_per_batch: int = described(1024, 'rays per training iteration', 64, 65536)
    learning_rate: float = 2e-3
    learning_rate_decay_iterations: int = 4000
    train_scale: float = 0.25  # image resolution used for training
    time_scale_s: float = 10.0  # seconds of input per unit of normalised time
    noise_fraction: float = 0.0  # "w/ noise": share of x_o cleared at random
    seed: int = described(0, 'seed of the model and its sampling', 0, 2**31 - 1)
    device: Device = described('auto', 'torch device', choices=('auto', 'cpu', 'cuda'))
    max_frames: int = described(
        200,
        'frames kept for training (reference always kept; older frames replaced at random)',
        2,
        100000,
    )


@dataclass
class TADFConfig:
    deformation: DeformationConfig = field(default_factory=DeformationConfig)
    sdf: SDFConfig = field(default_factory=SDFConfig)
    radiance: RadianceConfig = field(default_factory=RadianceConfig)
    renderer: RendererConfig = field(default_factory=RendererConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TADFConfig:
        return _build(cls, values or {}, 'config')

    def to_yaml(self, path: Path | str) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_yaml(cls, path: Path | str) -> TADFConfig:
        return cls.from_dict(yaml.safe_load(Path(path).read_text()))


def live_config() -> TADFConfig:
    """The model as the deformation node trains it beside the stream (its model.* parameters'
    defaults): half the samples per ray of the offline configuration (8 near the surface, 4
    spread), iterations a CPU can afford beside the nodes, and the track loss on (3.0), so
    that the model starts where the live estimate is."""
    config = TADFConfig()
    config.renderer.samples_near_surface, config.renderer.samples_uniform = 8, 4
    config.loss.track = 3.0
    return config


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(known)
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {sorted(unknown)}')
    kwargs = {}
    for name, value in values.items():
        default = getattr(cls(), name)
        if is_dataclass(default):
            kwargs[name] = _build(type(default), value or {}, f'{where}.{name}')
        else:
            kwargs[name] = _value(value, default, f'{where}.{name}')
    return cls(**kwargs)


def _value(value: Any, default: Any, where: str) -> Any:
    """``value`` as the type of ``default``; a ConfigError where it would change meaning."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'{where} must be true or false, got {value!r}')
        return value
    if isinstance(default, int):
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not float(value).is_integer()
        ):
            raise ConfigError(f'{where} must be an integer, got {value!r}')
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{where} must be a number, got {value!r}')
        return float(value)
    if not isinstance(value, type(default)):
        raise ConfigError(f'{where} must be a {type(default).__name__}, got {value!r}')
    return value


def endosurf_config(config: TADFConfig | None = None) -> TADFConfig:
    """The same configuration without the P̂_t input: the EndoSurf baseline."""
    values = (config or TADFConfig()).to_dict()
    values['deformation']['use_tracks'] = False
    return TADFConfig.from_dict(values)
