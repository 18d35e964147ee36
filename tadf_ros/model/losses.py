"""The training losses of TADF / EndoSurf, each weighted by an explicit LossConfig."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from tadf_ros.model.config import LossConfig
from tadf_ros.model.frame_buffer import TrackPairs
from tadf_ros.model.model import RayBatch, TADFModel
from tadf_ros.model.scene import TrackLookup

LOSS_NAMES = ('color', 'depth', 'eikonal', 'sdf_surface', 'angle', 'track')


def track_loss(model: TADFModel, pairs: TrackPairs, rays: RayBatch) -> torch.Tensor:
    """L1 distance (normalised) between the canonical points of a reference point and of
    where the tracks put it in a later frame: Ψ_d must map the direct estimate onto one point.
    A tracked pixel without measured depth is taken at the depth the model gives the point."""
    x_now = pairs.x_now
    unmeasured = ~torch.isfinite(x_now).all(-1)
    if rays.lookup is None:
        raise ValueError('the track loss needs the rays of a buffer with displacement fields')
    if unmeasured.any():
        x_now = x_now.clone()
        x_now[unmeasured] = _on_tracked_ray_at_model_depth(model, pairs, rays.lookup, unmeasured)
    x_now, x_ref = x_now[:, None], pairs.x_ref[:, None]
    canonical_now = x_now + model.delta_x(x_now, pairs.time[:, None], pairs.frame, rays.lookup)
    canonical_ref = x_ref + model.delta_x(
        x_ref, torch.zeros_like(pairs.time)[:, None], pairs.frame, None
    )
    return (canonical_now - canonical_ref).abs().sum(-1).mean()


@torch.no_grad()
def _on_tracked_ray_at_model_depth(
    model: TADFModel,
    pairs: TrackPairs,
    lookup: TrackLookup,
    rows: torch.Tensor,
    iterations: int = 4,
) -> torch.Tensor:
    """The points of the tracked pixels' rays at the depth of where the model moves the
    reference points ``rows`` by their frame's time (TADFModel.moved)."""
    x = model.moved(
        pairs.x_ref[rows][:, None], pairs.time[rows][:, None], pairs.frame[rows], lookup, iterations
    )
    depth = (x[:, 0] - pairs.origin)[:, 2:]
    return pairs.origin + depth * pairs.direction_now[rows]


def training_losses(
    model: TADFModel,
    rays: RayBatch,
    near: float,
    far: float,
    weights: LossConfig,
    generator: torch.Generator | None,
    noise_fraction: float,
    pairs: TrackPairs | None = None,
) -> dict[str, torch.Tensor]:
    """Colour L1, depth L1, eikonal, SDF = 0 at observed surface points, the angle between
    surface normals and the view and, with ``pairs``, the track loss; ``total`` is their sum
    weighted by ``weights``."""
    output = model.render(
        rays, near, far, randomise=True, generator=generator, noise_fraction=noise_fraction
    )
    if rays.color is None:
        raise ValueError('training rays carry their observed colour')
    known = torch.isfinite(rays.depth)
    losses = {'color': (output.color - rays.color).abs().mean()}
    zero = output.color.sum() * 0
    losses['depth'] = (
        (output.depth[known] - rays.depth[known]).abs().mean() if known.any() else zero
    )
    losses['eikonal'] = ((output.gradients.norm(dim=-1) - 1) ** 2).mean()
    if known.any():
        sdf, normals = model.surface_sdf(rays, noise_fraction, generator)
        view = F.normalize(rays.directions[known], dim=-1)
        losses['sdf_surface'] = sdf.abs().mean()
        losses['angle'] = F.relu((normals * view).sum(-1)).mean()
    else:
        losses['sdf_surface'] = losses['angle'] = zero
    losses['track'] = track_loss(model, pairs, rays) if pairs is not None else zero
    losses['total'] = sum(getattr(weights, name) * losses[name] for name in LOSS_NAMES)
    return losses
