"""Offline evaluation of tadf / endosurf / direct on an EndoNeRF-format sequence."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from tadf_ros.data.endonerf import EndoNerfSequence, Frame
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.errors import ConfigError, InputError, SequenceError
from tadf_ros.evaluation.consistency import (
    consistency_scores,
    independent_depth_scores,
    textured_points,
)
from tadf_ros.evaluation.paper_metrics import ground_truth_errors, point_cloud_errors, psnr, ssim
from tadf_ros.evaluation.track_metrics import (
    ForwardBackward,
    forward_backward,
    forward_backward_text,
)
from tadf_ros.geometry.depth_fill import DEFAULT_MAX_HOLE_PX
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX
from tadf_ros.geometry.frame_fit import FitConfig
from tadf_ros.geometry.pinhole import depth_to_points
from tadf_ros.geometry.stereo import StereoConfig
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.trainer import Trainer
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.session import DeformationSession, SessionConfig
from tadf_ros.tracking import GridSpec, GridTracker, LucasKanadeConfig, LucasKanadeTracker
from tadf_ros.tracking.backend import TrackState
from tadf_ros.tracking.instruments import InstrumentDetector, detects

METHODS = ('fit', 'tadf', 'endosurf', 'direct')
DEPTH_SOURCES = ('files', 'stereo')  # depth/ images, or matched from right/
Progress = Callable[[int, int, str], None]
FPS = 15.0


def is_test_frame(index: int) -> bool:
    """EndoSurf's split: every 8th frame, starting at frame 1, is held out."""
    return (index - 1) % 8 == 0


