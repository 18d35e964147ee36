"""geometry_msgs points and poses <-> numpy arrays."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.flavours import ROSBAGS, Flavour, header


def point_stamped_to_array(msg: Any) -> np.ndarray:
    """(3,) float64 of a geometry_msgs/PointStamped."""
    return np.array([msg.point.x, msg.point.y, msg.point.z], np.float64)


def positions_to_pose_array(positions: np.ndarray, *, stamp_ns: int, frame_id: str,
                            flavour: Flavour = ROSBAGS) -> Any:
    """A geometry_msgs/PoseArray with one pose per row of ``positions`` (M, 3), identity
    orientation; NaN rows stay NaN."""
    poses = [flavour.new('geometry_msgs/msg/Pose',
                         position=flavour.new('geometry_msgs/msg/Point', x=float(x), y=float(y),
                                              z=float(z)),
                         orientation=flavour.new('geometry_msgs/msg/Quaternion', x=0.0, y=0.0,
                                                 z=0.0, w=1.0))
             for x, y, z in np.asarray(positions, np.float64).reshape(-1, 3)]
    return flavour.new('geometry_msgs/msg/PoseArray', header=header(flavour, stamp_ns, frame_id),
                       poses=poses)


def pose_array_to_positions(msg: Any) -> np.ndarray:
    """(M, 3) float64 positions of a geometry_msgs/PoseArray."""
    return np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses],
                    np.float64).reshape(-1, 3)
