"""An EndoNeRF-format sequence loaded for offline evaluation: its frames with the depth the
deformation node would have (the node's own depth preparation), tracked by the node's tracker."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tadf_ros.data.endonerf import EndoNerfSequence, Frame
from tadf_ros.data.ground_truth import load_ground_truth
from tadf_ros.errors import ConfigError, InputError, SequenceError
from tadf_ros.evaluation.track_metrics import ForwardBackward, forward_backward
from tadf_ros.geometry.depth_fill import DEFAULT_MAX_HOLE_PX
from tadf_ros.geometry.stereo import StereoConfig
from tadf_ros.geometry.track_field import TrackField
from tadf_ros.pipeline.depth import DepthSource, DepthStage
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.tracking import GridSpec, GridTracker, LucasKanadeConfig, LucasKanadeTracker
from tadf_ros.tracking.backend import TrackState
from tadf_ros.tracking.instruments import InstrumentDetector, detects

DEPTH_SOURCES = ('files', 'stereo')  # depth/ images, or matched from right/
FPS = 15.0


@dataclass
class SequenceData:
    sequence: EndoNerfSequence
    frames: list
    fields: np.ndarray  # (T, H, W, 2) P̂
    keypoints_visible: np.ndarray  # (T, K) bool: which grid key points the tracker saw
    gt: dict[str, np.ndarray] | None
    stamps: np.ndarray
    tracks_forward_backward: ForwardBackward
    # each frame's depth as measured (the frames' own have their small holes filled): what
    # the point-cloud and depth-consistency metrics compare with
    measured_depths: list[np.ndarray]
    depth_source: str = 'files'  # or 'stereo': matched from right/
    # the other source's depth (stereo for files, files for stereo; tool pixels NaN), where the
    # sequence has right/ images besides depth/: what the independent-depth score compares with
    independent_depths: list[np.ndarray] | None = None

    @classmethod
    def load(
        cls,
        root: Path,
        grid: GridSpec,
        instrument_detection: str = 'when_no_mask',
        detector: InstrumentDetector | None = None,
        depth_fill_holes_px: float = DEFAULT_MAX_HOLE_PX,
        depth_source: str = 'files',
        stereo: StereoConfig | None = None,
        tracker_config: LucasKanadeConfig | None = None,
    ) -> SequenceData:
        """The sequence tracked; instruments are found by colour where ``instrument_detection``
        (one of DETECTION_MODES) says so, and depth holes are filled up to
        ``depth_fill_holes_px``, as the nodes do. With ``depth_source`` 'stereo' the depth
        comes from matching the `right/` images with ``stereo`` (the nodes' ``depth_source:
        stereo``), not from `depth/`; the source not used is kept to score against."""
        if depth_source not in DEPTH_SOURCES:
            raise ConfigError(
                f'depth_source must be one of {", ".join(DEPTH_SOURCES)}, got {depth_source!r}'
            )
        sequence = EndoNerfSequence(root)
        frames = list(sequence)
        if detects(instrument_detection, sequence.has_masks):
            detector = detector or InstrumentDetector()
            frames = [
                replace(frame, excluded=frame.excluded | detector.excluded(frame.rgb))
                for frame in frames
            ]
        has_stereo = sequence.has_right and sequence.baseline_m > 0
        if depth_source == 'stereo' and not has_stereo:
            raise SequenceError(
                f'{sequence.root}: stereo depth needs right/ images and a positive '
                'baseline_m in calibration.yaml'
            )
        stereo = stereo or StereoConfig()
        # the deformation node's depth: from its source, its small holes filled
        source: DepthSource = 'stereo' if depth_source == 'stereo' else 'topic'
        used = DepthStage(source, stereo, depth_fill_holes_px)
        # the source the estimates do not use, where the sequence has both: to score against
        other_source: DepthSource = 'topic' if source == 'stereo' else 'stereo'
        unused = DepthStage(other_source, stereo, 0.0) if has_stereo else None
        measured, other = [], []
        for index, frame in enumerate(frames):
            inputs = input_frame(sequence, frame)
            depth, error = measured_depth(used, inputs)
            measured.append(depth)
            if unused is not None:
                other.append(measured_depth(unused, inputs)[0])
            frames[index] = replace(
                frame,
                depth_m=used.filled(depth, frame.excluded),
                depth_error_m=None if error is None else used.filled(error, frame.excluded),
            )

        def backend() -> LucasKanadeTracker:
            return LucasKanadeTracker(tracker_config, grid_shape=(grid.rows, grid.cols))

        tracker = GridTracker(grid, backend())
        results = [tracker.process(f.rgb, f.excluded) for f in frames]
        fields = np.stack([result.dense_displacement for result in results])
        ends = [TrackState(r.points, r.visible, r.confidence) for r in (results[0], results[-1])]
        consistency = forward_backward(
            [f.rgb for f in frames], [f.excluded for f in frames], ends[0], ends[1], backend()
        )
        stamps = np.array([round(1000e9 + i * 1e9 / FPS) for i in range(len(frames))], np.int64)
        return cls(
            sequence,
            frames,
            fields,
            np.stack([result.visible for result in results]),
            load_ground_truth(root),
            stamps,
            consistency,
            measured,
            depth_source,
            other if unused is not None else None,
        )


def input_frame(
    sequence: EndoNerfSequence,
    frame: Frame,
    stamp_ns: int = 0,
    displacement: TrackField | None = None,
) -> InputFrame:
    """The frame as the deformation node would have it."""
    return InputFrame(
        stamp_ns,
        'camera',
        frame.rgb,
        frame.excluded,
        sequence.intrinsics,
        frame.depth_m,
        frame.depth_error_m,
        right_rgb=frame.right_rgb,
        right_intrinsics=sequence.right_intrinsics if sequence.has_right else None,
        displacement=displacement,
    )


def measured_depth(stage: DepthStage, frame: InputFrame) -> tuple[np.ndarray, np.ndarray | None]:
    """The frame's depth from the stage's source and its stated error (None: not stated), NaN
    on excluded pixels (and everywhere where stereo matching finds none)."""
    try:
        depth, error = stage.measured(frame)
    except InputError:
        return np.full(frame.shape, np.nan, np.float32), None
    if error is not None:
        error = np.where(frame.excluded, np.nan, error).astype(np.float32)
    return np.where(frame.excluded, np.nan, depth).astype(np.float32), error
