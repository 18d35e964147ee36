"""The canonical SDF on a grid and its zero level set as a mesh near the reference surface."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from skimage import measure

from tadf_ros.model.model import TADFModel
from tadf_ros.model.scene import SceneNormalisation
from tadf_ros.torch_device import denormals_flushed


@torch.no_grad()
@denormals_flushed()
def canonical_sdf(
    model: TADFModel,
    normalisation: SceneNormalisation,
    device: torch.device,
    points_m: np.ndarray,
    chunk: int = 65536,
) -> np.ndarray:
    """SDF (metres) of the canonical surface at ``points_m`` (N, 3)."""
    was_training = model.training
    model.eval()
    normalised = torch.as_tensor(
        normalisation.to_normalised(points_m), dtype=torch.float32, device=device
    )
    values = [
        model.sdf(normalised[i : i + chunk])[0][:, 0] for i in range(0, len(normalised), chunk)
    ]
    model.train(was_training)
    return torch.cat(values).cpu().numpy() * normalisation.scale


def reference_mesh(
    model: TADFModel,
    normalisation: SceneNormalisation,
    device: torch.device,
    reference_points_m: np.ndarray,
    resolution: int = 64,
    max_distance_m: float = 0.002,
) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the canonical SDF around the reference points; only the part
    within ``max_distance_m`` of them is kept. Vertices in metres, faces (F, 3)."""
    points = reference_points_m[np.isfinite(reference_points_m).all(axis=1)]
    # percentiles: a few stray depths (stereo outliers far behind the tissue) would stretch
    # the grid and leave a handful of cells on the tissue
    low, high = np.percentile(points, [1, 99], axis=0)
    pad = 0.05 * (high - low).max()
    axes = [np.linspace(low[i] - pad, high[i] + pad, resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    volume = canonical_sdf(model, normalisation, device, grid).reshape(
        resolution, resolution, resolution
    )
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
