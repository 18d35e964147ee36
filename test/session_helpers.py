"""Decoded input frames of the small phantom, as the nodes hand them to the pipeline."""

from __future__ import annotations

from tadf_ros.contract import LEFT_FRAME_ID
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.geometry.track_field import DenseTrackField
from tadf_ros.model.config import TADFConfig
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.tracking import GridSpec, GridTracker, LucasKanadeTracker

FRAME_PERIOD_NS = 66_666_667


def small_model_config(**trainer) -> TADFConfig:
    config = TADFConfig()
    for field in (config.deformation, config.sdf, config.radiance):
        field.width = 32
    config.deformation.depth = config.sdf.depth = 3
    config.trainer.rays_per_batch = 256
    config.trainer.train_scale = 0.5
    config.trainer.device = 'cpu'
    for name, value in trainer.items():
        setattr(config.trainer, name, value)
    return config


def phantom_input_frames(root) -> list[InputFrame]:
    sequence = EndoNerfSequence(root)
    tracker = GridTracker(GridSpec(8, 10, 6), LucasKanadeTracker(grid_shape=(8, 10)))
    frames = []
    for index, frame in enumerate(sequence):
        field = tracker.process(frame.rgb, frame.excluded).dense_displacement
        frames.append(
            InputFrame(
                stamp_ns=10**12 + index * FRAME_PERIOD_NS,
                frame_id=LEFT_FRAME_ID,
                rgb=frame.rgb,
                excluded=frame.excluded,
                intrinsics=sequence.intrinsics,
                depth_m=frame.depth_m,
                displacement=DenseTrackField(field),
            )
        )
    return frames
