"""The deformation session's configuration (the deformation node's parameters fill it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.model.config import TADFConfig, live_config
from tadf_ros.model.training_messages import TrainingSchedule
from tadf_ros.pipeline.depth import DepthStage

Estimator = Literal['fit', 'direct']


@dataclass(frozen=True)
class SessionConfig:
    points_stride_px: int = 8  # spacing of the sampled reference points
    points_uv: np.ndarray | None = None  # (N, 2) their pixels instead (tadf-eval --query-uv)
    estimator: Estimator = 'fit'  # the live estimate: the per-frame fit, or direct
    fit: FitConfig = field(default_factory=FitConfig)
    mesh_stride_px: int = 4  # spacing of the depth-map mesh vertices
    mesh_max_triangles: int = 20000  # of the published mesh (the PLY export keeps them all)
    depth: DepthStage = field(default_factory=DepthStage)  # each frame's depth, prepared
    model_enabled: bool = True  # False: the direct estimate only
    model: TADFConfig = field(default_factory=live_config)  # the trained model's
    schedule: TrainingSchedule = field(default_factory=TrainingSchedule)
    training_process: bool = True  # train in a child process (False: a thread of this one)
    # the model replaces the direct estimate once its median difference from it (on the
    # points both know) is at most this, after schedule.takeover_iterations, and hands back
    # to it while the difference exceeds twice this
    takeover_agreement_m: float = 0.001
    # and, in the image, once the median distance between where the model and the tracks put
    # the points both estimate, the median over the last takeover_window_frames frames, is at
    # most this (px; 0: not checked); it hands back at a frame whose own distance exceeds
    # 1.5 x this
    takeover_image_agreement_px: float = 0.6
    takeover_window_frames: int = 15
    # reference points without measured depth placed on the model's surface (the fit: once it
    # agrees with the measured reference depth; direct: once the model is trusted)
    fill_without_depth: bool = True
    # the direct estimate of a point is refused where it differs from the median of its 8
    # nearest neighbours' by more than this (m; 0: never)
    direct_max_neighbour_difference_m: float = 0.003
    # the direct estimate and the reference points take the robust mean of the depths within
    # this of their pixel (px; 0: the pixel's own depth)
    depth_radius_px: int = DEFAULT_DEPTH_RADIUS_PX
    ply_dir: Path | None = None  # every estimate's mesh as PLY here
