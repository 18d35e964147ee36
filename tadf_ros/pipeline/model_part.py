"""The TADF model's part in the deformation session's estimates: the trainer beside the stream
(model/background.py), the takeover gate (pipeline/takeover.py) that decides when the model's
deformation replaces the live estimate and when it hands back, the model's surface for the
reference points without measured depth, and the model's mesh in place of the depth map's."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.frame_fit import FrameFitter
from tadf_ros.geometry.pinhole import project
from tadf_ros.model.background import BackgroundTraining
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.query import DeformationQuery, surface_search
from tadf_ros.model.training_messages import CheckpointSource, ReferenceSource
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.rate_limit import StampRateLimit
from tadf_ros.pipeline.reference import Reference
from tadf_ros.pipeline.session_config import SessionConfig
from tadf_ros.pipeline.takeover import TakeoverGate

EstimateSource = Literal['fit', 'direct', 'model']
# points checked against the measured reference depth before the model's surface is used
SURFACE_CHECK_POINTS = 256
# points (every k-th) on which the model's deformation is compared with the live estimate
# each frame for the takeover gate
GATE_CHECK_POINTS = 512


@dataclass(frozen=True)
class FrameDeformation:
    """A frame's deformation of the reference points and what it came from."""

    delta: np.ndarray  # (N, 3) metres, NaN where unknown
    x_ref: np.ndarray  # (N, 3) the reference positions delta starts from
    source: EstimateSource
    sigma: np.ndarray  # (N,) expected position error (metres), NaN where unknown
    model_parts: tuple[str, ...]  # what of the model is in it: 'surface', 'deformation'


