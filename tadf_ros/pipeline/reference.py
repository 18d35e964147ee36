"""The reference of a deformation session: its points (pixels, 3D positions, which lie on an
instrument), depth, mesh and the live estimators built on them; made from a frame, or from
the extras of a checkpoint, which it writes too."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import CheckpointError, InputError
from tadf_ros.geometry.direct import NeighbourhoodCheck, reference_points
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.frame_fit import FrameFitter
from tadf_ros.geometry.mesh import MeshColouring, decimated, depth_mesh
from tadf_ros.geometry.pinhole import nearest_pixel
from tadf_ros.pipeline.input_frame import InputFrame

MeshSource = Literal['depth', 'sdf']


@dataclass(frozen=True)
class ReferenceOptions:
    """What of the session's configuration goes into a reference."""

    depth_radius_px: int  # reference points: the robust mean depth within this of the pixel
    mesh_stride_px: int  # spacing of the depth-map mesh vertices
    max_triangles: int  # of the published mesh
    max_neighbour_difference_m: float  # of the direct estimate's neighbourhood check
    fit: FitConfig | None  # the live fit's configuration (None: the direct estimate)


@dataclass
class Reference:
    stamp_ns: int
    frame_id: str
    shape: tuple[int, int]
    uv: np.ndarray  # (N, 2) reference pixels of the published points
    x_ref: np.ndarray  # (N, 3) metres, NaN without depth
    depth_m: np.ndarray  # (H, W) reference depth, NaN on excluded pixels
    excluded_points: np.ndarray  # (N,) on an excluded pixel (an instrument) of the reference
    neighbourhood: NeighbourhoodCheck  # of the direct estimate, over ``uv``
    fitter: FrameFitter | None = None  # the live fit (estimator 'fit')
    camera_pose: np.ndarray | None = None  # (4, 4) fixed frame <- reference camera
    # set by set_mesh before the reference is in use
    mesh: MeshColouring = field(init=False)
    published_mesh: MeshColouring = field(init=False)  # decimated to at most max_triangles
    mesh_source: MeshSource = field(init=False)

    def set_mesh(
        self, vertices: np.ndarray, faces: np.ndarray, max_triangles: int, source: MeshSource
    ) -> None:
        self.mesh = MeshColouring(vertices, faces, self.x_ref)
        small_vertices, small_faces = decimated(vertices, faces, max_triangles)
        self.published_mesh = (
            self.mesh
            if small_faces is faces
            else MeshColouring(small_vertices, small_faces, self.x_ref)
        )
        self.mesh_source = source

    def checkpoint_extras(self) -> dict[str, Any]:
        """What a checkpoint keeps of the reference (``from_checkpoint`` reads it back)."""
        return {
            'uv': self.uv,
            'x_ref': self.x_ref,
            'depth_m': self.depth_m,
            'excluded_points': self.excluded_points,
            'stamp_ns': self.stamp_ns,
            'frame_id': self.frame_id,
            'shape': list(self.shape),
            'mesh_vertices': self.mesh.vertices,
            'mesh_faces': self.mesh.faces,
            'mesh_source': self.mesh_source,
            **({'camera_pose': self.camera_pose} if self.camera_pose is not None else {}),
            **(
                {
                    'canonical_x_ref': self.fitter.x_ref,
                    'fused_frames': self.fitter.fused_frames,
                }
                if self.fitter is not None
                else {}
            ),
        }


def _estimators(
    uv: np.ndarray,
    x_ref: np.ndarray,
    depth_error_m: np.ndarray | None,
    excluded_points: np.ndarray,
    intrinsics: CameraIntrinsics,
    options: ReferenceOptions,
) -> tuple[NeighbourhoodCheck, FrameFitter | None]:
    fitter = None
    if options.fit is not None:
        fitter = FrameFitter(uv, x_ref, excluded_points, intrinsics, options.fit, depth_error_m)
    return NeighbourhoodCheck(uv, options.max_neighbour_difference_m), fitter


def reference_from_frame(frame: InputFrame, uv: np.ndarray, options: ReferenceOptions) -> Reference:
    """The frame as the reference of the points at pixels ``uv``; InputError where no point
    has depth."""
    intrinsics, (height, width) = frame.camera, frame.shape
    depth = frame.depth.copy()
    depth[frame.excluded] = np.nan
    x_ref = reference_points(uv, depth, intrinsics, depth_radius_px=options.depth_radius_px)
    if not np.isfinite(x_ref).all(axis=1).any():
        raise InputError('reference_invalid', 'no reference point has depth')
    column, row = nearest_pixel(uv, width, height)
    excluded_points = frame.excluded[row, column]
    reference = Reference(
        frame.stamp_ns,
        frame.frame_id,
        frame.shape,
        uv,
        x_ref,
        depth,
        excluded_points,
        *_estimators(uv, x_ref, frame.depth_error_m, excluded_points, intrinsics, options),
        frame.camera_pose,
    )
    vertices, faces = depth_mesh(depth, intrinsics, options.mesh_stride_px)
    reference.set_mesh(vertices, faces, options.max_triangles, 'depth')
    return reference


def reference_from_checkpoint(
    extras: dict[str, Any], path: Path, intrinsics: CameraIntrinsics, options: ReferenceOptions
) -> Reference:
    """The reference a deformation node's checkpoint at ``path`` keeps in its ``extras``;
    CheckpointError where they are not one."""
    if 'uv' not in extras:
        raise CheckpointError(f'{path} is not a deformation node checkpoint (no reference)')
    mesh_source = str(extras['mesh_source'])
    if mesh_source not in ('depth', 'sdf'):
        raise CheckpointError(f'{path} has an unknown mesh source {mesh_source!r}')
    uv, x_ref = np.asarray(extras['uv']), np.asarray(extras['x_ref'])
    depth_m = np.asarray(extras['depth_m'])
    # checkpoints written before instruments were kept out of the fill have no such rows
    excluded = np.asarray(extras.get('excluded_points', np.zeros(len(uv), bool)), bool)
    camera_pose = extras.get('camera_pose')
    reference = Reference(
        int(extras['stamp_ns']),
        str(extras['frame_id']),
        (int(extras['shape'][0]), int(extras['shape'][1])),
        uv,
        x_ref,
        depth_m,
        excluded,
        *_estimators(uv, x_ref, depth_m, excluded, intrinsics, options),
        None if camera_pose is None else np.asarray(camera_pose, np.float64),
    )
    reference.set_mesh(
        np.asarray(extras['mesh_vertices']),
        np.asarray(extras['mesh_faces']),
        options.max_triangles,
        'sdf' if mesh_source == 'sdf' else 'depth',
    )
    # the canonical positions as fused so far (checkpoints from before fusion have none)
    if reference.fitter is not None and 'canonical_x_ref' in extras:
        canonical = np.asarray(extras['canonical_x_ref'], np.float64)
        fused = np.asarray(extras['fused_frames'], np.float64)
        if canonical.shape != (len(uv), 3) or fused.shape != (len(uv),):
            raise CheckpointError(f'{path}: its canonical positions do not match its points')
        reference.fitter.x_ref, reference.fitter.fused_frames = canonical, fused
    return reference
