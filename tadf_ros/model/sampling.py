"""NeuS volume rendering of the deformable scene with depth-guided sampling."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from tadf_ros.model.config import RendererConfig


@dataclass
class RenderOutput:
    color: torch.Tensor  # (R, 3)
    depth: torch.Tensor  # (R,) normalised ray parameter (z / scale)
    opacity: torch.Tensor  # (R,)
    gradients: torch.Tensor  # (R, S, 3) ∇ sdf w.r.t. x_o


def sample_depths(
    depth_prior: torch.Tensor,
    near: float,
    far: float,
    config: RendererConfig,
    generator: torch.Generator | None,
    randomise: bool,
) -> torch.Tensor:
    """(R, S) sorted ray parameters: stratified uniform samples plus a band around the prior."""
    rays = depth_prior.shape[0]
    device = depth_prior.device
    uniform_count, band_count = config.samples_uniform, config.samples_near_surface

    def strata(count: int) -> torch.Tensor:
        offsets = (
            torch.rand(rays, count, device=device, generator=generator)
            if randomise
            else torch.full((rays, count), 0.5, device=device)
        )
        return (torch.arange(count, device=device) + offsets) / count

    uniform = near + (far - near) * strata(uniform_count)
    has_prior = torch.isfinite(depth_prior)
    centre = torch.where(has_prior, depth_prior, torch.full_like(depth_prior, (near + far) / 2))
    half_width = torch.where(
        has_prior,
        torch.full_like(depth_prior, config.surface_band),
        torch.full_like(depth_prior, (far - near) / 2),
    )
    band = centre[:, None] + half_width[:, None] * (2 * strata(band_count) - 1)
    return torch.sort(torch.cat([uniform, band.clamp(near, far)], dim=1), dim=1).values


def neus_weights(
    sdf: torch.Tensor,
    gradients: torch.Tensor,
    directions: torch.Tensor,
    depths: torch.Tensor,
    inverse_std: torch.Tensor,
) -> torch.Tensor:
    """NeuS unbiased weights (R, S) from SDF samples along rays."""
    distances = depths[:, 1:] - depths[:, :-1]
    distances = torch.cat([distances, distances[:, -1:]], dim=1) * directions.norm(
        dim=-1, keepdim=True
    )
    unit = F.normalize(directions, dim=-1)
    true_cos = (gradients * unit[:, None]).sum(-1)
    iter_cos = -F.relu(-true_cos)
    estimated_next = sdf + iter_cos * distances * 0.5
    estimated_previous = sdf - iter_cos * distances * 0.5
    previous_cdf = torch.sigmoid(estimated_previous * inverse_std)
    next_cdf = torch.sigmoid(estimated_next * inverse_std)
    alpha = ((previous_cdf - next_cdf + 1e-5) / (previous_cdf + 1e-5)).clamp(0.0, 1.0)
    transmittance = torch.cumprod(
        torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-7], dim=1), dim=1
    )[:, :-1]
    return alpha * transmittance
