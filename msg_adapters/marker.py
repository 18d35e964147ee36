"""visualization_msgs/Marker TRIANGLE_LIST meshes with one colour per vertex.

``mesh_marker`` builds a message object of either flavour; ``mesh_marker_cdr`` writes the same
message directly as CDR bytes from numpy buffers (for large meshes: publish the bytes raw), and
``mesh_from_marker_cdr`` reads them back without building a Point object per vertex.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.cdr import CdrReader, CdrWriter
from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header

SPHERE = 2
TRIANGLE_LIST = 11
ADD = 0
DELETE = 2
DELETEALL = 3
TARGET_NAMESPACE = 'targets'
TARGET_DIAMETER_M = 0.003
TARGET_RGBA = (1.0, 0.2, 0.2, 1.0)


@dataclass(frozen=True)
class MarkerMesh:
    """A triangle list: ``points`` (3M, 3) metres, ``colors`` (3M, 4) RGBA in [0, 1]."""

    stamp_ns: int
    frame_id: str
    ns: str
    marker_id: int
    points: np.ndarray
    colors: np.ndarray


def triangle_list(
    vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Flatten an indexed mesh into TRIANGLE_LIST points and per-point RGBA floats.

    ``vertex_colors`` are (V, 3) or (V, 4), uint8 (0..255) or float (0..1); alpha is set to 1.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    vertex_colors = np.asarray(vertex_colors)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MessageConversionError(f'vertices must be (V, 3), got {vertices.shape}')
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MessageConversionError(f'faces must be (F, 3), got {faces.shape}')
    if vertex_colors.shape[0] != vertices.shape[0] or vertex_colors.shape[1] not in (3, 4):
        raise MessageConversionError(
            f'vertex_colors must be (V, 3|4) with V = {len(vertices)}, got {vertex_colors.shape}'
        )
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise MessageConversionError('faces index vertices that do not exist')
    rgb = vertex_colors[:, :3].astype(np.float32)
    if vertex_colors.dtype == np.uint8:
        rgb /= 255.0
    rgba = np.concatenate([rgb, np.ones((len(rgb), 1), np.float32)], axis=1)
    flat = faces.reshape(-1)
    return vertices[flat], rgba[flat]


def _color(flavour: Flavour, rgba: tuple[float, float, float, float]) -> Any:
    return flavour.new('std_msgs/msg/ColorRGBA', r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(flavour: Flavour, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    """A geometry_msgs/Pose at (x, y, z) with the identity orientation (w = 1)."""
    new = flavour.new
    return new(
        'geometry_msgs/msg/Pose',
        position=new('geometry_msgs/msg/Point', x=x, y=y, z=z),
        orientation=new('geometry_msgs/msg/Quaternion', x=0.0, y=0.0, z=0.0, w=1.0),
    )


def mesh_marker(
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str,
    ns: str = 'deformation',
    marker_id: int = 0,
    flavour: Flavour = ROSBAGS,
) -> Any:
    """A Marker message object (slow for large meshes: prefer mesh_marker_cdr)."""
    points, colors = triangle_list(vertices, faces, vertex_colors)
    new = flavour.new
    return new(
        'visualization_msgs/msg/Marker',
        header=header(flavour, stamp_ns, frame_id),
        ns=ns,
        id=marker_id,
        type=TRIANGLE_LIST,
        action=ADD,
        pose=_pose(flavour),
        scale=new('geometry_msgs/msg/Vector3', x=1.0, y=1.0, z=1.0),
        color=_color(flavour, (1.0, 1.0, 1.0, 1.0)),
        points=[
            new('geometry_msgs/msg/Point', x=float(x), y=float(y), z=float(z)) for x, y, z in points
        ],
        colors=[_color(flavour, tuple(float(c) for c in rgba)) for rgba in colors],
    )


def mesh_marker_cdr(
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str,
    ns: str = 'deformation',
    marker_id: int = 0,
) -> bytes:
    """The CDR bytes of the same Marker as mesh_marker, built from numpy buffers."""
    points, colors = triangle_list(vertices, faces, vertex_colors)
    if stamp_ns < 0:
        raise MessageConversionError(f'negative stamp {stamp_ns} ns')
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    writer = CdrWriter()
    writer.scalar('i', sec)
    writer.scalar('I', nanosec)
    writer.string(frame_id)
    writer.string(ns)
    for value in (marker_id, TRIANGLE_LIST, ADD):
        writer.scalar('i', value)
    writer.array(np.array([0, 0, 0, 0, 0, 0, 1.0]), np.float64)  # pose
    writer.array(np.ones(3), np.float64)  # scale
    writer.array(np.ones(4), np.float32)  # color
    writer.scalar('i', 0)  # lifetime
    writer.scalar('I', 0)
    writer.scalar('?', False)  # frame_locked
    writer.sequence(points, np.float64, len(points))
    writer.sequence(colors, np.float32, len(colors))
    writer.string('')  # texture_resource
    writer.scalar('i', 0)  # texture.header
    writer.scalar('I', 0)
    writer.string('')
    writer.string('')  # texture.format
    writer.sequence(np.zeros(0), np.uint8, 0)  # texture.data
    writer.sequence(np.zeros(0), np.float32, 0)  # uv_coordinates
    writer.string('')  # text
    writer.string('')  # mesh_resource
    writer.string('')  # mesh_file.filename
    writer.sequence(np.zeros(0), np.uint8, 0)  # mesh_file.data
    writer.scalar('?', False)  # mesh_use_embedded_materials
    return writer.getvalue()


def mesh_from_marker_cdr(data: bytes | memoryview) -> MarkerMesh:
    """Read a TRIANGLE_LIST Marker's header, points and colours from its CDR bytes."""
    reader = CdrReader(data)
    sec, nanosec = reader.scalar('i'), reader.scalar('I')
    frame_id = reader.string()
    ns = reader.string()
    marker_id, marker_type = reader.scalar('i'), reader.scalar('i')
    if marker_type != TRIANGLE_LIST:
        raise MessageConversionError(f'marker type {marker_type} is not TRIANGLE_LIST')
    reader.scalar('i')  # action
    reader.array(np.float64, 7 + 3)  # pose, scale
    reader.array(np.float32, 4)  # color
    reader.scalar('i')
    reader.scalar('I')
    reader.scalar('?')
    points = reader.sequence(np.float64, 3)
    colors = reader.sequence(np.float32, 4)
    return MarkerMesh(
        stamp_ns=int(sec) * 1_000_000_000 + int(nanosec),
        frame_id=frame_id,
        ns=ns,
        marker_id=int(marker_id),
        points=points,
        colors=colors,
    )


