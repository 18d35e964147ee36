"""The live fit's configuration (geometry/frame_fit.py): its weights, each field with the
description and range the deformation node declares its ``fit.*`` parameter with."""

from __future__ import annotations

from dataclasses import dataclass

from tadf_ros.described import described
from tadf_ros.errors import ConfigError


@dataclass(frozen=True)
class FitConfig:
    """Weights of the per-frame fit; residuals are divided by these scales."""

    node_columns: int = described(
        21,
        'control-grid nodes of the fit across the image width (the rows follow at the same '
        'spacing; at most one per two columns of sampled points)',
        2,
        200,
    )
    track_px: float = described(
        0.5,
        'expected error of a good track (px): tracks far beyond it lose their weight',
        0.01,
        100.0,
    )
    depth_m: float = described(0.0005, 'expected error of a good depth sample (m)', 1e-6, 0.1)
    smoothness_m: float = described(
        0.0005, 'expected displacement difference between neighbouring nodes (m)', 1e-6, 0.1
    )
    temporal_m: float = described(
        0.003, "expected change of a node's displacement between frames (m)", 1e-6, 1.0
    )
    iterations: int = described(2, 'reweighting passes of the fit per frame', 1, 20)
    consensus_share: float = described(
        2.0,
        'an observation that agrees with its neighbours still loses its weight once its '
        'residual exceeds this many times its scale (track_px, depth_m)',
        1.0,
        1000.0,
    )
    bend_share: float = described(
        0.5,
        'the smoothness between two nodes loosens once their displacements differ by this '
        'many smoothness_m (a steep, real deformation such as grasped tissue passes)',
        0.1,
        1000.0,
    )
    #: depth samples: robust mean within this radius of the tracked pixel (px; the node's
    #: depth.radius_px sets it)
    depth_radius_px: int = 4
    fusion_frames: int = described(
        30,
        "each point's canonical depth is the running mean of at most this many frames' "
        'measurements (its depth at its tracked pixel, back through the fitted displacement); '
        "0 keeps the reference frame's depth",
        0,
        10000,
    )

    def __post_init__(self) -> None:
        if self.node_columns < 2:
            raise ConfigError(f'fit node_columns must be at least 2, got {self.node_columns}')
        for name in (
            'track_px',
            'depth_m',
            'smoothness_m',
            'temporal_m',
            'consensus_share',
            'bend_share',
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f'fit {name} must be positive, got {getattr(self, name)}')
        if self.iterations < 1:
            raise ConfigError(f'fit iterations must be at least 1, got {self.iterations}')
        if self.fusion_frames < 0:
            raise ConfigError(f'fit fusion_frames must be at least 0, got {self.fusion_frames}')
