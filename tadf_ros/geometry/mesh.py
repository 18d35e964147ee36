"""Meshes coloured by displacement: depth-map meshes, decimation, KD-tree matching, PLY export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.colormap import viridis
from tadf_ros.geometry.depth_smoothing import robust_local_depth
from tadf_ros.geometry.pinhole import sampled_depth_to_points


def depth_mesh(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    stride: int = 4,
    excluded: np.ndarray | None = None,
    max_jump: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh of the depth map sampled every ``stride`` px (metres, faces (F, 3)).

    A vertex takes the robust mean of the depths within ``stride`` px of its pixel (1 mm
    terraces and stereo noise would make the mesh spiky) and exists only where its pixel has
    depth.
    Triangles with an invalid corner, or whose corner depths differ by more than ``max_jump``
    of their depth (an occlusion edge), are left out.
    """
    depth = depth_m.astype(np.float32, copy=True)  # the precision of depth images; faster means
    if excluded is not None:
        depth[excluded] = np.nan
    pixel_rows, pixel_columns = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    points = sampled_depth_to_points(
        robust_local_depth(depth, pixel_rows, pixel_columns, stride), intrinsics, stride
    )
    rows, cols = points.shape[:2]
    vertices = points.reshape(-1, 3)
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b = index[:-1, :-1].reshape(-1), index[:-1, 1:].reshape(-1)
    c, d = index[1:, :-1].reshape(-1), index[1:, 1:].reshape(-1)
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    z = vertices[:, 2][faces]
    valid = np.isfinite(z).all(axis=1)
    spread = np.where(valid, z.max(axis=1) - z.min(axis=1), np.inf)
    faces = faces[valid & (spread <= max_jump * np.where(valid, z.min(axis=1), 1))]
    used = np.unique(faces)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def decimated(
    vertices: np.ndarray, faces: np.ndarray, max_triangles: int
) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with at most ``max_triangles`` faces, by vertex clustering: the vertices in one
    cell of a regular grid merge into their mean and faces that collapse are dropped; the cells
    grow by 20 % until the faces fit (so about 0.7 to 1 x ``max_triangles`` remain). A mesh that
    fits already is returned as it is."""
    if len(faces) <= max_triangles:
        return vertices, faces
    low = vertices.min(axis=0)
    extent = float((vertices.max(axis=0) - low).max())
    # from a grid finer than a regular mesh of max_triangles over the whole extent would have
    cell = 0.25 * extent / np.sqrt(max_triangles / 2)
    while True:
        cells = np.floor((vertices - low) / cell).astype(np.int64)
        size = cells.max(axis=0) + 1
        # one integer per cell, ordered as the cells' (x, y, z) rows would sort
        keys = (cells[:, 0] * size[1] + cells[:, 1]) * size[2] + cells[:, 2]
        _, cluster, counts = np.unique(keys, return_inverse=True, return_counts=True)
        merged = cluster.reshape(-1)[faces]
        merged = merged[
            (merged[:, 0] != merged[:, 1])
            & (merged[:, 1] != merged[:, 2])
            & (merged[:, 0] != merged[:, 2])
        ]
        if len(merged) <= max_triangles:
            sums = np.zeros((len(counts), 3))
            np.add.at(sums, cluster.reshape(-1), vertices)
            return sums / counts[:, None], merged
        cell *= 1.2


def deformed_mesh_colours(
    vertices: np.ndarray, vertex_delta: np.ndarray, vmax: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Deformed vertices (unknown displacement: left in place) and viridis colours (uint8)
    of |Δx|, normalised per frame (or to ``vmax``)."""
    magnitude = np.linalg.norm(vertex_delta, axis=1)
    deformed = vertices + np.nan_to_num(vertex_delta)
    return deformed, viridis(magnitude, vmax)


# the points a vertex's depth on the canonical surface is interpolated from
SURFACE_POINTS = 4


class MeshColouring:
    """A reference mesh whose vertices take the displacement of their nearest query point
    (KD-tree built once per mesh, queried on all cores)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, x_ref: np.ndarray) -> None:
        self.vertices, self.faces = vertices, faces
        self.built_vertices = vertices
        known = np.flatnonzero(np.isfinite(x_ref).all(axis=1))
        self._nearest = None
        self._surface: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if len(known) >= SURFACE_POINTS and len(vertices):
            distance, nearest = cKDTree(x_ref[known]).query(vertices, k=SURFACE_POINTS, workers=-1)
            self._nearest = known[nearest[:, 0]]
            weights = 1.0 / np.maximum(distance, 1e-6)
            rays = vertices / np.maximum(vertices[:, 2:3], 1e-9)
            self._surface = (known[nearest], weights / weights.sum(1, keepdims=True), rays)
        elif len(known) and len(vertices):
            _, nearest = cKDTree(x_ref[known]).query(vertices, workers=-1)
            self._nearest = known[nearest]

    def follow_surface(self, x_ref: np.ndarray) -> None:
        """Move the vertices onto the query points' canonical surface ``x_ref`` as it is refined
        (the fit's fusion): each along its ray (vertices are in the reference camera), at the
        inverse-distance mean depth of its nearest points; a vertex whose points are unknown
        keeps where it was built."""
        if self._surface is None:
            return
        points, weights, rays = self._surface
        depth = (weights * x_ref[points, 2]).sum(axis=1)
        known = np.isfinite(depth)
        self.vertices = np.where(known[:, None], rays * depth[:, None], self.built_vertices)

    def deformed(
        self, delta: np.ndarray, camera_motion: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Deformed vertices and their viridis colours (uint8) for one frame's Δx; with
        ``camera_motion`` (4 x 4, current camera <- reference camera) the vertices move with
        the camera first, and only Δx colours them."""
        if self._nearest is None:
            vertex_delta = np.full(self.vertices.shape, np.nan)
        else:
            vertex_delta = delta[self._nearest]
        vertices = self.vertices
        if camera_motion is not None:
            vertices = vertices @ camera_motion[:3, :3].T + camera_motion[:3, 3]
        return deformed_mesh_colours(vertices, vertex_delta)


def export_ply(
    path: Path | str, vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray
) -> None:
    """A binary PLY with 8-bit RGBA vertex colours."""
    import trimesh

    alpha = np.full((len(colours), 1), 255, np.uint8)
    mesh = trimesh.Trimesh(
        vertices=vertices,
        faces=faces,
        process=False,
        vertex_colors=np.concatenate([colours.astype(np.uint8), alpha], 1),
    )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    mesh.export(str(path), file_type='ply')
