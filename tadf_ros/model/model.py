"""The TADF model: deformation, SDF and radiance fields with NeuS rendering.

With ``deformation.use_tracks = False`` the same model is the EndoSurf baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from tadf_ros.model.config import TADFConfig
from tadf_ros.model.fields import DeformationField, RadianceField, SDFField
from tadf_ros.model.sampling import RenderOutput, neus_weights, sample_depths
from tadf_ros.model.scene import TrackLookup


@dataclass
class RayBatch:
    origins: torch.Tensor  # (R, 3) normalised
    directions: torch.Tensor  # (R, 3) metric (x/z, y/z, 1): x = o + τ d, τ = z / scale
    time: torch.Tensor  # (R, 1) normalised time
    depth: torch.Tensor  # (R,) observed τ, NaN where unknown
    frame: torch.Tensor  # (R,) index of each ray's displacement field in ``lookup``
    lookup: TrackLookup | None = None
    color: torch.Tensor | None = None  # (R, 3) in [0, 1]


class TADFModel(nn.Module):
    def __init__(self, config: TADFConfig) -> None:
        super().__init__()
        self.config = config
        self.deformation = DeformationField(config.deformation)
        self.sdf = SDFField(config.sdf)
        self.radiance = RadianceField(config.radiance, config.sdf.feature_size)

    @property
    def use_tracks(self) -> bool:
        return self.config.deformation.use_tracks

    def delta_x(
        self,
        x_o: torch.Tensor,
        time: torch.Tensor,
        frame: torch.Tensor,
        lookup: TrackLookup | None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Δx = Ψ_d(x_o, P̂_t(x_o), t) for x_o (R, S, 3), time (R, 1, 1), frame (R,); with
        ``deformation.track_offset`` Ψ_d adds to its network's output the move back along
        the track (TrackLookup.back_along_track), so that the network learns what the tracks
        do not say.

        ``noise`` (bool, like x_o[..., 0]) clears those inputs x_o ("w/ noise")."""
        p_hat = None
        if self.use_tracks:
            p_hat = (
                lookup(x_o, frame)
                if lookup is not None
                else torch.zeros(*x_o.shape[:-1], 2, device=x_o.device)
            )
        position = x_o if noise is None else torch.where(noise[..., None], 0.0, x_o)
        delta = self.deformation(position, time.expand(*x_o.shape[:-1], 1), p_hat)
        if self.config.deformation.track_offset and p_hat is not None and lookup is not None:
            delta = delta + lookup.back_along_track(x_o, p_hat)
        return delta

    def moved(
        self,
        x_ref: torch.Tensor,
        time: torch.Tensor,
        frame: torch.Tensor,
        lookup: TrackLookup | None,
        iterations: int,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Where the reference points x_ref (R, 1, 3) are at ``time``: their canonical point is
        c = x_ref + Ψ_d(x_ref, P̂ = 0, t_ref), their position the x with x + Ψ_d(x, P̂_t, t) = c,
        found by ``iterations`` fixed-point steps from x_ref."""
        canonical = x_ref + self.delta_x(x_ref, torch.zeros_like(time), frame, None, noise)
        x = x_ref
        for _ in range(iterations):
            x = canonical - self.delta_x(x, time, frame, lookup, noise)
        return x

    def render(
        self,
        rays: RayBatch,
        near: float,
        far: float,
        *,
        randomise: bool,
        generator: torch.Generator | None = None,
        noise_fraction: float = 0.0,
    ) -> RenderOutput:
        depths = sample_depths(rays.depth, near, far, self.config.renderer, generator, randomise)
        with torch.enable_grad():
            x_o = rays.origins[:, None] + depths[..., None] * rays.directions[:, None]
            x_o = x_o.detach().requires_grad_(True)
            noise = None
            if noise_fraction > 0:
                noise = (
                    torch.rand(x_o.shape[:-1], device=x_o.device, generator=generator)
                    < noise_fraction
                )
            delta = self.delta_x(x_o, rays.time[:, None], rays.frame, rays.lookup, noise)
            x_c = x_o + delta
            sdf, feature = self.sdf(x_c)
            gradients = torch.autograd.grad(
                sdf, x_o, torch.ones_like(sdf), create_graph=self.training
            )[0]
        unit = F.normalize(rays.directions, dim=-1)[:, None].expand_as(x_o)
        epsilon = self.config.renderer.jvp_epsilon
        stepped = x_o + epsilon * unit
        delta_stepped = self.delta_x(stepped, rays.time[:, None], rays.frame, rays.lookup, noise)
        v_c = F.normalize(unit + (delta_stepped - delta) / epsilon, dim=-1)
        color = self.radiance(x_c, v_c, F.normalize(gradients, dim=-1), feature)
        weights = neus_weights(
            sdf[..., 0], gradients, rays.directions, depths, self.sdf.inverse_std()
        )
        return RenderOutput(
            color=(weights[..., None] * color).sum(1),
            depth=(weights * depths).sum(1),
            opacity=weights.sum(1),
            gradients=gradients,
        )

    def surface_sdf(
        self, rays: RayBatch, noise_fraction: float = 0.0, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """SDF and normals at the observed surface points (rays with a known depth)."""
        known = torch.isfinite(rays.depth)
        x_o = rays.origins[known] + rays.depth[known, None] * rays.directions[known]
        with torch.enable_grad():
            x_o = x_o[:, None].detach().requires_grad_(True)
            noise = None
            if noise_fraction > 0:
                noise = (
                    torch.rand(x_o.shape[:-1], device=x_o.device, generator=generator)
                    < noise_fraction
                )
            delta = self.delta_x(
                x_o, rays.time[known][:, None], rays.frame[known], rays.lookup, noise
            )
            sdf, _ = self.sdf(x_o + delta)
            gradients = torch.autograd.grad(
                sdf, x_o, torch.ones_like(sdf), create_graph=self.training
            )[0]
        return sdf[:, 0, 0], F.normalize(gradients[:, 0], dim=-1)
