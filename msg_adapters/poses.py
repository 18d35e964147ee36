"""geometry_msgs points and poses <-> numpy arrays."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import ROSBAGS, Flavour, header


def point_stamped_to_array(msg: Any) -> np.ndarray:
    """(3,) float64 of a geometry_msgs/PointStamped."""
    return np.array([msg.point.x, msg.point.y, msg.point.z], np.float64)


def pose_stamped_to_matrix(msg: Any) -> np.ndarray:
    """(4, 4) float64 transform of a geometry_msgs/PoseStamped (its frame <- the posed frame);
    a quaternion of zero or non-finite length is refused."""
    p, q = msg.pose.position, msg.pose.orientation
    quaternion = np.array([q.w, q.x, q.y, q.z], np.float64)
    translation = np.array([p.x, p.y, p.z], np.float64)
    norm = float(np.linalg.norm(quaternion))
    if not (np.isfinite(norm) and norm > 1e-6 and np.isfinite(translation).all()):
        raise MessageConversionError(
            f'pose has no valid orientation or position '
            f'(quaternion {quaternion.tolist()}, position '
            f'{translation.tolist()})'
        )
    from scipy.spatial.transform import Rotation

    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_quat(np.roll(quaternion, -1)).as_matrix()
    matrix[:3, 3] = translation
    return matrix


def matrix_to_pose_stamped(
    matrix: np.ndarray, *, stamp_ns: int, frame_id: str, flavour: Flavour = ROSBAGS
) -> Any:
    """A geometry_msgs/PoseStamped of a (4, 4) rigid transform (rotation part orthonormal)."""
    rotation, translation = np.asarray(matrix, np.float64)[:3, :3], np.asarray(matrix)[:3, 3]
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    position = flavour.new(
        'geometry_msgs/msg/Point',
        x=float(translation[0]),
        y=float(translation[1]),
        z=float(translation[2]),
    )
    orientation = flavour.new(
        'geometry_msgs/msg/Quaternion', x=float(x), y=float(y), z=float(z), w=float(w)
    )
    return flavour.new(
        'geometry_msgs/msg/PoseStamped',
        header=header(flavour, stamp_ns, frame_id),
        pose=flavour.new('geometry_msgs/msg/Pose', position=position, orientation=orientation),
    )
