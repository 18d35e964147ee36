"""Deformation queries of a (possibly snapshotted) model: Δx of reference points at time t."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.model.model import TADFModel
from tadf_ros.model.scene import SceneNormalisation, TrackLookup
from tadf_ros.torch_device import denormals_flushed


def normalised_time(stamp_ns: int, reference_stamp_ns: int, time_scale_s: float) -> float:
    """The model's time input: seconds since the reference frame over ``time_scale_s``."""
    return (stamp_ns - reference_stamp_ns) / 1e9 / time_scale_s


@dataclass
class DeformationQuery:
    model: TADFModel
    normalisation: SceneNormalisation
    intrinsics: CameraIntrinsics
    reference_stamp_ns: int
    time_scale_s: float
    noise_fraction: float
    seed: int
    device: torch.device

    def frozen_copy(self) -> DeformationQuery:
        """A copy with its own weights, safe to use while the original trains on."""
        model = copy.deepcopy(self.model).eval()
        for parameter in model.parameters():
            parameter.requires_grad_(False)
        return DeformationQuery(
            model,
            self.normalisation,
            self.intrinsics,
            self.reference_stamp_ns,
            self.time_scale_s,
            self.noise_fraction,
            self.seed,
            self.device,
        )

    def normalised_time(self, stamp_ns: int) -> float:
        return normalised_time(stamp_ns, self.reference_stamp_ns, self.time_scale_s)

    def track_lookup(self, displacement_px: np.ndarray | None) -> TrackLookup | None:
        if not self.model.use_tracks:
            return None
        field = np.zeros((self.intrinsics.height, self.intrinsics.width, 2), np.float32)
        if displacement_px is not None:
            field = np.nan_to_num(displacement_px.astype(np.float32))
        tensor = torch.as_tensor(field, device=self.device)[None]
        return TrackLookup(tensor, self.intrinsics, self.normalisation)

    @torch.no_grad()
    @denormals_flushed()
    def deformation(
        self,
        x_reference_m: np.ndarray,
        stamp_ns: int,
        displacement_px: np.ndarray | None,
        iterations: int = 6,
    ) -> np.ndarray:
        """Δx (N, 3) metres of reference points at ``stamp_ns`` (NaN where x_ref is unknown).

        The canonical point of x_ref is c = x_ref + Ψ_d(x_ref, P̂ = 0, t_ref); its position at
        t is the x_o with x_o + Ψ_d(x_o, P̂_t, t) = c, found by fixed-point iteration."""
        was_training = self.model.training
        self.model.eval()
        finite = np.isfinite(x_reference_m).all(axis=1)
        result = np.full(x_reference_m.shape, np.nan)
        if finite.any():
            result[finite] = self._solve(
                x_reference_m[finite], stamp_ns, displacement_px, iterations
            )
        self.model.train(was_training)
        return result

    def _solve(
        self,
        x_reference_m: np.ndarray,
        stamp_ns: int,
        displacement_px: np.ndarray | None,
        iterations: int,
    ) -> np.ndarray:
        device = self.device
        lookup = self.track_lookup(displacement_px)
        x_ref = torch.as_tensor(
            self.normalisation.to_normalised(x_reference_m), dtype=torch.float32, device=device
        )[:, None]
        time = torch.full((len(x_ref), 1, 1), self.normalised_time(stamp_ns), device=device)
        frame = torch.zeros(len(x_ref), dtype=torch.long, device=device)
        noise = None
        if self.noise_fraction > 0:
            generator = torch.Generator(device=device)
            generator.manual_seed(self.seed)
            noise = (
                torch.rand(x_ref.shape[:-1], device=device, generator=generator)
                < self.noise_fraction
            )
        x_o = self.model.moved(x_ref, time, frame, lookup, iterations, noise)
        return (x_o - x_ref)[:, 0].double().cpu().numpy() * self.normalisation.scale

    def with_surface_points(
        self, uv: np.ndarray, x_reference_m: np.ndarray, excluded: np.ndarray
    ) -> np.ndarray:
        """``x_reference_m`` with its unknown rows (no reference depth) placed where their
        pixel's ray meets the model's surface, searched between 0.6 x the nearest and 1.4 x the
        farthest known reference depth. Rows ``excluded`` (N,) (on an instrument in the
        reference frame: tissue never seen) and rows the surface does not cross stay NaN."""
        known_rows = np.isfinite(x_reference_m).all(axis=1)
        missing = ~known_rows & ~excluded
        known = x_reference_m[known_rows, 2]
        if not missing.any() or not len(known):
            return x_reference_m
        filled = x_reference_m.copy()
        filled[missing] = self.reference_surface(np.asarray(uv)[missing], *surface_search(known))
        return filled

    @torch.no_grad()
    @denormals_flushed()
    def reference_surface(
        self, uv: np.ndarray, near_m: float, far_m: float, samples: int = 128
    ) -> np.ndarray:
        """(N, 3) metres: where each reference pixel's ray first crosses the model's surface
        (SDF sign change, canonical points at the reference time), NaN where it does not
        between ``near_m`` and ``far_m`` (depths). For points the depth map does not cover."""
        device, k, scale = self.device, self.intrinsics, self.normalisation.scale
        pixels = torch.as_tensor(np.asarray(uv, np.float32), device=device)
        directions = torch.stack(
            [
                (pixels[:, 0] - k.cx) / k.fx,
                (pixels[:, 1] - k.cy) / k.fy,
                torch.ones_like(pixels[:, 0]),
            ],
            -1,
        )
        origin = torch.as_tensor(
            -self.normalisation.center / scale, dtype=torch.float32, device=device
        )
        depths = torch.linspace(near_m / scale, far_m / scale, samples, device=device)
        depth_m = first_surface_depths(self.model, origin, directions, depths).double() * scale
        return (directions.double() * depth_m[:, None]).cpu().numpy()


def surface_search(known_depths_m: np.ndarray) -> tuple[float, float]:
    """(near, far) depths (m) between which a reference pixel's ray is searched for the
    model's surface: 0.6 x the nearest and 1.4 x the farthest known reference depth."""
    return 0.6 * float(np.min(known_depths_m)), 1.4 * float(np.max(known_depths_m))


def first_surface_depths(
    model: TADFModel, origin: torch.Tensor, directions: torch.Tensor, depths: torch.Tensor
) -> torch.Tensor:
    """(N,) the ray parameter s at which each ray origin + s * direction (normalised; origin
    (3,), directions (N, 3)) first crosses the model's surface from outside at the reference
    time, interpolated between the ascending ``depths`` (S,); NaN where it does not."""
    x_o = origin + depths[None, :, None] * directions[:, None]
    time = torch.zeros(len(directions), 1, 1, device=x_o.device)
    frame = torch.zeros(len(directions), dtype=torch.long, device=x_o.device)
    sdf = model.sdf(x_o + model.delta_x(x_o, time, frame, None))[0][..., 0]
    crossing = (sdf[:, :-1] > 0) & (sdf[:, 1:] <= 0)
    first = crossing.float().argmax(dim=1)
    rows = torch.arange(len(directions), device=x_o.device)
    before, after = sdf[rows, first], sdf[rows, first + 1]
    share = before / (before - after).clamp_min(1e-12)
    depth = depths[first] + share * (depths[first + 1] - depths[first])
    return torch.where(crossing.any(dim=1), depth, float('nan'))
