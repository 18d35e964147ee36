"""Pictures written by the evaluation and the demo report."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _rotation(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Camera-frame (x right, y down, z forward) points seen from above and to the side."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    tilt = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return turn @ tilt


def render_mesh_png(
    path: Path | str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colours: np.ndarray,
    elevation_deg: float = 40.0,
    azimuth_deg: float = 25.0,
    size_px: tuple[int, int] = (800, 600),
) -> None:
    """The mesh as a shaded surface seen obliquely (orthographic, painter's order), each face in
    the mean colour of its vertices (uint8 RGB) times a Lambert term, written as PNG."""
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot
    from matplotlib.collections import PolyCollection

    faces = faces[np.isfinite(vertices[faces]).all(axis=(1, 2))]
    figure = pyplot.figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
    axis = figure.add_axes((0, 0, 1, 1))
    axis.set_facecolor((0.12, 0.12, 0.12))
    axis.set_axis_off()
    if len(faces):
        centre = np.nanmedian(vertices[np.unique(faces)], axis=0)
        seen = (vertices - centre) @ _rotation(elevation_deg, azimuth_deg).T
        triangles = seen[faces]
        normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        shade = 0.3 + 0.7 * np.abs(normals[:, 2])
        colour = colours[faces].astype(np.float64).mean(axis=1) / 255.0 * shade[:, None]
        order = np.argsort(-triangles[:, :, 2].mean(axis=1))  # far faces first
        axis.add_collection(
            PolyCollection(
                triangles[order][:, :, :2],
                facecolors=np.clip(colour[order], 0, 1),
                edgecolors='none',
                antialiased=False,
            )
        )
        # framed on the bulk of the surface: a few faces thrown far (depth outliers at an
        # edge) must not shrink it to a dot
        centres = triangles[..., :2].mean(axis=1)
        low, high = np.percentile(centres, 1, axis=0), np.percentile(centres, 99, axis=0)
        pad = 0.05 * (high - low).max()
        axis.set_xlim(low[0] - pad, high[0] + pad)
        axis.set_ylim(high[1] + pad, low[1] - pad)  # image rows grow downwards
        axis.set_aspect('equal')
    figure.savefig(path, dpi=100, facecolor=axis.get_facecolor())
    pyplot.close(figure)
