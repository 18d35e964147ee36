"""Offline evaluation: one method (tadf, endosurf, the live fit or direct) run on a loaded
sequence (``sequence_data``), scored and written out (``report``)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels
from tadf_ros.errors import ConfigError, InputError
from tadf_ros.evaluation.paper_metrics import ground_truth_errors, psnr, ssim
from tadf_ros.evaluation.report import deformation_metrics, write_figures
from tadf_ros.evaluation.sequence_data import SequenceData, input_frame
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.track_field import DenseTrackField
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.trainer import Trainer
from tadf_ros.pipeline.depth import DepthStage
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.pipeline.session_config import SessionConfig
from tadf_ros.tracking import GridSpec

METHODS = ('fit', 'tadf', 'endosurf', 'direct')
Progress = Callable[[int, int, str], None]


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
            cv2.resize(frame.excluded.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) == 0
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
    first = session.step(_live_input(data, 0))
    reference = session.reference
    assert reference is not None
    uv = first.uv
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
                estimate = session.step(_live_input(data, index))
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
            frames[0].excluded,
            recent_ray_fraction=0.0,
        )
        for index, frame in enumerate(frames):
            if not is_test_frame(index):
                trainer.add_frame(
                    int(data.stamps[index]),
                    frame.rgb,
                    frame.depth_m,
                    frame.excluded,
                    DenseTrackField(data.fields[index]),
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
    result.update(deformation_metrics(data, export))
    (out / 'metrics.json').write_text(json.dumps(result, indent=2))
    write_figures(data, export, out, result.get('per_frame_rmse_mm'))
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
            depth=DepthStage(fill_holes_px=0.0),
            model_enabled=False,
            direct_max_neighbour_difference_m=options.max_neighbour_difference_m,
            depth_radius_px=options.depth_radius_px,
        ),
        _no_training,
    )


def _no_training(error: Exception) -> None:
    raise error  # the session trains nothing


def _live_input(data: SequenceData, index: int) -> InputFrame:
    return input_frame(
        data.sequence,
        data.frames[index],
        int(data.stamps[index]),
        DenseTrackField(data.fields[index]),
    )