class ModelPart:
    def __init__(
        self, config: SessionConfig, on_training_error: Callable[[Exception], None]
    ) -> None:
        self._on_training_error = on_training_error
        self.background: BackgroundTraining | None = None
        if config.model_enabled:
            # started now, so that its start is over before the first frame
            self.background = self._new_training(config)
        self._gate = TakeoverGate(config.takeover_window_frames)
        self._surface: tuple[DeformationQuery, np.ndarray] | None = None  # (query, x_ref by it)
        self._mesh_in_use: tuple | None = None
        self.surface_since_ns: int | None = None  # stamps since which the model is in use
        self.deformation_since_ns: int | None = None
        self._training_rate = StampRateLimit()

    @property
    def query(self) -> DeformationQuery | None:
        """The latest model snapshot's query (None: none yet, or no model)."""
        return self.background.query if self.background is not None else None

    @property
    def image_difference_px(self) -> float:
        """The gate's windowed median distance between the model's points and the tracks in
        the image (px; NaN before a model)."""
        return self._gate.image_difference_px

    @property
    def difference_m(self) -> float:
        """The gate's last 3D difference between the model and the live estimate (m)."""
        return self._gate.difference_m

    def wait_for_trainer(self, timeout_s: float) -> bool:
        """Wait until the trainer is up (a process's start takes a core for a second or two on
        a CPU: better before the first frame than during it); True when it is, or there is
        none."""
        if self.background is not None:
            return self.background.started.wait(timeout_s)
        return True

    def new_reference(self, config: SessionConfig, frame: InputFrame, reference: Reference) -> None:
        """Forget the last reference's model; train one on ``frame`` when the model is on."""
        self._mesh_in_use = None
        self._gate.reset()
        self._surface = None
        self.surface_since_ns = self.deformation_since_ns = None
        if config.model_enabled:
            source = ReferenceSource(
                config.model, frame.camera, frame.depth, frame.stamp_ns, frame.excluded
            )
            self.train(config, source, config.model, frame.camera, reference.x_ref)

    def _new_training(self, config: SessionConfig) -> BackgroundTraining:
        return BackgroundTraining(config.schedule, self._on_training_error, config.training_process)

    def train(
        self,
        config: SessionConfig,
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
            training = self.background = self._new_training(config)
        training.new_reference(source, model_config, intrinsics, x_ref)
        return training

    def add_frame(self, config: SessionConfig, frame: InputFrame) -> None:
        """Offer the frame to training (at most at the schedule's frame rate)."""
        if self.background is not None and self._training_rate.passes(
            frame.stamp_ns, config.schedule.frame_rate_hz
        ):
            self.background.add_frame(
                frame.stamp_ns, frame.rgb, frame.depth, frame.excluded, frame.displacement
            )

    def adopt_surface(
        self,
        config: SessionConfig,
        reference: Reference,
        fitter: FrameFitter,
        query: DeformationQuery,
        stamp_ns: int,
    ) -> None:
        """Once per model snapshot: where the model's reference surface agrees with the
        measured reference depth (median difference at most takeover_agreement_m on up to
        SURFACE_CHECK_POINTS measured points), the fit's points without measured depth start
        on it (with ``fill_without_depth``; else they stay on the fit's own surface)."""
        if not config.fill_without_depth or (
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
            or np.nanmedian(difference) > config.takeover_agreement_m
        ):
            return
        filled = query.with_surface_points(reference.uv, reference.x_ref, reference.excluded_points)
        self._surface = (query, filled)
        fitter.use_surface(filled)
        if self.surface_since_ns is None and np.isfinite(filled[missing]).all(axis=1).any():
            self.surface_since_ns = stamp_ns

    def estimate(
        self,
        config: SessionConfig,
        reference: Reference,
        frame: InputFrame,
        query: DeformationQuery | None,
        live: FrameDeformation,
    ) -> FrameDeformation:
        """The live estimate, with the model's surface in it once adopted, or the model's
        deformation once it has trained enough and agrees with the live estimate (and while
        it keeps agreeing)."""
        parts = ('surface',) if self.surface_since_ns is not None else ()
        live = FrameDeformation(live.delta, live.x_ref, live.source, live.sigma, parts)
        if query is None:
            return live
        x_model = (
            live.x_ref
            if reference.fitter is not None
            else self._model_reference(config, reference, query)
        )
        # the gate's agreement from a spread sample of the points: the model's query costs
        # about 15 us of CPU a point (80 ms for 5120), all of them only while it is trusted
        sample = slice(None, None, max(1, len(x_model) // GATE_CHECK_POINTS))
        checked = query.deformation(x_model[sample], frame.stamp_ns, frame.tracks.dense)
        live_checked, x_checked = live.delta[sample], x_model[sample]
        x_live_checked = live.x_ref[sample]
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
        trusted = self._gate.observe(
            difference_m,
            off_track_px,
            config.takeover_agreement_m,
            config.takeover_image_agreement_px,
        )
        if not trusted:
            return live
        if self.deformation_since_ns is None:
            self.deformation_since_ns = frame.stamp_ns
        model = query.deformation(x_model, frame.stamp_ns, frame.tracks.dense)
        sigma = np.sqrt(live.sigma**2 + np.sum((model - live.delta) ** 2, axis=1))
        return FrameDeformation(model, x_model, 'model', sigma, (*parts, 'deformation'))

    def _model_reference(
        self, config: SessionConfig, reference: Reference, query: DeformationQuery
    ) -> np.ndarray:
        """The reference points, those without depth placed on the model's surface (once per
        model snapshot) where the configuration asks for it."""
        if not config.fill_without_depth:
            return reference.x_ref
        if self._surface is None or self._surface[0] is not query:
            self._surface = (
                query,
                query.with_surface_points(reference.uv, reference.x_ref, reference.excluded_points),
            )
        return self._surface[1]

    def refresh_mesh(self, config: SessionConfig, reference: Reference) -> None:
        """The model's surface replaces the depth-map mesh once the model is trusted (an
        untrusted model's surface can be in pieces: on a real clip 38 triangles after 200
        iterations); the last one adopted stays after a hand-back. Until then the depth-map
        mesh follows the fit's canonical surface."""
        mesh = self.background.mesh if self.background is not None else None
        if mesh is not None and self._gate.trusted and mesh is not self._mesh_in_use:
            self._mesh_in_use = mesh
            reference.set_mesh(mesh[0], mesh[1], config.mesh_max_triangles, 'sdf')
        if reference.mesh_source == 'depth' and reference.fitter is not None:
            # the depth-map mesh follows the fused canonical surface (no depth terraces)
            canonical = reference.fitter.canonical
            reference.mesh.follow_surface(canonical)
            if reference.published_mesh is not reference.mesh:
                reference.published_mesh.follow_surface(canonical)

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
