"""The deformation node's work without ROS: depth preparation (pipeline/depth.py), the reference
(pipeline/reference.py), the live estimate (the fit, or direct), the TADF model trained in the
background (model/background.py) and its takeover gate (pipeline/takeover.py), the mesh,
checkpoints and statistics.

A node (or a test) feeds it decoded frames; it returns each frame's estimate.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import CheckpointError, ExportError, InputError
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX
from tadf_ros.geometry.direct import direct_deformation
from tadf_ros.geometry.frame_fit import FitConfig, FrameFitter
from tadf_ros.geometry.mesh import export_ply
from tadf_ros.geometry.pinhole import project, regular_query_grid
from tadf_ros.geometry.stereo import stereo_depth_error_m
from tadf_ros.model.background import BackgroundTraining
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.query import DeformationQuery, surface_search
from tadf_ros.model.trainer import Trainer
from tadf_ros.model.training_messages import CheckpointSource, ReferenceSource, TrainingSchedule
from tadf_ros.pipeline.depth import DepthStage
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.rate_limit import StampRateLimit
from tadf_ros.pipeline.reference import (
    Reference,
    ReferenceOptions,
    reference_from_checkpoint,
    reference_from_frame,
)
from tadf_ros.pipeline.takeover import TakeoverGate

EstimateSource = Literal['fit', 'direct', 'model']
Estimator = Literal['fit', 'direct']
# points checked against the measured reference depth before the model's surface is used
SURFACE_CHECK_POINTS = 256
# points (every k-th) on which the model's deformation is compared with the live estimate
# each frame for the takeover gate
GATE_CHECK_POINTS = 512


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
    model: TADFConfig = field(default_factory=TADFConfig)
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


@dataclass(frozen=True)
class Estimate:
    """One frame's deformation of the reference points, and where it came from."""

    stamp_ns: int
    frame_id: str
    delta: np.ndarray  # (N, 3) metres, NaN where unknown
    source: EstimateSource
    sigma: np.ndarray  # (N,) expected position error (metres), NaN where unknown
    model_parts: tuple[str, ...]  # what of the model is in it: 'surface', 'deformation'
    new_reference: bool
    x_ref: np.ndarray  # (N, 3) the reference positions ``delta`` starts from
    # (4, 4) current camera <- reference camera when poses are known: x_ref is then in the
    # current camera frame and delta leaves the camera's motion out
    camera_motion: np.ndarray | None = None

    @property
    def max_displacement_m(self) -> float:
        magnitude = np.linalg.norm(self.delta, axis=1)
        return float(np.nanmax(magnitude)) if np.isfinite(magnitude).any() else 0.0


@dataclass
class SessionStatistics:
    source: str = 'none'
    max_displacement_m: float = 0.0
    model_direct_difference_m: float = float('nan')
    model_track_difference_px: float = float('nan')  # the image gate's windowed median
    model_iterations: int = 0
    iterations_per_second: float = 0.0
    loss: float = float('nan')
    buffer_fill: str = '0'
    mesh_source: str = ''
    model_parts: str = 'none'  # what of the model the estimate uses ('surface+deformation')
    model_surface_since_ns: int | None = None
    model_deformation_since_ns: int | None = None
    frames_without_depth: int = 0  # estimated from the tracks alone
    training_frames_left_out: int = 0  # the trainer's queue was full
    # the frames fused into the canonical positions: median over the points (the fit's)
    fused_frames: float = 0.0

    def diagnostic_values(self) -> dict[str, str | int]:
        """The statistics as the deformation node's diagnostic values (mm, s)."""
        return {
            'estimate_source': self.source,
            'model_parts': self.model_parts,
            'model_surface_since_stamp': _stamp_text(self.model_surface_since_ns),
            'model_deformation_since_stamp': _stamp_text(self.model_deformation_since_ns),
            'frames_without_depth': self.frames_without_depth,
            'fused_frames_median': f'{self.fused_frames:.1f}',
            'max_displacement_mm': f'{self.max_displacement_m * 1e3:.2f}',
            'model_direct_difference_mm': f'{self.model_direct_difference_m * 1e3:.2f}',
            'model_track_difference_px': f'{self.model_track_difference_px:.2f}',
            'model_iterations': self.model_iterations,
            'training_iterations_per_s': f'{self.iterations_per_second:.2f}',
            'training_frames_left_out': self.training_frames_left_out,
            'loss': f'{self.loss:.5f}',
            'buffer_fill': self.buffer_fill,
            'mesh_source': self.mesh_source,
        }


