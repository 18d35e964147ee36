"""Scene normalisation into the unit sphere, camera rays, and P̂ lookups (torch)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import InputError


@dataclass(frozen=True)
class SceneNormalisation:
    """x_n = (x - center) / scale, so that the reference surface lies inside the unit sphere."""

    center: np.ndarray  # (3,) metres
    scale: float  # metres per normalised unit

    @classmethod
    def from_points(cls, points_m: np.ndarray, margin: float = 1.25) -> SceneNormalisation:
        points_m = points_m[np.isfinite(points_m).all(axis=1)]
        if len(points_m) < 10:
            raise InputError(
                'reference_invalid', 'the reference frame has fewer than 10 valid depth points'
            )
        center = np.median(points_m, axis=0)
        radius = float(np.percentile(np.linalg.norm(points_m - center, axis=1), 99.5))
        return cls(center=center.astype(np.float64), scale=max(radius * margin, 1e-4))

    def to_normalised(self, points_m: np.ndarray) -> np.ndarray:
        return (np.asarray(points_m, np.float64) - self.center) / self.scale


def ray_directions(uv: torch.Tensor, intrinsics: CameraIntrinsics) -> torch.Tensor:
    """Metric ray directions (x/z, y/z, 1) of pixels: a point at depth z is z * direction."""
    return torch.stack(
        [
            (uv[:, 0] - intrinsics.cx) / intrinsics.fx,
            (uv[:, 1] - intrinsics.cy) / intrinsics.fy,
            torch.ones_like(uv[:, 0]),
        ],
        dim=-1,
    )


class TrackLookup:
    """P̂_t(x_o): the displacement field of each ray's frame at the reference pixel of x_o
    (normalised), bilinearly (the same static camera).

    P̂_t is indexed by reference pixels: the tissue at reference pixel r is at r + P̂_t(r) in
    frame t. A point x_o of frame t projects to its current pixel u, so its reference pixel
    is the r with r + P̂_t(r) = u, found by fixed-point iteration r = u - P̂_t(r) from r = u.
    Sampling P̂_t at u itself is off by about P̂'s change over the distance moved: on the
    Hamlyn clip (10-20 px of motion) by 1.3 px (median), on the phantoms by 0.04 px."""

    reference_pixel_iterations = 4

    def __init__(
        self,
        fields: torch.Tensor,
        intrinsics: CameraIntrinsics,
        normalisation: SceneNormalisation,
        value_intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        self.fields = fields  # (F, H, W, 2) pixels of the full-resolution image
        self.height, self.width = fields.shape[1:3]
        self.intrinsics = intrinsics  # of the fields' resolution
        # of the image whose pixels the values count (the full resolution)
        self.value_intrinsics = value_intrinsics or intrinsics
        self._to_field_px = (
            self.width / self.value_intrinsics.width,
            self.height / self.value_intrinsics.height,
        )
        device = fields.device
        self.center = torch.as_tensor(normalisation.center, dtype=torch.float32, device=device)
        self.scale = float(normalisation.scale)

    def __call__(self, x_o: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
        """x_o (R, S, 3) normalised, frame (R,) indices into fields -> (R, S, 2)."""
        metres = x_o * self.scale + self.center
        z = metres[..., 2].clamp_min(1e-6)
        k = self.intrinsics
        u = k.fx * metres[..., 0] / z + k.cx
        v = k.fy * metres[..., 1] / z + k.cy
        base = frame.reshape(-1, *([1] * (x_o.dim() - 2))) * (self.height * self.width)

        def back_by(moved: torch.Tensor) -> torch.Tensor:
            return self._sample(
                u - moved[..., 0] * self._to_field_px[0],
                v - moved[..., 1] * self._to_field_px[1],
                base,
            )

        with torch.no_grad():  # only the last sample's gradient flows (through u, v)
            moved = self._sample(u, v, base)
            for _ in range(self.reference_pixel_iterations - 1):
                moved = back_by(moved)
        return back_by(moved)

    def _sample(self, u: torch.Tensor, v: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        u = u.clamp(0, self.width - 1)
        v = v.clamp(0, self.height - 1)
        u0 = u.detach().floor().clamp(max=self.width - 2)
        v0 = v.detach().floor().clamp(max=self.height - 2)
        fu, fv = (u - u0)[..., None], (v - v0)[..., None]
        u0, v0 = u0.long(), v0.long()
        flat = self.fields.reshape(-1, 2)

        def at(dv: int, du: int) -> torch.Tensor:
            return flat[base + (v0 + dv) * self.width + (u0 + du)]

        return (
            (1 - fu) * (1 - fv) * at(0, 0)
            + fu * (1 - fv) * at(0, 1)
            + (1 - fu) * fv * at(1, 0)
            + fu * fv * at(1, 1)
        )

    def back_along_track(self, x_o: torch.Tensor, p_hat: torch.Tensor) -> torch.Tensor:
        """(R, S, 3) normalised: the move that takes x_o, at its depth, back by its pixel
        displacement ``p_hat`` (R, S, 2), i.e. onto the ray of the reference pixel it was
        tracked from; depth changes are left to the network."""
        z = (x_o[..., 2] * self.scale + self.center[2]).clamp_min(1e-6)
        k = self.value_intrinsics
        lateral = torch.stack(
            [-z * p_hat[..., 0] / k.fx, -z * p_hat[..., 1] / k.fy, torch.zeros_like(z)], dim=-1
        )
        return lateral / self.scale
