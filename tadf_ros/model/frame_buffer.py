"""The bounded buffer of training frames and the rays sampled from it.

Policy (bounded by ``capacity``): the reference frame is always kept; when the buffer is full, a
new frame replaces a random frame that is neither the reference nor one of the newest
``recent_frames`` (a reservoir over the history). A share ``recent_ray_fraction`` of each
batch's rays comes from the newest frames.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import CheckpointError, ConfigError
from tadf_ros.geometry.track_field import TrackField
from tadf_ros.model.model import RayBatch
from tadf_ros.model.scene import SceneNormalisation, TrackLookup, ray_directions

FRAME_TENSORS = ('colors', 'depths', 'valid', 'fields', 'times')
# a training pixel's depths spread more than this share of their mean: an edge, no depth
DEPTH_SPREAD_FRACTION = 0.02


def pixel_centres(
    intrinsics: CameraIntrinsics, small: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """The full-resolution columns and rows (int) nearest the pixel centres of a smaller
    image."""
    u = np.clip(
        np.rint((np.arange(small.width) + 0.5) * intrinsics.width / small.width - 0.5),
        0,
        intrinsics.width - 1,
    ).astype(int)
    v = np.clip(
        np.rint((np.arange(small.height) + 0.5) * intrinsics.height / small.height - 0.5),
        0,
        intrinsics.height - 1,
    ).astype(int)
    return u, v


@dataclass
class TrainingFrame:
    """A frame at the training resolution (what the buffer keeps of it)."""

    colors: np.ndarray  # (h * w, 3) float32 in [0, 1]
    depth_m: np.ndarray  # (h * w,) float32, NaN where unknown or excluded
    tissue: np.ndarray  # (h * w,) bool
    field: np.ndarray  # (h, w, 2) float32 P̂ in full-resolution pixels (0 where unknown)


def training_frame(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    excluded: np.ndarray,
    tracks: TrackField | None,
    intrinsics: CameraIntrinsics,
    small: CameraIntrinsics,
) -> TrainingFrame:
    """Full-resolution inputs at the training resolution: colour and depth are the means over
    each small pixel's tissue pixels (what a camera of that resolution would see: a picked
    pixel aliases texture and keeps the depth files' millimetre steps), P̂ is sampled at the
    pixel centres. A small pixel is tissue where most of it is; its depth is NaN where less
    than half of it has depth or where that depth spreads over more than
    ``DEPTH_SPREAD_FRACTION`` of its mean (an occlusion edge: no depth between the two)."""
    size = (small.width, small.height)
    tissue_full = (~excluded).astype(np.uint8)
    tissue_share = cv2.resize(tissue_full.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    tissue = tissue_share >= 0.5
    # OpenCV's product into float32: a tenth of numpy's time for a 640 x 512 frame, the same values
    tissue_colour = cv2.multiply(
        np.ascontiguousarray(rgb), cv2.merge([tissue_full] * 3), dtype=cv2.CV_32F
    )
    colour_sum = cv2.resize(tissue_colour, size, interpolation=cv2.INTER_AREA)
    with np.errstate(invalid='ignore', divide='ignore'):
        colours = np.where(tissue[..., None], colour_sum / tissue_share[..., None], 0.0)
    known = np.isfinite(depth_m) & ~excluded
    depth = np.where(known, depth_m, 0.0).astype(np.float32)
    known_share = cv2.resize(known.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    depth_sum = cv2.resize(depth, size, interpolation=cv2.INTER_AREA)
    square_sum = cv2.resize(depth * depth, size, interpolation=cv2.INTER_AREA)
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = depth_sum / known_share
        spread = np.sqrt(np.maximum(square_sum / known_share - mean * mean, 0.0))
    keep = tissue & (known_share >= 0.5) & (spread <= DEPTH_SPREAD_FRACTION * mean)
    field = np.zeros((small.height, small.width, 2), np.float32)
    if tracks is not None:
        field = np.nan_to_num(tracks.on_lattice(*pixel_centres(intrinsics, small)))
    return TrainingFrame(
        colors=(colours.reshape(-1, 3) / 255.0).astype(np.float32),
        depth_m=np.where(keep, mean, np.nan).reshape(-1).astype(np.float32),
        tissue=tissue.reshape(-1),
        field=field.astype(np.float32),
    )


@dataclass
class TrackPairs:
    """Reference points and where the tracks say they are in a buffered frame (normalised;
    back-projected from measured depth, or from the model's own where none is measured): the
    direct estimate as supervision."""

    x_ref: torch.Tensor  # (K, 3)
    x_now: torch.Tensor  # (K, 3), NaN rows where the tracked pixel has no measured depth
    time: torch.Tensor  # (K, 1) normalised time of the frame
    frame: torch.Tensor  # (K,) buffer slots
    origin: torch.Tensor  # (3,) the camera centre
    direction_now: torch.Tensor  # (K, 3) ray of the tracked pixel: x_now = origin + z * it


class FrameBuffer:
    recent_frames = 8

    def __init__(
        self,
        capacity: int,
        intrinsics: CameraIntrinsics,
        small: CameraIntrinsics,
        normalisation: SceneNormalisation,
        device: torch.device,
        seed: int,
        recent_ray_fraction: float,
    ) -> None:
        if capacity < 2:
            raise ConfigError(f'trainer.max_frames must be at least 2, got {capacity}')
        self.capacity, self.intrinsics, self.small = capacity, intrinsics, small
        self.normalisation, self.device = normalisation, device
        self.recent_ray_fraction = recent_ray_fraction
        pixels = small.width * small.height
        self.colors = torch.zeros(capacity, pixels, 3, device=device)
        self.depths = torch.full((capacity, pixels), float('nan'), device=device)
        self.valid = torch.zeros(capacity, pixels, dtype=torch.bool, device=device)
        self.fields = torch.zeros(capacity, small.height, small.width, 2, device=device)
        self.times = torch.zeros(capacity, device=device)
        self.stamps = [-1] * capacity
        self.order: list[int] = []  # used slots, oldest first
        self.added = 0
        self._lock = threading.Lock()
        self._replacement = np.random.default_rng(seed)
        v, u = np.mgrid[0 : small.height, 0 : small.width]
        uv = torch.tensor(np.stack([u.reshape(-1), v.reshape(-1)], -1), dtype=torch.float32)
        self._directions = ray_directions(uv, small).to(device)
        self.origin = torch.as_tensor(
            -normalisation.center / normalisation.scale, dtype=torch.float32, device=device
        )
        self.lookup = TrackLookup(self.fields, small, normalisation, intrinsics)

    def __len__(self) -> int:
        return len(self.order)

    def _slot_for_new_frame(self) -> int:
        if len(self.order) < self.capacity:
            return len(self.order)
        candidates = self.order[1 : max(1, len(self.order) - self.recent_frames)]
        if not candidates:
            candidates = self.order[1:]
        slot = candidates[int(self._replacement.integers(len(candidates)))]
        self.order.remove(slot)
        return slot

    def add(self, stamp_ns: int, time: float, frame: TrainingFrame) -> int:
        """Append a frame (``time`` normalised); returns its slot."""
        with self._lock:
            slot = self._slot_for_new_frame()
            self.colors[slot] = torch.as_tensor(frame.colors)
            self.depths[slot] = torch.as_tensor(frame.depth_m / self.normalisation.scale)
            self.valid[slot] = torch.as_tensor(frame.tissue)
            self.fields[slot] = torch.as_tensor(frame.field)
            self.times[slot] = time
            self.stamps[slot] = int(stamp_ns)
            self.order.append(slot)
            self.added += 1
        return slot

    def sample_rays(self, count: int, generator: torch.Generator) -> RayBatch:
        """``count`` rays (fewer where pixels stay excluded) on tissue pixels of the frames."""
        device = self.device
        with self._lock:
            order = torch.as_tensor(self.order, device=device)
        if len(order) == 0:
            raise RuntimeError('the trainer has no frames yet')
        recent = order[-self.recent_frames :]
        recent_count = int(round(count * self.recent_ray_fraction))
        choice = torch.cat(
            [
                recent[
                    torch.randint(len(recent), (recent_count,), device=device, generator=generator)
                ],
                order[
                    torch.randint(
                        len(order), (count - recent_count,), device=device, generator=generator
                    )
                ],
            ]
        )
        pixels = self._directions.shape[0]
        pixel = torch.randint(pixels, (count,), device=device, generator=generator)
        for _ in range(8):
            invalid = ~self.valid[choice, pixel]
            if not invalid.any():
                break
            pixel[invalid] = torch.randint(
                pixels, (int(invalid.sum()),), device=device, generator=generator
            )
        keep = self.valid[choice, pixel]
        choice, pixel = choice[keep], pixel[keep]
        return RayBatch(
            origins=self.origin.expand(len(pixel), 3),
            directions=self._directions[pixel],
            time=self.times[choice][:, None],
            depth=self.depths[choice, pixel],
            frame=choice,
            lookup=self.lookup,
            color=self.colors[choice, pixel],
        )

    def sample_track_pairs(
        self,
        count: int,
        generator: torch.Generator,
        reference_depths: torch.Tensor | None = None,
        unmeasured: bool = False,
    ) -> TrackPairs | None:
        """Up to ``count`` tracked tissue pixels of the reference in random later frames, whose
        reference and current positions both have depth; with ``unmeasured`` also those whose
        tracked pixel is tissue without depth (x_now NaN), and with ``reference_depths`` (h * w,
        normalised, NaN where unknown) those without measured reference depth where it has
        one. None before a second frame."""
        device, small, full = self.device, self.small, self.intrinsics
        with self._lock:
            order = torch.as_tensor(self.order, device=device)
        if len(order) < 2:
            return None
        reference = order[0]
        choice = order[1:][
            torch.randint(len(order) - 1, (count,), device=device, generator=generator)
        ]
        pixel = torch.randint(
            small.width * small.height, (count,), device=device, generator=generator
        )
        uv = torch.stack([pixel % small.width, pixel // small.width], -1).float()
        moved = self.fields.reshape(self.capacity, -1, 2)[choice, pixel]
        # full-resolution pixels move by ``moved``; in the small image by its scaled value
        now = uv + moved * torch.tensor(
            [small.width / full.width, small.height / full.height], device=device
        )
        grid = torch.stack(
            [(now[:, 0] + 0.5) / small.width * 2 - 1, (now[:, 1] + 0.5) / small.height * 2 - 1], -1
        )
        depths = self.depths.reshape(self.capacity, 1, small.height, small.width)
        tau_now = F.grid_sample(
            depths[choice], grid[:, None, None], align_corners=False, padding_mode='zeros'
        ).reshape(-1)
        inside = (grid.abs() <= 1).all(-1)
        tau_ref = self.depths[reference, pixel]
        if reference_depths is not None:
            tau_ref = torch.where(torch.isfinite(tau_ref), tau_ref, reference_depths[pixel])
        measured_now = torch.isfinite(tau_now) & (tau_now > 0)
        tau_now = torch.where(measured_now, tau_now, float('nan'))
        usable_now = measured_now
        if unmeasured:
            column = now[:, 0].round().long().clamp(0, small.width - 1)
            row = now[:, 1].round().long().clamp(0, small.height - 1)
            usable_now = measured_now | self.valid[choice, row * small.width + column]
        keep = inside & torch.isfinite(tau_ref) & self.valid[reference, pixel] & usable_now
        if not keep.any():
            return None
        directions_now = ray_directions(now[keep], small)
        return TrackPairs(
            x_ref=self.origin + tau_ref[keep, None] * self._directions[pixel[keep]],
            x_now=self.origin + tau_now[keep, None] * directions_now,
            time=self.times[choice[keep]][:, None],
            frame=choice[keep],
            origin=self.origin,
            direction_now=directions_now,
        )

    def reference_pixels_without_depth(self) -> torch.Tensor:
        """(M,) small pixels of the reference frame that are tissue without measured depth."""
        with self._lock:
            reference = self.order[0]
        return torch.nonzero(self.valid[reference] & ~torch.isfinite(self.depths[reference]))[:, 0]

    def directions(self, pixels: torch.Tensor) -> torch.Tensor:
        """(M, 3) the rays of small pixels (normalised scene: x = origin + depth * ray)."""
        return self._directions[pixels]

    # checkpoints ------------------------------------------------------------------------
    def state(self) -> dict:
        with self._lock:
            return {
                **{name: getattr(self, name).cpu() for name in FRAME_TENSORS},
                'stamps': list(self.stamps),
                'order': list(self.order),
                'added': self.added,
            }

    def load_state(self, state: dict) -> None:
        try:
            for name in FRAME_TENSORS:
                getattr(self, name).copy_(state[name])
            self.stamps, self.order = list(state['stamps']), list(state['order'])
            self.added = int(state['added'])
        except (KeyError, RuntimeError, TypeError, ValueError) as error:
            raise CheckpointError(
                f"the checkpoint's frames do not fit this buffer: {error}"
            ) from None

    @property
    def replacement_state(self) -> dict[str, Any]:
        """The state of the random choice of frames to replace (kept with or without frames)."""
        return dict(self._replacement.bit_generator.state)

    @replacement_state.setter
    def replacement_state(self, state: dict) -> None:
        self._replacement.bit_generator.state = state