def _stamp_text(stamp_ns: int | None) -> str:
    return '' if stamp_ns is None else f'{stamp_ns / 1e9:.9f}'


class DeformationSession:
    def __init__(
        self, config: SessionConfig, on_training_error: Callable[[Exception], None]
    ) -> None:
        self.config = config
        self._on_training_error = on_training_error
        self.reference: Reference | None = None
        self.background: BackgroundTraining | None = None
        if config.model_enabled:
            # started now, so that its start is over before the first frame
            self.background = self._new_training()
        self._mesh_in_use: tuple | None = None
        self._gate = TakeoverGate(config.takeover_window_frames)
        self._surface: tuple[DeformationQuery, np.ndarray] | None = (
            None  # (query, x_ref filled by it)
        )
        self._last_source = 'none'
        self._last_parts = 'none'
        self._last_max_m = 0.0
        self._surface_since_ns: int | None = None  # stamps since which the model is in use
        self.frames_without_depth = 0
        self._deformation_since_ns: int | None = None
        self._training_rate = StampRateLimit()

    def wait_for_trainer(self, timeout_s: float) -> bool:
        """Wait until the trainer is up (a process's start takes a core for a second or two on
        a CPU: better before the first frame than during it); True when it is, or there is
        none."""
        if self.background is not None:
            return self.background.started.wait(timeout_s)
        return True

    # frames ------------------------------------------------------------------------------
    def process(self, frame: InputFrame, new_reference: bool = False) -> Estimate:
        """The estimate of one frame (with depth); it becomes the reference when there is
        none or ``new_reference``. Raises InputError for a frame that must be skipped."""
        started = new_reference or self.reference is None
        if started:
            try:
                self._start_reference(frame)
            except InputError:
                self.reference = None
                raise
        reference = self._current
        if frame.shape != reference.shape:
            raise InputError(
                'size_mismatch',
                f'frame is {frame.shape[1]} x {frame.shape[0]}, '
                f'the reference {reference.shape[1]} x {reference.shape[0]}',
            )
        if not np.isfinite(frame.depth[~frame.excluded]).any():
            if reference.fitter is None:
                raise InputError('depth_invalid', 'depth holds no valid value on tissue')
            self.frames_without_depth += 1  # the fit goes on from the tracks alone
        delta, x_ref, source, sigma, model_parts = self._estimate(frame)
        camera_motion = None
        if reference.camera_pose is not None and frame.camera_pose is not None:
            camera_motion = np.linalg.inv(frame.camera_pose) @ reference.camera_pose
            moved = x_ref @ camera_motion[:3, :3].T + camera_motion[:3, 3]
            delta, x_ref = x_ref + delta - moved, moved
        self._refresh_mesh()
        estimate = Estimate(
            frame.stamp_ns,
            frame.frame_id,
            delta,
            source,
            sigma,
            model_parts,
            started,
            x_ref,
            camera_motion,
        )
        self._last_source, self._last_max_m = source, estimate.max_displacement_m
        self._last_parts = '+'.join(model_parts) or 'none'
        if self.background is not None and self._training_rate.passes(
            frame.stamp_ns, self.config.schedule.frame_rate_hz
        ):
            self.background.add_frame(
                frame.stamp_ns, frame.rgb, frame.depth, frame.excluded, frame.displacement
            )
        return estimate

    def export_mesh(self, estimate: Estimate) -> Path | None:
        """Write the estimate's full mesh as PLY into ply_dir (None when not configured);
        ExportError when it cannot be written."""
        if self.config.ply_dir is None:
            return None
        path = self.config.ply_dir / f'mesh_{estimate.stamp_ns}.ply'
        mesh = self._current.mesh
        vertices, colours = mesh.deformed(estimate.delta, estimate.camera_motion)
        try:
            export_ply(path, vertices, mesh.faces, colours)
        except OSError as error:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)  # a partial file from a full disk
            raise ExportError(f'cannot write {path}: {error.strerror or error}') from None
        return path

    def _start_reference(self, frame: InputFrame) -> None:
        config, (height, width) = self.config, frame.shape
        uv = (
            config.points_uv
            if config.points_uv is not None
            else regular_query_grid(width, height, config.points_stride_px)
        )
        reference = reference_from_frame(frame, uv, self._reference_options)
        self.reference = reference  # whole: the node's diagnostics read it meanwhile
        self._mesh_in_use = None
        self._gate.reset()
        self._surface = None
        self._surface_since_ns = self._deformation_since_ns = None
        if config.model_enabled:
            source = ReferenceSource(
                config.model, frame.camera, frame.depth, frame.stamp_ns, frame.excluded
            )
            self._train(source, config.model, frame.camera, reference.x_ref)

    def _new_training(self) -> BackgroundTraining:
        return BackgroundTraining(
            self.config.schedule, self._on_training_error, self.config.training_process
        )

    def _train(
        self,
        source: ReferenceSource | CheckpointSource,
        model_config: TADFConfig,
        intrinsics: CameraIntrinsics,
        x_ref: np.ndarray,
    ) -> BackgroundTraining:
        """The trainer takes the new reference; one is started when there is none (or the
        last one gave up)."""
        training = self.background
        if training is None or not training.running:
            self.stop_training(wait=False)
            training = self.background = self._new_training()
        training.new_reference(source, model_config, intrinsics, x_ref)
        return training

    @property
    def _reference_options(self) -> ReferenceOptions:
        config = self.config
        return ReferenceOptions(
            config.depth_radius_px,
            config.mesh_stride_px,
            config.mesh_max_triangles,
            config.direct_max_neighbour_difference_m,
            config.fit if config.estimator == 'fit' else None,
        )

    # the estimate and its takeover gate --------------------------------------------------
    def _estimate(
        self, frame: InputFrame
    ) -> tuple[np.ndarray, np.ndarray, EstimateSource, np.ndarray, tuple[str, ...]]:
        """(Δx, x_ref, source, sigma, model parts): the live estimate (the fit, or direct),
        the model's surface in the fit once it agrees with the measured reference depth, and
        the model's deformation once it has trained enough and agrees with the live estimate
        (and while it keeps agreeing)."""
        reference = self._current
        query = self.background.query if self.background is not None else None
        fitter = reference.fitter
        source: EstimateSource
        if fitter is not None:
            if query is not None:
                self._adopt_surface(fitter, query, frame.stamp_ns)
            fitted = fitter.fit(frame.tracks, frame.depth, frame.excluded)
            live, sigma, x_live, source = fitted.delta, fitted.sigma, fitter.x_ref, 'fit'
            if self.config.depth.source == 'stereo' and frame.right_intrinsics is not None:
                # the fit follows a stereo depth's errors (coherent blobs): its residuals
                # cannot show them
                error = stereo_depth_error_m(
                    (x_live + live)[:, 2], frame.camera, frame.right_intrinsics.baseline_m
                )
                sigma = np.hypot(sigma, error)
        else:
            live = reference.neighbourhood(
                direct_deformation(
                    reference.uv,
                    reference.x_ref,
                    frame.tracks,
                    frame.depth,
                    frame.camera,
                    frame.excluded,
                    depth_radius_px=self.config.depth_radius_px,
                )
            )
            sigma, x_live, source = np.full(len(live), np.nan), reference.x_ref, 'direct'
        parts = ('surface',) if self._surface_since_ns is not None else ()
        if query is None:
            return live, x_live, source, sigma, parts
        x_model = x_live if fitter is not None else self._model_reference(query)
        # the gate's agreement from a spread sample of the points: the model's query costs
        # about 15 us of CPU a point (80 ms for 5120), all of them only while it is trusted
        sample = slice(None, None, max(1, len(x_model) // GATE_CHECK_POINTS))
        checked = query.deformation(x_model[sample], frame.stamp_ns, frame.tracks)
        live_checked, x_checked, x_live_checked = live[sample], x_model[sample], x_live[sample]
        both = np.isfinite(live_checked).all(axis=1) & np.isfinite(checked).all(axis=1)
        difference_m, off_track_px = float('inf'), None
        if both.any():
            difference_m = float(
                np.median(np.linalg.norm(checked[both] - live_checked[both], axis=1))
            )
            # the live estimate's points project onto the tracked pixels
            off_track_px = float(
                np.nanmedian(
                    np.linalg.norm(
                        project(x_checked[both] + checked[both], frame.camera)
                        - project(x_live_checked[both] + live_checked[both], frame.camera),
                        axis=1,
                    )
                )
            )
        config = self.config
        trusted = self._gate.observe(
            difference_m,
            off_track_px,
            config.takeover_agreement_m,
            config.takeover_image_agreement_px,
        )
        if not trusted:
            return live, x_live, source, sigma, parts
        if self._deformation_since_ns is None:
            self._deformation_since_ns = frame.stamp_ns
        model = query.deformation(x_model, frame.stamp_ns, frame.tracks)
        sigma = np.sqrt(sigma**2 + np.sum((model - live) ** 2, axis=1))
        return model, x_model, 'model', sigma, (*parts, 'deformation')

    def _adopt_surface(self, fitter: FrameFitter, query: DeformationQuery, stamp_ns: int) -> None:
        """Once per model snapshot: where the model's reference surface agrees with the
        measured reference depth (median difference at most takeover_agreement_m on up to
        SURFACE_CHECK_POINTS measured points), the fit's points without measured depth start
        on it (with ``fill_without_depth``; else they stay on the fit's own surface)."""
        reference = self._current
        if not self.config.fill_without_depth or (
            self._surface is not None and self._surface[0] is query
        ):
            return
        self._surface = (query, reference.x_ref)
        known = np.isfinite(reference.x_ref).all(axis=1)
        measured = np.flatnonzero(known)
        missing = ~known & ~reference.excluded_points
        if not missing.any() or not len(measured):
            return
        checked = measured[
            np.linspace(0, len(measured) - 1, min(SURFACE_CHECK_POINTS, len(measured))).astype(int)
        ]
        surface = query.reference_surface(
            reference.uv[checked], *surface_search(reference.x_ref[measured, 2])
        )
        difference = np.abs(surface[:, 2] - reference.x_ref[checked, 2])
        if (
            not np.isfinite(difference).any()
            or np.nanmedian(difference) > self.config.takeover_agreement_m
        ):
            return
        filled = query.with_surface_points(reference.uv, reference.x_ref, reference.excluded_points)
        self._surface = (query, filled)
        fitter.use_surface(filled)
        if self._surface_since_ns is None and np.isfinite(filled[missing]).all(axis=1).any():
            self._surface_since_ns = stamp_ns

    @property
    def _current(self) -> Reference:
        if self.reference is None:
            raise RuntimeError('the session has no reference yet')
        return self.reference

    @property
    def image_difference_px(self) -> float:
        """The gate's windowed median distance between the model's points and the tracks in
        the image (px; NaN before a model)."""
        return self._gate.image_difference_px

    def _model_reference(self, query: DeformationQuery) -> np.ndarray:
        """The reference points, those without depth placed on the model's surface (once per
        model snapshot) where the configuration asks for it."""
        reference = self._current
        if not self.config.fill_without_depth:
            return reference.x_ref
        if self._surface is None or self._surface[0] is not query:
            self._surface = (
                query,
                query.with_surface_points(reference.uv, reference.x_ref, reference.excluded_points),
            )
        return self._surface[1]

    def _refresh_mesh(self) -> None:
        """The model's surface replaces the depth-map mesh once the model is trusted (an
        untrusted model's surface can be in pieces: on a real clip 38 triangles after 200
        iterations); the last one adopted stays after a hand-back. Until then the depth-map
        mesh follows the fit's canonical surface."""
        mesh = self.background.mesh if self.background is not None else None
        if mesh is not None and self._gate.trusted and mesh is not self._mesh_in_use:
            self._mesh_in_use = mesh
            self._current.set_mesh(mesh[0], mesh[1], self.config.mesh_max_triangles, 'sdf')
        reference = self._current
        if reference.mesh_source == 'depth' and reference.fitter is not None:
            # the depth-map mesh follows the fused canonical surface (no depth terraces)
            reference.mesh.follow_surface(reference.fitter.x_ref)
            if reference.published_mesh is not reference.mesh:
                reference.published_mesh.follow_surface(reference.fitter.x_ref)

    # checkpoints -------------------------------------------------------------------------
    @property
    def can_save(self) -> bool:
        """Whether there is a reference and a model to save."""
        return self.background is not None and self.reference is not None

    def save_checkpoint(self, path: Path) -> Path:
        """Write the model, its frames and the reference; the trainer pauses between steps."""
        background = self.background  # the worker may start a new reference meanwhile
        if background is None or self.reference is None:
            raise CheckpointError('nothing to save yet (no reference frame)')
        background.save(path, self._current.checkpoint_extras(), timeout=60)
        return path

    def resume(self, path: Path) -> int:
        """Continue from a checkpoint: its reference and model; returns its iteration."""
        trainer = Trainer.load(path, device=self.config.model.trainer.device)
        reference = reference_from_checkpoint(
            trainer.extras, path, trainer.intrinsics, self._reference_options
        )
        self.reference = reference
        training = self._train(
            CheckpointSource(path, self.config.model.trainer.device),
            trainer.config,
            trainer.intrinsics,
            reference.x_ref,
        )
        if trainer.iteration >= self.config.schedule.takeover_iterations:
            training.query = trainer.query().frozen_copy()
        return trainer.iteration

    # state -------------------------------------------------------------------------------
    def statistics(self) -> SessionStatistics:
        background = self.background
        statistics = SessionStatistics(
            source=self._last_source,
            max_displacement_m=self._last_max_m,
            model_direct_difference_m=self._gate.difference_m,
            model_track_difference_px=self.image_difference_px,
            mesh_source=self.reference.mesh_source if self.reference else '',
            model_parts=self._last_parts,
            model_surface_since_ns=self._surface_since_ns,
            model_deformation_since_ns=self._deformation_since_ns,
            frames_without_depth=self.frames_without_depth,
        )
        fitter = self.reference.fitter if self.reference is not None else None
        if fitter is not None:
            statistics.fused_frames = float(np.median(fitter.fused_frames))
        if background is not None:
            statistics.training_frames_left_out = background.frames_left_out
            progress = background.progress
            statistics.iterations_per_second = background.iterations_per_second
            statistics.model_iterations = progress.iteration
            statistics.loss = progress.loss
            statistics.buffer_fill = f'{progress.frame_count}/{progress.max_frames}'
        return statistics

    def stop_training(self, wait: bool = True) -> None:
        """Stop the trainer; without ``wait`` it finishes its step in a thread of its own
        (a new reference must not wait seconds for a step on a CPU)."""
        background, self.background = self.background, None
        if background is None:
            return
        if wait:
            background.stop()
        else:
            threading.Thread(target=background.stop, name='tadf-training-stop', daemon=True).start()
