"""The deformation node's outputs in the contract's layouts, as CDR bytes."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from msg_adapters import array_to_pointcloud, mesh_marker_cdr, pack_rgb, serialize
from tadf_ros.colormap import viridis
from tadf_ros.visualise import deformed_mesh_colours

POINT_FIELDS = ('x', 'y', 'z', 'dx', 'dy', 'dz', 'magnitude', 'u0', 'v0', 'rgb')
POINT_DTYPE = np.dtype([(name, '<f4') for name in POINT_FIELDS])


def points_array(uv: np.ndarray, x_ref: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """One point per query point, NaN where unknown; rgb is viridis of |Δx| per frame."""
    points = np.zeros(len(uv), POINT_DTYPE)
    deformed = x_ref + delta
    magnitude = np.linalg.norm(delta, axis=1)
    for index, name in enumerate(('x', 'y', 'z')):
        points[name] = deformed[:, index]
        points['d' + name] = delta[:, index]
    points['magnitude'] = magnitude
    points['u0'], points['v0'] = uv[:, 0], uv[:, 1]
    points['rgb'] = pack_rgb(viridis(magnitude))
    return points


def points_cdr(uv: np.ndarray, x_ref: np.ndarray, delta: np.ndarray, stamp_ns: int,
               frame_id: str) -> bytes:
    return serialize(array_to_pointcloud(points_array(uv, x_ref, delta), stamp_ns=stamp_ns,
                                         frame_id=frame_id, is_dense=False))


class MeshColouring:
    """A reference mesh whose vertices take the displacement of their nearest query point
    (KD-tree built once per mesh, queried on all cores)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, x_ref: np.ndarray) -> None:
        self.vertices, self.faces = vertices, faces
        known = np.flatnonzero(np.isfinite(x_ref).all(axis=1))
        self._nearest = None
        if len(known) and len(vertices):
            _, nearest = cKDTree(x_ref[known]).query(vertices, workers=-1)
            self._nearest = known[nearest]

    def deformed(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Deformed vertices and their viridis colours (uint8) for one frame's Δx."""
        if self._nearest is None:
            vertex_delta = np.full(self.vertices.shape, np.nan)
        else:
            vertex_delta = delta[self._nearest]
        return deformed_mesh_colours(self.vertices, vertex_delta)

    def marker_cdr(self, delta: np.ndarray, stamp_ns: int, frame_id: str) -> bytes:
        vertices, colours = self.deformed(delta)
        return mesh_marker_cdr(vertices, self.faces, colours, stamp_ns=stamp_ns,
                               frame_id=frame_id, ns='deformation')
