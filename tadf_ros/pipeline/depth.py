"""The deformation node's depth stage: each frame's depth from its source (the depth topic, or
matched from the stereo pair), its small holes filled. ``tadf-eval`` prepares its depth with
the same stage, so what is scored sees the depth that is published."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from tadf_ros.described import described
from tadf_ros.errors import InputError
from tadf_ros.geometry.depth_fill import DEFAULT_MAX_HOLE_PX, LARGEST_MAX_HOLE_PX, fill_depth_holes
from tadf_ros.geometry.stereo import StereoConfig, stereo_depth
from tadf_ros.pipeline.input_frame import InputFrame

DepthSource = Literal['topic', 'stereo']


@dataclass(frozen=True)
class DepthStage:
    source: DepthSource = described(
        'topic',
        'depth from depth/image, or from the stereo pair (semi-global matching; baseline from '
        'right/camera_info)',
        choices=('topic', 'stereo'),
    )
    stereo: StereoConfig = field(default_factory=StereoConfig)
    fill_holes_px: float = described(
        DEFAULT_MAX_HOLE_PX,
        'holes in the depth (highlights, stereo mismatches) whose every pixel lies within this '
        'of valid depth are filled from their rim; wider regions stay invalid (px; 0: none)',
        0.0,
        LARGEST_MAX_HOLE_PX,
    )

    def prepared(self, frame: InputFrame) -> InputFrame:
        """The frame with its ``measured`` depth and stated error, their small holes filled."""
        depth, error = self.measured(frame)
        depth = self.filled(depth, frame.excluded)
        if error is not None:
            error = self.filled(error, frame.excluded)
        if depth is frame.depth_m and error is frame.depth_error_m:
            return frame
        return replace(frame, depth_m=depth, depth_error_m=error)

    def measured(self, frame: InputFrame) -> tuple[np.ndarray, np.ndarray | None]:
        """The frame's depth and its stated error (m; None: not stated): matched from its
        stereo pair (source stereo; InputError where it has none or matching finds no depth on
        tissue), or as given."""
        if self.source != 'stereo':
            return frame.depth, frame.depth_error_m
        if frame.right_intrinsics is None or frame.right_intrinsics.baseline_m <= 0:
            raise InputError('camera_info', 'right camera_info has no baseline (p[3] = 0)')
        if frame.right_rgb is None:
            raise InputError('right_image', 'the frame has no right image')
        matched = stereo_depth(
            frame.rgb, frame.right_rgb, frame.camera, frame.right_intrinsics.baseline_m, self.stereo
        )
        if not np.isfinite(matched.depth_m[~frame.excluded]).any():
            raise InputError('depth_invalid', 'stereo matching found no valid depth')
        return matched.depth_m, matched.error_m

    def filled(self, depth_m: np.ndarray, excluded: np.ndarray) -> np.ndarray:
        """``depth_m`` with its holes of at most ``fill_holes_px`` filled."""
        if self.fill_holes_px <= 0:
            return depth_m
        return fill_depth_holes(depth_m, self.fill_holes_px, excluded)
