"""The deformation node's outputs in the contract's layouts, as CDR bytes."""

from __future__ import annotations

import numpy as np

from msg_adapters import array_to_pointcloud, mesh_marker_cdr, pack_rgb, serialize
from tadf_ros.contract import POINT_FIELDS
from tadf_ros.geometry.colormap import viridis
from tadf_ros.geometry.mesh import MeshColouring

POINT_DTYPE = np.dtype([(name, '<f4') for name in POINT_FIELDS])


def points_array(
    uv: np.ndarray, x_ref: np.ndarray, delta: np.ndarray, sigma: np.ndarray
) -> np.ndarray:
    """One point per query point, NaN where unknown; rgb is viridis of |Δx| per frame, sigma
    each point's expected position error (m)."""
    points = np.zeros(len(uv), POINT_DTYPE)
    deformed = x_ref + delta
    magnitude = np.linalg.norm(delta, axis=1)
    for index, name in enumerate(('x', 'y', 'z')):
        points[name] = deformed[:, index]
        points['d' + name] = delta[:, index]
    points['magnitude'] = magnitude
    points['u0'], points['v0'] = uv[:, 0], uv[:, 1]
    points['rgb'] = pack_rgb(viridis(magnitude))
    points['sigma'] = np.where(np.isfinite(magnitude), sigma, np.nan)
    return points


def points_cdr(
    uv: np.ndarray,
    x_ref: np.ndarray,
    delta: np.ndarray,
    sigma: np.ndarray,
    stamp_ns: int,
    frame_id: str,
) -> bytes:
    return serialize(
        array_to_pointcloud(
            points_array(uv, x_ref, delta, sigma),
            stamp_ns=stamp_ns,
            frame_id=frame_id,
            is_dense=False,
        )
    )


def mesh_cdr(
    mesh: MeshColouring,
    delta: np.ndarray,
    stamp_ns: int,
    frame_id: str,
    camera_motion: np.ndarray | None = None,
) -> bytes:
    """The deformation/mesh Marker of one frame's Δx (and the camera's motion since the
    reference, when known)."""
    vertices, colours = mesh.deformed(delta, camera_motion)
    return mesh_marker_cdr(
        vertices, mesh.faces, colours, stamp_ns=stamp_ns, frame_id=frame_id, ns='deformation'
    )