@dataclass
class EvalOptions:
    method: str = 'tadf'
    noise: float = 0.0
    budget_seconds: float = 600.0
    iterations: int | None = None
    config: TADFConfig = field(default_factory=TADFConfig)
    query_uv: np.ndarray | None = None
    query_stride_px: int = 8
    eval_scale: float = 0.25
    grid: GridSpec = field(default_factory=GridSpec)
    report_at_s: tuple[float, ...] = ()
    lpips_weights: Path | None = None
    # direct: refuse a point whose Δx differs from its 8 neighbours' median by more (m; 0: off)
    max_neighbour_difference_m: float = 0.003
    # direct and the reference points: depth as the robust mean within this of the pixel (px;
    # 0: the pixel's own)
    depth_radius_px: int = DEFAULT_DEPTH_RADIUS_PX
    # fit: the per-frame fit's weights (the deformation node's fit.* parameters)
    fit: FitConfig = field(default_factory=FitConfig)
    # tadf / endosurf: the reference points without depth placed on the trained model's surface,
    # as the deformation node's model.fill_without_depth does once it trusts the model
    fill_without_depth: bool = True

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f'method must be one of {", ".join(METHODS)}, got {self.method!r}')
        if not 0.0 <= self.noise < 1.0:
            raise ConfigError(f'noise must be in [0, 1), got {self.noise}')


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
                replace(frame, tool_mask=frame.tool_mask | detector.excluded(frame.rgb))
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
        used = _depth_session(depth_source == 'stereo', stereo, depth_fill_holes_px)
        # the source the estimates do not use, where the sequence has both: to score against
        unused = _depth_session(depth_source != 'stereo', stereo, 0.0) if has_stereo else None
        measured, other = [], []
        for index, frame in enumerate(frames):
            inputs = _input_frame(sequence, frame)
            measured.append(_measured_depth(used, inputs))
            if unused is not None:
                other.append(_measured_depth(unused, inputs))
            frames[index] = replace(frame, depth_m=used.filled_depth(measured[-1], frame.tool_mask))

        def backend() -> LucasKanadeTracker:
            return LucasKanadeTracker(tracker_config, grid_shape=(grid.rows, grid.cols))

        tracker = GridTracker(grid, backend())
        results = [tracker.process(f.rgb, f.tool_mask) for f in frames]
        fields = np.stack([result.dense_displacement for result in results])
        ends = [TrackState(r.points, r.visible, r.confidence) for r in (results[0], results[-1])]
        consistency = forward_backward(
            [f.rgb for f in frames], [f.tool_mask for f in frames], ends[0], ends[1], backend()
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


def _depth_session(stereo_source: bool, stereo: StereoConfig, fill_px: float) -> DeformationSession:
    """A session that only prepares depth, as the deformation node's does."""
    config = SessionConfig(
        depth_source='stereo' if stereo_source else 'topic',
        stereo=stereo,
        depth_fill_holes_px=fill_px,
        model_enabled=False,
    )
    return DeformationSession(config, _no_training)


def _input_frame(
    sequence: EndoNerfSequence,
    frame: Frame,
    stamp_ns: int = 0,
    displacement: np.ndarray | None = None,
) -> InputFrame:
    """The frame as the deformation node would have it."""
    return InputFrame(
        stamp_ns,
        'camera',
        frame.rgb,
        frame.tool_mask,
        sequence.intrinsics,
        frame.depth_m,
        right_rgb=frame.right_rgb,
        right_intrinsics=sequence.right_intrinsics if sequence.has_right else None,
        displacement=displacement,
    )


def _measured_depth(session: DeformationSession, frame: InputFrame) -> np.ndarray:
    """The frame's depth from the session's source, NaN on excluded pixels (and everywhere
    where stereo matching finds none)."""
    try:
        depth = session.measured_depth(frame)
    except InputError:
        return np.full(frame.shape, np.nan, np.float32)
    return np.where(frame.excluded, np.nan, depth).astype(np.float32)


def _method_config(options: EvalOptions) -> TADFConfig:
    """The given configuration with P̂_t on for tadf and off for endosurf, and the noise."""
    config = TADFConfig.from_dict(options.config.to_dict())
    config.deformation.use_tracks = options.method == 'tadf'
    config.trainer.noise_fraction = options.noise
    return config


def _noise_mask(options: EvalOptions, frames: int, points: int) -> np.ndarray:
    """The inputs x_o cleared for `direct` "w/ noise" (True = cleared)."""
    rng = np.random.default_rng(options.config.trainer.seed)
    return rng.random((frames, points)) < options.noise


def _train(
    trainer: Trainer,
    options: EvalOptions,
    data: SequenceData,
    uv: np.ndarray,
    x_ref: np.ndarray,
    progress: Progress | None,
) -> list[dict]:
    """Train within the budget; returns quality snapshots at options.report_at_s."""
    start = time.monotonic()
    snapshots = []
    pending = sorted(options.report_at_s)
    total = options.iterations
    while True:
        elapsed = time.monotonic() - start
        if total is not None and trainer.iteration >= total:
            break
        if total is None and elapsed >= options.budget_seconds:
            break
        losses = trainer.step()
        if pending and elapsed >= pending[0] and data.gt is not None:
            snapshots.append(
                {
                    'seconds': pending.pop(0),
                    'iteration': trainer.iteration,
                    **_quick_error(trainer, data, uv, x_ref),
                }
            )
        if trainer.iteration % 10 == 0:
            done = trainer.iteration if total else int(elapsed)
            if progress is not None:
                progress(done, total or int(options.budget_seconds), f'loss {losses["total"]:.4f}')
    return snapshots


def _quick_error(trainer: Trainer, data: SequenceData, uv: np.ndarray, x_ref: np.ndarray) -> dict:
    assert data.gt is not None  # scored only with ground truth
    true = ground_truth_at_pixels(data.gt, uv).deformation
    frames = range(1, len(data.frames), max(1, len(data.frames) // 10))
    estimated = np.stack(
        [trainer.deformation(x_ref, int(data.stamps[i]), data.fields[i]) for i in frames]
    )
    return {'rmse_mm': ground_truth_errors(estimated, true[list(frames)])['rmse_mm']}


def _vision_metrics(
    trainer: Trainer, data: SequenceData, scale: float, lpips_weights: Path | None
) -> dict:
    lpips = None
    if lpips_weights is not None:
        from tadf_ros.evaluation.lpips import LPIPS

        lpips = LPIPS.from_file(lpips_weights)
    scores: dict[str, list[float]] = {'psnr': [], 'ssim': [], 'lpips': []}
    for index in (i for i in range(len(data.frames)) if is_test_frame(i)):
        frame = data.frames[index]
        rendered, _ = trainer.render(int(data.stamps[index]), data.fields[index], scale)
        size = (rendered.shape[1], rendered.shape[0])
        target = cv2.resize(frame.rgb, size, interpolation=cv2.INTER_AREA) / 255.0
        tissue = (
            cv2.resize(frame.tool_mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) == 0
        )
        scores['psnr'].append(psnr(rendered, target, tissue))
        scores['ssim'].append(ssim(rendered, target, tissue))
        if lpips is not None:
            scores['lpips'].append(lpips.distance(rendered, target, tissue))
    return {name: float(np.mean(values)) if values else None for name, values in scores.items()}


def evaluate(
    data: SequenceData, options: EvalOptions, out: Path, progress: Progress | None = None
) -> dict:
    """Run one method on one sequence; writes deformation.npz, metrics.json and figures.
    ``progress(done, total, note)`` hears about training."""
    out.mkdir(parents=True, exist_ok=True)
    sequence, frames = data.sequence, data.frames
    live = options.method in ('fit', 'direct')
    # the deformation node's session gives the reference points and the live estimates
    session = _live_session(options)
    first = session.process(_live_input(data, 0))
    reference = session.reference
    assert reference is not None
    uv = reference.uv
    result: dict = {
        'sequence': str(sequence.root),
        'method': options.method,
        'noise': options.noise,
        'depth_source': data.depth_source,
        'frames': len(frames),
        'points': len(uv),
        'tracks_forward_backward': data.tracks_forward_backward.as_dict(),
    }
    started = time.monotonic()
    sigma = None
    if live:
        delta = np.full((len(frames), len(uv), 3), np.nan)
        sigma = np.full((len(frames), len(uv)), np.nan)
        delta[0], sigma[0] = first.delta, first.sigma
        skipped = 0
        for index in range(1, len(frames)):
            try:
                estimate = session.process(_live_input(data, index))
            except InputError:  # what the node skips (a frame without depth for direct)
                skipped += 1
                continue
            delta[index], sigma[index] = estimate.delta, estimate.sigma
        result['frames_skipped'] = skipped
        x_ref = first.x_ref
        delta[_noise_mask(options, len(frames), len(uv))] = np.nan
        if options.method == 'direct':
            delta[0], sigma = 0.0, None
        causal = True
    else:
        x_ref = reference.x_ref
        config = _method_config(options)
        trainer = Trainer.for_reference(
            config,
            sequence.intrinsics,
            frames[0].depth_m,
            int(data.stamps[0]),
            frames[0].tool_mask,
            recent_ray_fraction=0.0,
        )
        for index, frame in enumerate(frames):
            if not is_test_frame(index):
                trainer.add_frame(
                    int(data.stamps[index]),
                    frame.rgb,
                    frame.depth_m,
                    frame.tool_mask,
                    data.fields[index],
                )
        result['quality_over_time'] = _train(trainer, options, data, uv, x_ref, progress)
        result['iterations'] = trainer.iteration
        result['train_seconds'] = time.monotonic() - started
        if options.fill_without_depth:
            x_ref = trainer.query().with_surface_points(uv, x_ref, reference.excluded_points)
        delta = np.stack(
            [
                trainer.deformation(x_ref, int(data.stamps[i]), data.fields[i])
                for i in range(len(frames))
            ]
        )
        result['vision'] = _vision_metrics(trainer, data, options.eval_scale, options.lpips_weights)
        trainer.save(out / 'checkpoint.pt', include_frames=False)
        causal = False
    result['seconds'] = time.monotonic() - started
    export = DeformationExport(
        uv=uv,
        x_ref=x_ref,
        frame_index=np.arange(len(frames)),
        stamp_ns=data.stamps,
        delta=delta,
        method=options.method,
        causal=causal,
        sigma=sigma,
    )
    export.save(out / 'deformation.npz')
    result.update(_deformation_metrics(data, export))
    (out / 'metrics.json').write_text(json.dumps(result, indent=2))
    _figures(data, export, out, result.get('per_frame_rmse_mm'))
    return result


def _live_session(options: EvalOptions) -> DeformationSession:
    """The deformation node's session for ``options``, without its model (the frames come with
    their depth prepared by SequenceData.load)."""
    return DeformationSession(
        SessionConfig(
            points_stride_px=options.query_stride_px,
            points_uv=options.query_uv,
            estimator='fit' if options.method == 'fit' else 'direct',
            fit=replace(options.fit, depth_radius_px=options.depth_radius_px),
            depth_fill_holes_px=0.0,
            model_enabled=False,
            direct_max_neighbour_difference_m=options.max_neighbour_difference_m,
            depth_radius_px=options.depth_radius_px,
        ),
        _no_training,
    )


def _no_training(error: Exception) -> None:
    raise error  # the session trains nothing


def _live_input(data: SequenceData, index: int) -> InputFrame:
    return _input_frame(
        data.sequence, data.frames[index], int(data.stamps[index]), data.fields[index]
    )


def _deformation_metrics(data: SequenceData, export: DeformationExport) -> dict:
    intrinsics = data.sequence.intrinsics
    mse, maxse, coverage = [], [], []
    for index in range(1, len(data.frames)):
        depth = data.measured_depths[index].copy()
        depth[data.frames[index].tool_mask] = np.nan
        cloud = depth_to_points(depth, intrinsics).reshape(-1, 3)
        a, b = point_cloud_errors(export.x_ref + export.delta[index], cloud)
        mse.append(a)
        maxse.append(b)
        coverage.append(float(np.isfinite(export.delta[index]).all(axis=1).mean()))
    reference = data.frames[0]
    scored = textured_points(reference.rgb, export.uv, reference.tool_mask)
    metrics = {
        'point_cloud': {'mse_mm2': float(np.nanmean(mse)), 'maxse_mm2': float(np.nanmean(maxse))},
        'coverage': float(np.mean(coverage)),
        'consistency': consistency_scores(
            reference.rgb,
            [f.rgb for f in data.frames],
            data.measured_depths,
            export.uv,
            export.x_ref,
            export.delta,
            intrinsics,
            scored,
        ).as_dict(),
    }
    if data.independent_depths is not None:
        source = 'files' if data.depth_source == 'stereo' else 'stereo'
        metrics['independent_depth'] = independent_depth_scores(
            export.uv,
            export.x_ref,
            export.delta,
            intrinsics,
            data.independent_depths,
            scored,
            source,
        ).as_dict()
    if data.gt is not None:
        truth = ground_truth_at_pixels(data.gt, export.uv)
        true, visible = truth.deformation, truth.visible
        estimated = export.delta[1:].astype(np.float64)
        metrics['ground_truth'] = {
            'all': ground_truth_errors(estimated, true[1:]),
            'visible': ground_truth_errors(estimated, true[1:], visible[1:]),
            'zero_estimate': ground_truth_errors(np.zeros_like(estimated), true[1:]),
        }
        per_frame = []
        for index in range(len(data.frames)):
            errors = ground_truth_errors(export.delta[index].astype(np.float64), true[index])
            per_frame.append(errors['rmse_mm'])
        metrics['per_frame_rmse_mm'] = per_frame
    return metrics


def _figures(
    data: SequenceData, export: DeformationExport, out: Path, per_frame_rmse_mm: list[float] | None
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot

    from tadf_ros.evaluation.figures import render_mesh_png
    from tadf_ros.geometry.mesh import MeshColouring, depth_mesh, export_ply

    magnitude = np.linalg.norm(export.delta, axis=-1)
    frame = int(np.nanargmax(np.nanmax(np.where(np.isfinite(magnitude), magnitude, -1), axis=1)))
    reference = data.frames[0]
    figure, axis = pyplot.subplots(figsize=(6, 4.8))
    axis.imshow(reference.rgb)
    scatter = axis.scatter(
        export.uv[:, 0], export.uv[:, 1], c=magnitude[frame] * 1000, s=4, cmap='viridis'
    )
    figure.colorbar(scatter, label='|Δx| (mm)')
    axis.set_title(f'{export.method}: displacement at frame {frame}')
    axis.axis('off')
    figure.savefig(out / 'heatmap.png', dpi=100, bbox_inches='tight')
    pyplot.close(figure)
    vertices, faces = depth_mesh(
        reference.depth_m, data.sequence.intrinsics, stride=4, excluded=reference.tool_mask
    )
    deformed, colours = MeshColouring(vertices, faces, export.x_ref).deformed(export.delta[frame])
    export_ply(out / f'mesh_frame{frame:04d}.ply', deformed, faces, colours)
    render_mesh_png(out / 'mesh.png', deformed, faces, colours)
    if per_frame_rmse_mm is not None:
        figure, axis = pyplot.subplots(figsize=(6, 3))
        axis.plot(per_frame_rmse_mm, label=export.method)
        axis.set_xlabel('frame')
        axis.set_ylabel('RMSE vs ground truth (mm)')
        axis.legend()
        figure.savefig(out / 'error_per_frame.png', dpi=100, bbox_inches='tight')
        pyplot.close(figure)


def table_markdown(results: list[dict]) -> str:
    """Rows shaped like the paper's Table I: method x noise x sequence."""
    lines = [
        '| sequence | method | noise | PSNR | SSIM | LPIPS | MSE (mm²) | MaxSE (mm²) | '
        'RMSE vs gt (mm) | RMSE visible (mm) | zero-motion RMSE (mm) | 1 - NCC | '
        '1 - NCC estimated | 1 - NCC zero motion | coverage | Δz vs other depth (mm) | '
        'iterations |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]

    def number(value, digits=3):
        return (
            '-'
            if value is None or (isinstance(value, float) and np.isnan(value))
            else f'{value:.{digits}f}'
        )

    for r in results:
        vision = r.get('vision') or {}
        gt = r.get('ground_truth') or {}
        consistency = r['consistency']
        independent = r.get('independent_depth') or {}
        lines.append(
            f'| {Path(r["sequence"]).name} | {r["method"]} | {"w/" if r["noise"] else "w/o"}'
            f' ({r["noise"]:g}) | {number(vision.get("psnr"), 2)} | {number(vision.get("ssim"))} '
            f'| {number(vision.get("lpips"))} | {number(r["point_cloud"]["mse_mm2"])} | '
            f'{number(r["point_cloud"]["maxse_mm2"])} | '
            f'{number(gt.get("all", {}).get("rmse_mm"))} | '
            f'{number(gt.get("visible", {}).get("rmse_mm"))} | '
            f'{number(gt.get("zero_estimate", {}).get("rmse_mm"))} | '
            f'{number(consistency["photometric_error"])} | '
            f'{number(consistency["photometric_error_estimated"])} | '
            f'{number(consistency["zero_motion_error"])} | {number(consistency["coverage"], 2)} | '
            f'{number(independent.get("depth_change_error_median_mm"))} | '
            f'{r.get("iterations", "-")} |'
        )
    for name, tracks in {
        Path(r['sequence']).name: r['tracks_forward_backward'] for r in results
    }.items():
        lines.append(f'\n{name}: {forward_backward_text(tracks)}')
    return '\n'.join(lines) + '\n'
