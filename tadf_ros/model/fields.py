"""The three neural fields of the model: deformation Ψ_d, SDF with features, and radiance."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from tadf_ros.errors import ConfigError
from tadf_ros.model.config import DeformationConfig, RadianceConfig, SDFConfig


class FrequencyEncoding(nn.Module):
    scales: torch.Tensor  # a buffer
    """[x, sin(2^k π x), cos(2^k π x)] for k < frequencies (EndoSurf/NeRF positional encoding)."""

    def __init__(self, in_features: int, frequencies: int) -> None:
        super().__init__()
        self.register_buffer(
            'scales', (2.0 ** torch.arange(frequencies)) * math.pi, persistent=False
        )
        self.out_features = in_features * (1 + 2 * frequencies)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scaled = x[..., None] * self.scales
        return torch.cat([x, torch.sin(scaled).flatten(-2), torch.cos(scaled).flatten(-2)], -1)


class TriPlaneEncoding(nn.Module):
    """Learned feature planes (xy, xz, yz) sampled bilinearly at x in [-1, 1]^3 (K-planes
    style): a fast alternative to the frequency encoding for appearance."""

    def __init__(self, resolution: int, channels: int) -> None:
        super().__init__()
        self.planes = nn.Parameter(0.1 * torch.randn(3, channels, resolution, resolution))
        self.out_features = 3 * channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.reshape(-1, 3).clamp(-1, 1)
        pairs = torch.stack([flat[:, [0, 1]], flat[:, [0, 2]], flat[:, [1, 2]]])  # (3, P, 2)
        sampled = F.grid_sample(
            self.planes, pairs[:, :, None], mode='bilinear', align_corners=True
        )  # (3, C, P, 1)
        features = sampled[..., 0].permute(2, 0, 1).reshape(flat.shape[0], -1)
        return features.reshape(*x.shape[:-1], -1)


def mlp(in_features: int, width: int, depth: int, out_features: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    features = in_features
    for _ in range(depth):
        layers += [nn.Linear(features, width), nn.Softplus(beta=100)]
        features = width
    layers.append(nn.Linear(features, out_features))
    return nn.Sequential(*layers)


class DeformationField(nn.Module):
    """Ψ_d(x_o, P̂_t(x_o), t) -> Δx, so that x_c = x_o + Δx (or Ψ_d(x_o, t) without tracks)."""

    def __init__(self, config: DeformationConfig) -> None:
        super().__init__()
        self.config = config
        self.position = FrequencyEncoding(3, config.position_frequencies)
        self.time = FrequencyEncoding(1, config.time_frequencies)
        features = self.position.out_features + self.time.out_features
        if config.use_tracks:
            self.tracks = FrequencyEncoding(2, config.track_frequencies)
            features += self.tracks.out_features
        self.network = mlp(features, config.width, config.depth, 3)
        output = self.network[-1]
        assert isinstance(output, nn.Linear)
        nn.init.zeros_(output.weight)
        nn.init.zeros_(output.bias)

    def forward(
        self, x_o: torch.Tensor, time: torch.Tensor, tracks: torch.Tensor | None
    ) -> torch.Tensor:
        inputs = [self.position(x_o), self.time(time)]
        if self.config.use_tracks:
            if tracks is None:
                raise ValueError('this deformation field takes P̂_t: give tracks')
            inputs.append(self.tracks(tracks / self.config.track_scale_px))
        return self.network(torch.cat(inputs, -1))


class SDFField(nn.Module):
    """Canonical signed distance (positive on the camera side) and a feature vector."""

    def __init__(self, config: SDFConfig) -> None:
        super().__init__()
        self.config = config
        self.position = FrequencyEncoding(3, config.position_frequencies)
        self.network = mlp(
            self.position.out_features, config.width, config.depth, 1 + config.feature_size
        )
        self._geometric_init()
        self.variance = nn.Parameter(torch.tensor(config.init_variance))

    def _geometric_init(self) -> None:
        """Start as the sphere |x| = init_radius (SAL / NeuS initialisation)."""
        linears = [m for m in self.network if isinstance(m, nn.Linear)]
        for index, layer in enumerate(linears):
            if index == len(linears) - 1:
                nn.init.normal_(
                    layer.weight, mean=math.sqrt(math.pi) / math.sqrt(layer.in_features), std=1e-4
                )
                nn.init.constant_(layer.bias, -self.config.init_radius)
            elif index == 0:
                nn.init.constant_(layer.bias, 0.0)
                nn.init.constant_(layer.weight[:, 3:], 0.0)
                nn.init.normal_(
                    layer.weight[:, :3], 0.0, math.sqrt(2) / math.sqrt(layer.out_features)
                )
            else:
                nn.init.constant_(layer.bias, 0.0)
                nn.init.normal_(layer.weight, 0.0, math.sqrt(2) / math.sqrt(layer.out_features))

    def forward(self, x_c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        output = self.network(self.position(x_c))
        return output[..., :1], output[..., 1:]

    def inverse_std(self) -> torch.Tensor:
        return torch.exp(10.0 * self.variance).clamp(1e-6, 1e6)


class RadianceField(nn.Module):
    """Colour from x_c, the canonical view direction v_c, the normal and the SDF features."""

    def __init__(self, config: RadianceConfig, feature_size: int) -> None:
        super().__init__()
        self.direction = FrequencyEncoding(3, config.direction_frequencies)
        self.position: TriPlaneEncoding | FrequencyEncoding
        if config.position_encoding == 'planes':
            self.position = TriPlaneEncoding(config.plane_resolution, config.plane_channels)
        elif config.position_encoding == 'frequency':
            self.position = FrequencyEncoding(3, config.position_frequencies)
        else:
            raise ConfigError(
                f'radiance.position_encoding must be planes or frequency, got '
                f'{config.position_encoding!r}'
            )
        self.network = mlp(
            self.position.out_features + self.direction.out_features + 3 + feature_size,
            config.width,
            config.depth,
            3,
        )

    def forward(
        self, x_c: torch.Tensor, v_c: torch.Tensor, normal: torch.Tensor, feature: torch.Tensor
    ) -> torch.Tensor:
        inputs = [self.position(x_c), self.direction(v_c), normal, feature]
        return torch.sigmoid(self.network(torch.cat(inputs, -1)))
