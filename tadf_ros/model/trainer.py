"""One trainer for offline sequences and live streams: frames are appended while it trains.

It owns the model, its optimiser and the frame buffer; losses, mesh extraction and checkpoint
files live in their own modules.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics, scaled_intrinsics
from tadf_ros.errors import CheckpointError, TadfError, TrainingError
from tadf_ros.geometry.pinhole import depth_to_points
from tadf_ros.geometry.track_field import TrackField
from tadf_ros.model.checkpoint import TrainerCheckpoint, load_checkpoint, save_checkpoint
from tadf_ros.model.config import Device, TADFConfig
from tadf_ros.model.frame_buffer import FrameBuffer, TrainingFrame, training_frame
from tadf_ros.model.losses import training_losses
from tadf_ros.model.mesh_extraction import reference_mesh
from tadf_ros.model.model import RayBatch, TADFModel
from tadf_ros.model.query import DeformationQuery, first_surface_depths, normalised_time
from tadf_ros.model.scene import SceneNormalisation, ray_directions
from tadf_ros.torch_device import denormals_flushed, select_device

SURFACE_SAMPLES = 64  # per ray, between the scene bounds, for the reference surface
SURFACE_RAYS_PER_CHUNK = 1024


@dataclass(frozen=True)
class SceneBounds:
    near: float  # normalised ray parameters
    far: float


class Trainer:
    # from before torch's first parallel work: its worker threads, started then, inherit it
    @denormals_flushed()
    def __init__(
        self,
        config: TADFConfig,
        intrinsics: CameraIntrinsics,
        normalisation: SceneNormalisation,
        bounds: SceneBounds,
        reference_stamp_ns: int,
        recent_ray_fraction: float = 0.5,
    ) -> None:
        self.config = config
        self.intrinsics = intrinsics
        self.normalisation = normalisation
        self.bounds = bounds
        self.reference_stamp_ns = int(reference_stamp_ns)
        self.device = select_device(config.trainer.device)
        with torch.random.fork_rng(devices=[]):  # seeds the initial weights, not the process
            torch.manual_seed(config.trainer.seed)
            self.model = TADFModel(config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.trainer.learning_rate)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(config.trainer.seed)
        self.iteration = 0
        self.last_losses: dict[str, float] = {}
        self._reference_depths: torch.Tensor | None = None  # see _refresh_reference_depths
        self.extras: dict = {}
        self.buffer = FrameBuffer(
            config.trainer.max_frames,
            intrinsics,
            scaled_intrinsics(intrinsics, config.trainer.train_scale),
            normalisation,
            self.device,
            config.trainer.seed,
            recent_ray_fraction,
        )

    @classmethod
    def for_reference(
        cls,
        config: TADFConfig,
        intrinsics: CameraIntrinsics,
        reference_depth_m: np.ndarray,
        reference_stamp_ns: int,
        excluded: np.ndarray | None = None,
        recent_ray_fraction: float = 0.5,
    ) -> Trainer:
        """A trainer whose scene is normalised on the reference frame's depth; its rays span
        that depth's 1st to 99th percentile with margins (not its extremes: a few stray far
        stereo depths stretched the Hamlyn clip's range from 24-81 to 24-225 mm, which left a
        few samples per ray on the tissue)."""
        depth = reference_depth_m.copy()
        if excluded is not None:
            depth[excluded] = np.nan
        points = depth_to_points(depth, intrinsics).reshape(-1, 3)
        normalisation = SceneNormalisation.from_points(points)
        valid = depth[np.isfinite(depth)]
        bounds = SceneBounds(
            near=0.6 * float(np.percentile(valid, 1)) / normalisation.scale,
            far=1.4 * float(np.percentile(valid, 99)) / normalisation.scale,
        )
        return cls(
            config, intrinsics, normalisation, bounds, reference_stamp_ns, recent_ray_fraction
        )

    # frames -------------------------------------------------------------------------------
    @property
    def frame_count(self) -> int:
        return len(self.buffer)

    def normalised_time(self, stamp_ns: int) -> float:
        return normalised_time(stamp_ns, self.reference_stamp_ns, self.config.trainer.time_scale_s)

    def add_frame(
        self,
        stamp_ns: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        excluded: np.ndarray,
        tracks: TrackField | None,
    ) -> int:
        """Append a frame (full resolution inputs); returns its buffer slot."""
        return self.add_training_frame(
            stamp_ns,
            training_frame(rgb, depth_m, excluded, tracks, self.intrinsics, self.buffer.small),
        )

    def add_training_frame(self, stamp_ns: int, frame: TrainingFrame) -> int:
        """Append a frame already at the training resolution; returns its buffer slot."""
        return self.buffer.add(stamp_ns, self.normalised_time(stamp_ns), frame)

    # training -----------------------------------------------------------------------------
    def _learning_rate(self) -> float:
        trainer = self.config.trainer
        progress = min(self.iteration / max(trainer.learning_rate_decay_iterations, 1), 1.0)
        return trainer.learning_rate * (0.1**progress)

    @denormals_flushed()
    def step(self) -> dict[str, float]:
        """One optimisation step on a random batch of rays from the buffer."""
        self.model.train()
        for group in self.optimizer.param_groups:
            group['lr'] = self._learning_rate()
        rays = self.buffer.sample_rays(self.config.trainer.rays_per_batch, self.generator)
        loss = self.config.loss
        pairs = None
        if loss.track > 0:
            self._refresh_reference_depths()
            pairs = self.buffer.sample_track_pairs(
                loss.track_pairs_per_batch,
                self.generator,
                self._reference_depths,
                loss.track_model_depth,
            )
        losses = training_losses(
            self.model,
            rays,
            self.bounds.near,
            self.bounds.far,
            loss,
            self.generator,
            self.config.trainer.noise_fraction,
            pairs,
        )
        if not torch.isfinite(losses['total']):
            raise TrainingError(
                f'loss is {float(losses["total"].detach())} at iteration {self.iteration}'
            )
        self.optimizer.zero_grad(set_to_none=True)
        losses['total'].backward()
        self.optimizer.step()
        self.iteration += 1
        self.last_losses = {name: float(value.detach()) for name, value in losses.items()}
        return self.last_losses

    @torch.no_grad()
    def _refresh_reference_depths(self) -> None:
        """The model's reference surface at the reference's tissue pixels without measured
        depth (LossConfig.track_model_depth), every ``track_model_depth_every`` iterations."""
        loss = self.config.loss
        since = self.iteration - loss.track_model_depth_from
        if not loss.track_model_depth or since < 0 or since % loss.track_model_depth_every:
            return
        buffer = self.buffer
        pixels = buffer.reference_pixels_without_depth()
        depths = torch.full(
            (buffer.small.width * buffer.small.height,), float('nan'), device=self.device
        )
        samples = torch.linspace(
            self.bounds.near, self.bounds.far, SURFACE_SAMPLES, device=self.device
        )
        for chunk in torch.split(pixels, SURFACE_RAYS_PER_CHUNK):
            depths[chunk] = first_surface_depths(
                self.model, buffer.origin, buffer.directions(chunk), samples
            )
        self._reference_depths = depths

    def good_state(self) -> dict:
        """A copy of what a failed step may spoil: weights, optimiser state, iteration."""
        return copy.deepcopy(
            {
                'model': self.model.state_dict(),
                'optimizer': self.optimizer.state_dict(),
                'iteration': self.iteration,
            }
        )

    def restore(self, state: dict) -> None:
        """Go back to a ``good_state`` (the frame buffer is kept)."""
        self.model.load_state_dict(state['model'])
        self.optimizer.load_state_dict(state['optimizer'])
        self.iteration = state['iteration']

    # queries ------------------------------------------------------------------------------
    def query(self) -> DeformationQuery:
        """Deformation queries on the live model (use ``frozen_copy`` from another thread)."""
        trainer = self.config.trainer
        return DeformationQuery(
            self.model,
            self.normalisation,
            self.intrinsics,
            self.reference_stamp_ns,
            trainer.time_scale_s,
            trainer.noise_fraction,
            trainer.seed,
            self.device,
        )

    def deformation(
        self, x_reference_m: np.ndarray, stamp_ns: int, displacement_px: np.ndarray | None
    ) -> np.ndarray:
        """Δx (N, 3) metres of reference points at ``stamp_ns`` (see DeformationQuery)."""
        return self.query().deformation(x_reference_m, stamp_ns, displacement_px)

    @denormals_flushed()
    def render(
        self, stamp_ns: int, displacement_px: np.ndarray | None, scale: float, chunk: int = 2048
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rendered RGB (h, w, 3) in [0, 1] and depth (h, w) metres at ``scale`` resolution."""
        self.model.eval()
        small = scaled_intrinsics(self.intrinsics, scale)
        v, u = np.mgrid[0 : small.height, 0 : small.width]
        uv = torch.tensor(np.stack([u.reshape(-1), v.reshape(-1)], -1), dtype=torch.float32)
        directions = ray_directions(uv, small).to(self.device)
        lookup = self.query().track_lookup(displacement_px)
        colors, depths = [], []
        time = self.normalised_time(stamp_ns)
        for start in range(0, len(directions), chunk):
            part = directions[start : start + chunk]
            rays = RayBatch(
                origins=self.buffer.origin.expand(len(part), 3),
                directions=part,
                time=torch.full((len(part), 1), time, device=self.device),
                depth=torch.full((len(part),), float('nan'), device=self.device),
                frame=torch.zeros(len(part), dtype=torch.long, device=self.device),
                lookup=lookup,
            )
            output = self.model.render(
                rays, self.bounds.near, self.bounds.far, randomise=False, noise_fraction=0.0
            )
            colors.append(output.color.detach())
            depths.append(output.depth.detach())
        color = torch.cat(colors).cpu().numpy().reshape(small.height, small.width, 3)
        depth = torch.cat(depths).cpu().numpy().reshape(small.height, small.width)
        return np.clip(color, 0, 1), depth * self.normalisation.scale

    def reference_mesh(
        self, reference_points_m: np.ndarray, resolution: int = 64
    ) -> tuple[np.ndarray, np.ndarray]:
        """The canonical surface near the reference points (see mesh_extraction)."""
        return reference_mesh(
            self.model, self.normalisation, self.device, reference_points_m, resolution
        )

    # checkpoints --------------------------------------------------------------------------
    def checkpoint(
        self, include_frames: bool = True, extras: dict | None = None
    ) -> TrainerCheckpoint:
        k = self.intrinsics
        return TrainerCheckpoint(
            config=self.config.to_dict(),
            model=self.model.state_dict(),
            optimizer=self.optimizer.state_dict(),
            iteration=self.iteration,
            generator=self.generator.get_state(),
            replacement=self.buffer.replacement_state,
            normalisation={
                'center': self.normalisation.center.tolist(),
                'scale': self.normalisation.scale,
            },
            bounds={'near': self.bounds.near, 'far': self.bounds.far},
            intrinsics={
                'width': k.width,
                'height': k.height,
                'fx': k.fx,
                'fy': k.fy,
                'cx': k.cx,
                'cy': k.cy,
            },
            reference_stamp_ns=self.reference_stamp_ns,
            recent_ray_fraction=self.buffer.recent_ray_fraction,
            frames=self.buffer.state() if include_frames else None,
            extras=extras or {},
        )

    def save(
        self, path: Path | str, include_frames: bool = True, extras: dict | None = None
    ) -> Path:
        """Write a checkpoint (atomically); ``extras`` are kept for the caller."""
        return save_checkpoint(self.checkpoint(include_frames, extras), path)

    @classmethod
    def load(cls, path: Path | str, device: Device | None = None) -> Trainer:
        state = load_checkpoint(path)
        try:
            config = TADFConfig.from_dict(state.config)
            if device is not None:
                config.trainer.device = device
            k = state.intrinsics
            trainer = cls(
                config,
                CameraIntrinsics.pinhole(
                    k['width'], k['height'], k['fx'], k['fy'], k['cx'], k['cy']
                ),
                SceneNormalisation(
                    np.array(state.normalisation['center']), float(state.normalisation['scale'])
                ),
                SceneBounds(**state.bounds),
                state.reference_stamp_ns,
                state.recent_ray_fraction,
            )
            trainer.model.load_state_dict(state.model)
            trainer.optimizer.load_state_dict(state.optimizer)
            trainer.generator.set_state(state.generator)
        except (TadfError, KeyError, RuntimeError, TypeError, ValueError) as error:
            raise CheckpointError(
                f'checkpoint {path} does not fit this version: {type(error).__name__}: {error}'
            ) from None
        trainer.iteration = int(state.iteration)
        trainer.buffer.replacement_state = state.replacement
        if state.frames is not None:
            trainer.buffer.load_state(state.frames)
        trainer.extras = state.extras
        return trainer
