"""numpy <-> ROS 2 message conversion for rclpy and rosbags messages alike; no ROS logic."""

from msg_adapters.camera_info import (
    camera_info_to_intrinsics,
    camera_info_to_raw_camera,
    intrinsics_to_camera_info,
    raw_camera_to_camera_info,
)
from msg_adapters.compressed import (
    array_to_compressed_image,
    compressed_depth_to_depth_m,
    compressed_image_to_mask,
    compressed_image_to_rgb8,
    depth_to_compressed_depth,
)
from msg_adapters.errors import MessageConversionError
from msg_adapters.flavours import (
    RCLPY,
    ROSBAGS,
    deserialize,
    header,
    msgtype_of,
    serialize,
    stamp_ns,
)
from msg_adapters.image import (
    array_to_image,
    image_to_array,
    image_to_depth_m,
    image_to_mask,
    image_to_rgb8,
)
from msg_adapters.marker import (
    MarkerMesh,
    clear_targets_markers,
    marker_to_mesh,
    mesh_from_marker_cdr,
    mesh_marker,
    mesh_marker_cdr,
    target_markers,
    target_positions,
)
from msg_adapters.pointcloud import array_to_pointcloud, pack_rgb, pointcloud_to_array, unpack_rgb
from msg_adapters.poses import (
    matrix_to_pose_stamped,
    point_stamped_to_array,
    pose_stamped_to_matrix,
)
from msg_adapters.transports import any_image_to_depth_m, any_image_to_mask, any_image_to_rgb8

__all__ = [
    'RCLPY',
    'ROSBAGS',
    'MarkerMesh',
    'MessageConversionError',
    'any_image_to_depth_m',
    'any_image_to_mask',
    'any_image_to_rgb8',
    'array_to_compressed_image',
    'array_to_image',
    'array_to_pointcloud',
    'camera_info_to_intrinsics',
    'camera_info_to_raw_camera',
    'compressed_depth_to_depth_m',
    'compressed_image_to_mask',
    'compressed_image_to_rgb8',
    'depth_to_compressed_depth',
    'deserialize',
    'header',
    'image_to_array',
    'image_to_depth_m',
    'image_to_mask',
    'image_to_rgb8',
    'intrinsics_to_camera_info',
    'marker_to_mesh',
    'mesh_from_marker_cdr',
    'mesh_marker',
    'mesh_marker_cdr',
    'msgtype_of',
    'pack_rgb',
    'point_stamped_to_array',
    'pointcloud_to_array',
    'matrix_to_pose_stamped',
    'pose_stamped_to_matrix',
    'raw_camera_to_camera_info',
    'clear_targets_markers',
    'serialize',
    'stamp_ns',
    'target_markers',
    'target_positions',
    'unpack_rgb',
]
