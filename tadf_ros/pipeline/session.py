"""The deformation node's work without ROS: the reference (pipeline/reference.py), the live
estimate (the fit, or direct), the TADF model's part (pipeline/model_part.py: its trainer, the
takeover gate, its surface and mesh), the mesh, checkpoints and statistics. The frames come
with their depth prepared (pipeline/depth.py).

A node (or a test) feeds it decoded frames; it returns each frame's estimate.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tadf_ros.errors import CheckpointError, ExportError, InputError
from tadf_ros.geometry.direct import direct_deformation
from tadf_ros.geometry.mesh import MeshColouring, export_ply
from tadf_ros.geometry.pinhole import regular_query_grid
from tadf_ros.model.trainer import Trainer
from tadf_ros.model.training_messages import CheckpointSource
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.model_part import EstimateSource, FrameDeformation, ModelPart
from tadf_ros.pipeline.reference import (
    Reference,
    ReferenceOptions,
    reference_from_checkpoint,
    reference_from_frame,
)
from tadf_ros.pipeline.session_config import SessionConfig


@dataclass(frozen=True)
class Estimate:
    """One frame's deformation of the reference points, where it came from, and what the
    deformation node publishes with it."""

    stamp_ns: int
    frame_id: str
    delta: np.ndarray  # (N, 3) metres, NaN where unknown
    source: EstimateSource
    sigma: np.ndarray  # (N,) expected position error (metres), NaN where unknown
    model_parts: tuple[str, ...]  # what of the model is in it: 'surface', 'deformation'
    new_reference: bool
    x_ref: np.ndarray  # (N, 3) the reference positions ``delta`` starts from
    uv: np.ndarray  # (N, 2) the points' reference pixels
    mesh: MeshColouring  # the published mesh of the reference (``delta`` deforms it)
    measured_points: int  # reference points whose depth the reference frame measured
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
    reference_stamp_ns: int | None = None  # None: no reference yet
    mesh_triangles: int = 0  # of the published mesh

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
            'mesh_triangles': self.mesh_triangles,
            'reference_stamp': (
                f'{self.reference_stamp_ns / 1e9:.3f}'
                if self.reference_stamp_ns is not None
                else ''
            ),
        }


def _stamp_text(stamp_ns: int | None, digits: int = 9) -> str:
    return '' if stamp_ns is None else f'{stamp_ns / 1e9:.{digits}f}'


class DeformationSession:
    def __init__(
        self, config: SessionConfig, on_training_error: Callable[[Exception], None]
    ) -> None:
        self.config = config
        self.reference: Reference | None = None
        self.model = ModelPart(config, on_training_error)
        self._last_source = 'none'
        self._last_parts = 'none'
        self._last_max_m = 0.0
        self.frames_without_depth = 0

    def wait_for_trainer(self, timeout_s: float) -> bool:
        """Wait until the trainer is up (ModelPart.wait_for_trainer)."""
        return self.model.wait_for_trainer(timeout_s)

    # frames ------------------------------------------------------------------------------
    def step(self, frame: InputFrame, new_reference: bool = False) -> Estimate:
        """One frame's estimate, its depth prepared by the configuration's depth stage; the
        frame becomes the reference when there is none or ``new_reference``. Raises
        InputError for a frame that must be skipped."""
        frame = self.config.depth.prepared(frame)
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
        deformation = self._estimate(frame)
        delta, x_ref = deformation.delta, deformation.x_ref
        camera_motion = None
        if reference.camera_pose is not None and frame.camera_pose is not None:
            camera_motion = np.linalg.inv(frame.camera_pose) @ reference.camera_pose
            moved = x_ref @ camera_motion[:3, :3].T + camera_motion[:3, 3]
            delta, x_ref = x_ref + delta - moved, moved
        self.model.refresh_mesh(self.config, reference)
        estimate = Estimate(
            frame.stamp_ns,
            frame.frame_id,
            delta,
            deformation.source,
            deformation.sigma,
            deformation.model_parts,
            started,
            x_ref,
            reference.uv,
            reference.published_mesh,
            int(np.isfinite(reference.x_ref).all(axis=1).sum()),
            camera_motion,
        )
        self._last_source, self._last_max_m = deformation.source, estimate.max_displacement_m
        self._last_parts = '+'.join(deformation.model_parts) or 'none'
        self.model.add_frame(self.config, frame)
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
        self.model.new_reference(config, frame, reference)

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

    # the estimate ------------------------------------------------------------------------
    def _estimate(self, frame: InputFrame) -> FrameDeformation:
        """The live estimate (the fit, or direct), with the model's part in it."""
        reference, model = self._current, self.model
        query = model.query
        fitter = reference.fitter
        if fitter is not None:
            if query is not None:
                model.adopt_surface(self.config, reference, fitter, query, frame.stamp_ns)
            fitted = fitter.fit(
                frame.tracks.at(reference.uv), frame.depth, frame.excluded, frame.depth_error_m
            )
            live = FrameDeformation(fitted.delta, fitter.canonical, 'fit', fitted.sigma, ())
        else:
            delta = reference.neighbourhood(
                direct_deformation(
                    reference.uv,
                    reference.x_ref,
                    frame.tracks.at(reference.uv),
                    frame.depth,
                    frame.camera,
                    frame.excluded,
                    depth_radius_px=self.config.depth_radius_px,
                )
            )
            live = FrameDeformation(
                delta, reference.x_ref, 'direct', np.full(len(delta), np.nan), ()
            )
        return model.estimate(self.config, reference, frame, query, live)

    @property
    def _current(self) -> Reference:
        if self.reference is None:
            raise RuntimeError('the session has no reference yet')
        return self.reference

    # checkpoints -------------------------------------------------------------------------
    @property
    def can_save(self) -> bool:
        """Whether there is a reference and a model to save."""
        return self.model.background is not None and self.reference is not None

    def save_checkpoint(self, path: Path) -> Path:
        """Write the model, its frames and the reference; the trainer pauses between steps."""
        background = self.model.background  # the worker may start a new reference meanwhile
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
        training = self.model.train(
            self.config,
            CheckpointSource(path, self.config.model.trainer.device, trainer.iteration),
            trainer.config,
            trainer.intrinsics,
            reference.x_ref,
        )
        if trainer.iteration >= self.config.schedule.takeover_iterations:
            training.query = trainer.query().frozen_copy()
        return trainer.iteration

    # state -------------------------------------------------------------------------------
    def statistics(self) -> SessionStatistics:
        model = self.model
        background = model.background
        statistics = SessionStatistics(
            source=self._last_source,
            max_displacement_m=self._last_max_m,
            model_direct_difference_m=model.difference_m,
            model_track_difference_px=model.image_difference_px,
            mesh_source=self.reference.mesh_source if self.reference else '',
            model_parts=self._last_parts,
            model_surface_since_ns=model.surface_since_ns,
            model_deformation_since_ns=model.deformation_since_ns,
            frames_without_depth=self.frames_without_depth,
        )
        reference = self.reference  # the node's worker replaces it meanwhile
        fitter = reference.fitter if reference is not None else None
        if reference is not None:
            statistics.reference_stamp_ns = reference.stamp_ns
            statistics.mesh_triangles = len(reference.published_mesh.faces)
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
        """Stop the trainer (ModelPart.stop_training)."""
        self.model.stop_training(wait)
