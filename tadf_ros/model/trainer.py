"""One trainer for offline sequences and live streams: frames are appended while it trains.

Frame buffer policy (bounded by ``trainer.max_frames``): the reference frame is always kept;
when the buffer is full, a new frame replaces a random frame that is neither the reference nor
one of the newest ``recent_frames`` (a reservoir over the history). A share
``recent_ray_fraction`` of each batch's rays comes from the newest frames.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from skimage import measure

from msg_adapters.camera_info import CameraIntrinsics
from tadf_ros.geometry import depth_to_points
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.model import RayBatch, TADFModel
from tadf_ros.model.query import DeformationQuery, normalised_time
from tadf_ros.model.scene import SceneNormalisation, TrackLookup, ray_directions, scaled_intrinsics


def select_device(name: str) -> torch.device:
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if name == 'cuda' and not torch.cuda.is_available():
        raise ValueError('device cuda was asked for, but torch sees no CUDA device')
    return torch.device(name)


def _at_pixel_centres(array: np.ndarray, intrinsics: CameraIntrinsics,
                      small: CameraIntrinsics) -> np.ndarray:
    """Nearest full-resolution samples at the pixel centres of a smaller image."""
    u = np.clip(np.rint((np.arange(small.width) + 0.5) * intrinsics.width / small.width - 0.5),
                0, intrinsics.width - 1).astype(int)
    v = np.clip(np.rint((np.arange(small.height) + 0.5) * intrinsics.height / small.height
                        - 0.5), 0, intrinsics.height - 1).astype(int)
    return array[v[:, None], u[None, :]]


@dataclass(frozen=True)
class SceneBounds:
    near: float  # normalised ray parameters
    far: float


class Trainer:
    recent_frames = 8

    def __init__(self, config: TADFConfig, intrinsics: CameraIntrinsics,
                 normalisation: SceneNormalisation, bounds: SceneBounds,
                 reference_stamp_ns: int, recent_ray_fraction: float = 0.5) -> None:
        self.config = config
        self.intrinsics = intrinsics
        self.normalisation = normalisation
        self.bounds = bounds
        self.reference_stamp_ns = int(reference_stamp_ns)
        self.recent_ray_fraction = recent_ray_fraction
        self.device = select_device(config.trainer.device)
        torch.manual_seed(config.trainer.seed)
        self.model = TADFModel(config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(),
                                          lr=config.trainer.learning_rate)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(config.trainer.seed)
        self.iteration = 0
        self.last_losses: dict[str, float] = {}
        self.extras: dict = {}
        self.small = scaled_intrinsics(intrinsics, config.trainer.train_scale)
        pixels = self.small.width * self.small.height
        capacity = config.trainer.max_frames
        if capacity < 2:
            raise ValueError(f'trainer.max_frames must be at least 2, got {capacity}')
        self._colors = torch.zeros(capacity, pixels, 3, device=self.device)
        self._depths = torch.full((capacity, pixels), float('nan'), device=self.device)
        self._valid = torch.zeros(capacity, pixels, dtype=torch.bool, device=self.device)
        self._fields = torch.zeros(capacity, self.small.height, self.small.width, 2,
                                   device=self.device)
        self._times = torch.zeros(capacity, device=self.device)
        self._stamps = [-1] * capacity
        self._order: list[int] = []  # used slots, oldest first
        self._added = 0
        self._lock = threading.Lock()
        self._replacement = np.random.default_rng(config.trainer.seed)
        v, u = np.mgrid[0:self.small.height, 0:self.small.width]
        uv = torch.tensor(np.stack([u.reshape(-1), v.reshape(-1)], -1), dtype=torch.float32)
        self._directions = ray_directions(uv, self.small).to(self.device)
        self._origin = torch.as_tensor(-normalisation.center / normalisation.scale,
                                       dtype=torch.float32, device=self.device)
        self._lookup = TrackLookup(self._fields, self.small, normalisation)

    @classmethod
    def for_reference(cls, config: TADFConfig, intrinsics: CameraIntrinsics,
                      reference_depth_m: np.ndarray, reference_stamp_ns: int,
                      excluded: np.ndarray | None = None,
                      recent_ray_fraction: float = 0.5) -> Trainer:
        """A trainer whose scene is normalised on the reference frame's depth."""
        depth = reference_depth_m.copy()
        if excluded is not None:
            depth[excluded] = np.nan
        points = depth_to_points(depth, intrinsics).reshape(-1, 3)
        normalisation = SceneNormalisation.from_points(points)
        valid = depth[np.isfinite(depth)]
        bounds = SceneBounds(near=0.6 * float(valid.min()) / normalisation.scale,
                             far=1.4 * float(valid.max()) / normalisation.scale)
        return cls(config, intrinsics, normalisation, bounds, reference_stamp_ns,
                   recent_ray_fraction)

    # frames -------------------------------------------------------------------------------
    @property
    def frame_count(self) -> int:
        return len(self._order)

    def normalised_time(self, stamp_ns: int) -> float:
        return normalised_time(stamp_ns, self.reference_stamp_ns,
                               self.config.trainer.time_scale_s)

    def _slot_for_new_frame(self) -> int:
        capacity = self.config.trainer.max_frames
        if len(self._order) < capacity:
            return len(self._order)
        candidates = self._order[1:max(1, len(self._order) - self.recent_frames)]
        if not candidates:
            candidates = self._order[1:]
        slot = candidates[int(self._replacement.integers(len(candidates)))]
        self._order.remove(slot)
        return slot

    def add_frame(self, stamp_ns: int, rgb: np.ndarray, depth_m: np.ndarray,
                  excluded: np.ndarray, displacement_px: np.ndarray | None) -> int:
        """Append a frame (full resolution inputs); returns its buffer slot."""
        small = self.small
        color = _at_pixel_centres(rgb, self.intrinsics, small).reshape(-1, 3) / 255.0
        depth = _at_pixel_centres(depth_m, self.intrinsics, small).reshape(-1)
        tissue = ~_at_pixel_centres(excluded, self.intrinsics, small).reshape(-1)
        depth = np.where(tissue, depth / self.normalisation.scale, np.nan)
        field = np.zeros((small.height, small.width, 2), np.float32)
        if displacement_px is not None:
            field = np.nan_to_num(_at_pixel_centres(displacement_px, self.intrinsics, small))
        with self._lock:
            slot = self._slot_for_new_frame()
            self._colors[slot] = torch.as_tensor(color, dtype=torch.float32)
            self._depths[slot] = torch.as_tensor(depth, dtype=torch.float32)
            self._valid[slot] = torch.as_tensor(tissue)
            self._fields[slot] = torch.as_tensor(field, dtype=torch.float32)
            self._times[slot] = self.normalised_time(stamp_ns)
            self._stamps[slot] = int(stamp_ns)
            self._order.append(slot)
            self._added += 1
        return slot

    # training -----------------------------------------------------------------------------
    def _sample_rays(self, count: int) -> RayBatch:
        with self._lock:
            order = torch.as_tensor(self._order, device=self.device)
        if len(order) == 0:
            raise RuntimeError('the trainer has no frames yet')
        recent = order[-self.recent_frames:]
        recent_count = int(round(count * self.recent_ray_fraction))
        choice = torch.cat([
            recent[torch.randint(len(recent), (recent_count,), device=self.device,
                                 generator=self.generator)],
            order[torch.randint(len(order), (count - recent_count,), device=self.device,
                                generator=self.generator)]])
        pixels = self._directions.shape[0]
        pixel = torch.randint(pixels, (count,), device=self.device, generator=self.generator)
        for _ in range(8):
            invalid = ~self._valid[choice, pixel]
            if not invalid.any():
                break
            pixel[invalid] = torch.randint(pixels, (int(invalid.sum()),), device=self.device,
                                           generator=self.generator)
        keep = self._valid[choice, pixel]
        choice, pixel = choice[keep], pixel[keep]
        return RayBatch(origins=self._origin.expand(len(pixel), 3),
                        directions=self._directions[pixel],
                        time=self._times[choice][:, None], depth=self._depths[choice, pixel],
                        frame=choice, lookup=self._lookup, color=self._colors[choice, pixel])

    def _learning_rate(self) -> float:
        trainer = self.config.trainer
        progress = min(self.iteration / max(trainer.learning_rate_decay_iterations, 1), 1.0)
        return trainer.learning_rate * (0.1 ** progress)

    def step(self) -> dict[str, float]:
        """One optimisation step on a random batch of rays from the buffer."""
        self.model.train()
        for group in self.optimizer.param_groups:
            group['lr'] = self._learning_rate()
        rays = self._sample_rays(self.config.trainer.rays_per_batch)
        losses = self.model.losses(rays, self.bounds.near, self.bounds.far, self.generator,
                                   self.config.trainer.noise_fraction)
        self.optimizer.zero_grad(set_to_none=True)
        losses['total'].backward()
        self.optimizer.step()
        self.iteration += 1
        self.last_losses = {name: float(value.detach()) for name, value in losses.items()}
        return self.last_losses

    # queries ------------------------------------------------------------------------------
    def query(self) -> DeformationQuery:
        """Deformation queries on the live model (use ``frozen_copy`` from another thread)."""
        trainer = self.config.trainer
        return DeformationQuery(self.model, self.normalisation, self.intrinsics,
                                self.reference_stamp_ns, trainer.time_scale_s,
                                trainer.noise_fraction, trainer.seed, self.device)

    def deformation(self, x_reference_m: np.ndarray, stamp_ns: int,
                    displacement_px: np.ndarray | None) -> np.ndarray:
        """Δx (N, 3) metres of reference points at ``stamp_ns`` (see DeformationQuery)."""
        return self.query().deformation(x_reference_m, stamp_ns, displacement_px)

    def render(self, stamp_ns: int, displacement_px: np.ndarray | None, scale: float,
               chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
        """Rendered RGB (h, w, 3) in [0, 1] and depth (h, w) metres at ``scale`` resolution."""
        self.model.eval()
        small = scaled_intrinsics(self.intrinsics, scale)
        v, u = np.mgrid[0:small.height, 0:small.width]
        uv = torch.tensor(np.stack([u.reshape(-1), v.reshape(-1)], -1), dtype=torch.float32)
        directions = ray_directions(uv, small).to(self.device)
        lookup = self.query().track_lookup(displacement_px)
        colors, depths = [], []
        time = self.normalised_time(stamp_ns)
        for start in range(0, len(directions), chunk):
            part = directions[start:start + chunk]
            rays = RayBatch(origins=self._origin.expand(len(part), 3), directions=part,
                            time=torch.full((len(part), 1), time, device=self.device),
                            depth=torch.full((len(part),), float('nan'), device=self.device),
                            frame=torch.zeros(len(part), dtype=torch.long, device=self.device),
                            lookup=lookup)
            output = self.model.render(rays, self.bounds.near, self.bounds.far, randomise=False,
                                       noise_fraction=0.0)
            colors.append(output.color.detach())
            depths.append(output.depth.detach())
        color = torch.cat(colors).cpu().numpy().reshape(small.height, small.width, 3)
        depth = torch.cat(depths).cpu().numpy().reshape(small.height, small.width)
        return np.clip(color, 0, 1), depth * self.normalisation.scale

    @torch.no_grad()
    def canonical_sdf(self, points_m: np.ndarray, chunk: int = 65536) -> np.ndarray:
        self.model.eval()
        normalised = torch.as_tensor(self.normalisation.to_normalised(points_m),
                                     dtype=torch.float32, device=self.device)
        values = [self.model.sdf(normalised[i:i + chunk])[0][:, 0]
                  for i in range(0, len(normalised), chunk)]
        return torch.cat(values).cpu().numpy() * self.normalisation.scale

    def reference_mesh(self, reference_points_m: np.ndarray, resolution: int = 64,
                       max_distance_m: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
        """Marching cubes of the canonical SDF around the reference points; only the part
        within ``max_distance_m`` of them is kept. Vertices in metres, faces (F, 3)."""
        from scipy.spatial import cKDTree

        points = reference_points_m[np.isfinite(reference_points_m).all(axis=1)]
        low, high = points.min(axis=0), points.max(axis=0)
        pad = 0.05 * (high - low).max()
        axes = [np.linspace(low[i] - pad, high[i] + pad, resolution) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
        volume = self.canonical_sdf(grid).reshape(resolution, resolution, resolution)
        if not (volume.min() < 0 < volume.max()):
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        spacing = tuple(float(a[1] - a[0]) for a in axes)
        vertices, faces, _, _ = measure.marching_cubes(volume, 0.0, spacing=spacing)
        vertices = vertices + np.array([a[0] for a in axes])
        distance, _ = cKDTree(points).query(vertices, workers=-1)
        near_vertex = distance < max_distance_m
        keep = near_vertex[faces].all(axis=1)
        used = np.unique(faces[keep])
        remap = np.full(len(vertices), -1)
        remap[used] = np.arange(len(used))
        return vertices[used], remap[faces[keep]]

    # checkpoints --------------------------------------------------------------------------
    def state(self, include_frames: bool = True, extras: dict | None = None) -> dict:
        k = self.intrinsics
        state = {
            'config': self.config.to_dict(), 'model': self.model.state_dict(),
            'optimizer': self.optimizer.state_dict(), 'iteration': self.iteration,
            'generator': self.generator.get_state(),
            'replacement': self._replacement.bit_generator.state,
            'normalisation': {'center': self.normalisation.center.tolist(),
                              'scale': self.normalisation.scale},
            'bounds': {'near': self.bounds.near, 'far': self.bounds.far},
            'intrinsics': {'width': k.width, 'height': k.height, 'fx': k.fx, 'fy': k.fy,
                           'cx': k.cx, 'cy': k.cy},
            'reference_stamp_ns': self.reference_stamp_ns,
            'recent_ray_fraction': self.recent_ray_fraction,
            'extras': extras or {},
        }
        if include_frames:
            with self._lock:
                state['frames'] = {
                    'colors': self._colors.cpu(), 'depths': self._depths.cpu(),
                    'valid': self._valid.cpu(), 'fields': self._fields.cpu(),
                    'times': self._times.cpu(), 'stamps': list(self._stamps),
                    'order': list(self._order), 'added': self._added}
        return state

    def save(self, path: Path | str, include_frames: bool = True,
             extras: dict | None = None) -> None:
        """Write a checkpoint (atomically); ``extras`` are kept for the caller."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix(path.suffix + '.tmp')
        torch.save(self.state(include_frames, extras), temporary)
        temporary.replace(path)

    @classmethod
    def load(cls, path: Path | str, device: str | None = None) -> Trainer:
        state = torch.load(path, map_location='cpu', weights_only=False)
        config = TADFConfig.from_dict(state['config'])
        if device is not None:
            config.trainer.device = device
        k = state['intrinsics']
        trainer = cls(config, CameraIntrinsics.pinhole(k['width'], k['height'], k['fx'],
                                                       k['fy'], k['cx'], k['cy']),
                      SceneNormalisation(np.array(state['normalisation']['center']),
                                         float(state['normalisation']['scale'])),
                      SceneBounds(**state['bounds']), state['reference_stamp_ns'],
                      state['recent_ray_fraction'])
        trainer.model.load_state_dict(state['model'])
        trainer.optimizer.load_state_dict(state['optimizer'])
        trainer.iteration = int(state['iteration'])
        trainer.generator.set_state(state['generator'])
        trainer._replacement.bit_generator.state = state['replacement']
        frames = state.get('frames')
        if frames is not None:
            for name in ('colors', 'depths', 'valid', 'fields', 'times'):
                getattr(trainer, f'_{name}').copy_(frames[name])
            trainer._stamps = list(frames['stamps'])
            trainer._order = list(frames['order'])
            trainer._added = int(frames['added'])
        trainer.extras = state.get('extras', {})
        return trainer

