"""The deformation session's configuration (the deformation node's parameters fill it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from tadf_ros.described import described
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX, MAX_DEPTH_RADIUS_PX
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.model.config import TADFConfig, live_config
from tadf_ros.model.training_messages import TrainingSchedule
from tadf_ros.pipeline.depth import DepthStage

Estimator = Literal['fit', 'direct']


@dataclass(frozen=True)
class SessionConfig:
    points_stride_px: int = described(8, 'spacing of the sampled reference points (px)', 1, 64)
    points_uv: np.ndarray | None = None  # (N, 2) their pixels instead (tadf-eval --query-uv)
    estimator: Estimator = described(
        'fit',
        'the live estimate: each frame fitted to its tracks and depth (fit), or tracked pixels '
        'back-projected with their depth (direct)',
        choices=('fit', 'direct'),
    )
    fit: FitConfig = field(default_factory=FitConfig)
    mesh_stride_px: int = described(4, 'spacing of the depth-map mesh vertices (px)', 1, 64)
    mesh_max_triangles: int = described(
        20000,
        'triangles of deformation/mesh at most (vertex clustering beyond; the PLY export keeps '
        'the full mesh); about 120 bytes each',
        100,
        10000000,
    )
    depth: DepthStage = field(default_factory=DepthStage)  # each frame's depth, prepared
    model_enabled: bool = described(True, 'train the TADF model (false: the live estimate only)')
    model: TADFConfig = field(default_factory=live_config)  # the trained model's
    schedule: TrainingSchedule = field(default_factory=TrainingSchedule)
    training_process: bool = described(
        True,
        "train in a child process of its own, one for the node's life (false: a thread of the "
        'node, which shares the interpreter lock with its work)',
    )
    # after schedule.takeover_iterations, on the points both estimate
    takeover_agreement_m: float = described(
        0.001,
        'the model takes over only while its median difference from the live estimate is '
        'below this (m; it hands back above twice this)',
        0.0,
        1.0,
    )
    takeover_image_agreement_px: float = described(
        0.6,
        'and only while its points lie within this of the tracked pixels, median over the '
        'window and in the frame (px; 0: not checked; it hands back above 1.5 x this)',
        0.0,
        1000.0,
    )
    takeover_window_frames: int = described(
        15,
        'frames over which the image distance of model.takeover_image_agreement_px is taken',
        1,
        10000,
    )
    fill_without_depth: bool = described(
        True,
        'reference points without measured depth are placed where their pixel ray meets the '
        "model's surface (not those on an excluded pixel of the reference frame): with the fit "
        'once that surface agrees with the measured reference depth (else they stay on the '
        "fit's own surface through it), with direct once the model is in use (else they are "
        'not estimated)',
    )
    direct_max_neighbour_difference_m: float = described(
        0.003,
        'the direct estimate of a point is refused (NaN) where it differs from the median of '
        "its 8 nearest neighbours' by more than this (m; 0: never): a point tracked or "
        'depth-sampled across an edge jumps alone',
        0.0,
        1.0,
    )
    depth_radius_px: int = described(
        DEFAULT_DEPTH_RADIUS_PX,
        "the reference points, the direct estimate and the fit's depth samples take the robust "
        "mean of the depths within this of their pixel (px; 0: the pixel's own)",
        0,
        MAX_DEPTH_RADIUS_PX,
    )
    ply_dir: Path | None = None  # every estimate's mesh as PLY here