def marker_to_mesh(msg: Any) -> MarkerMesh:
    """Points and colours of a TRIANGLE_LIST Marker object of either flavour."""
    if int(msg.type) != TRIANGLE_LIST:
        raise MessageConversionError(f'marker type {msg.type} is not TRIANGLE_LIST')
    points = np.array([(p.x, p.y, p.z) for p in msg.points], dtype=np.float64).reshape(-1, 3)
    colors = np.array([(c.r, c.g, c.b, c.a) for c in msg.colors], dtype=np.float32).reshape(-1, 4)
    stamp = msg.header.stamp
    return MarkerMesh(
        stamp_ns=int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        frame_id=msg.header.frame_id,
        ns=msg.ns,
        marker_id=int(msg.id),
        points=points,
        colors=colors,
    )


def target_markers(
    positions: np.ndarray, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """A visualization_msgs/MarkerArray with one SPHERE per row of ``positions`` (M, 3): id =
    the row, ns 'targets'; a row that is not finite is sent as DELETE with a zero pose (no NaN
    or inf in any field)."""
    new = flavour.new
    markers = []
    for index, position in enumerate(np.asarray(positions, np.float64).reshape(-1, 3)):
        known = bool(np.isfinite(position).all())
        x, y, z = (float(value) for value in position) if known else (0.0, 0.0, 0.0)
        markers.append(
            new(
                'visualization_msgs/msg/Marker',
                header=header(flavour, stamp_ns, frame_id),
                ns=TARGET_NAMESPACE,
                id=index,
                type=SPHERE,
                action=ADD if known else DELETE,
                pose=_pose(flavour, x, y, z),
                scale=new(
                    'geometry_msgs/msg/Vector3',
                    x=TARGET_DIAMETER_M,
                    y=TARGET_DIAMETER_M,
                    z=TARGET_DIAMETER_M,
                ),
                color=_color(flavour, TARGET_RGBA),
            )
        )
    return new('visualization_msgs/msg/MarkerArray', markers=markers)


def clear_targets_markers(*, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS) -> Any:
    """A MarkerArray with one DELETEALL marker of the 'targets' namespace."""
    new = flavour.new
    return new(
        'visualization_msgs/msg/MarkerArray',
        markers=[
            new(
                'visualization_msgs/msg/Marker',
                header=header(flavour, stamp_ns, frame_id),
                ns=TARGET_NAMESPACE,
                id=0,
                action=DELETEALL,
                pose=_pose(flavour),
            )
        ],
    )


def target_positions(msg: Any) -> dict[int, np.ndarray | None]:
    """id -> (3,) position of a targets MarkerArray's ADD markers, None for DELETE ones."""
    return {
        int(marker.id): (
            np.array(
                [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z], np.float64
            )
            if int(marker.action) == ADD
            else None
        )
        for marker in msg.markers
    }
