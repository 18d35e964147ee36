"""The fixed surface of ../shared/CONTRACT.md that code needs: topic and stream names, frame
ids, output point fields and the bag stamp rule."""

DEFAULT_NAMESPACE = '/endoscope'

LEFT_IMAGE = 'left/image_rect'
LEFT_CAMERA_INFO = 'left/camera_info'
RIGHT_IMAGE = 'right/image_rect'
RIGHT_CAMERA_INFO = 'right/camera_info'
DEPTH_IMAGE = 'depth/image'
MASK_IMAGE = 'mask/image'
CAMERA_POSE = 'camera/pose'

TRACKING_DISPLACEMENT = 'tracking/displacement'
TRACKING_KEYPOINTS = 'tracking/keypoints'
TRACKING_HEATMAP = 'tracking/heatmap'
TRACKING_HEATMAP_COMPRESSED = 'tracking/heatmap/compressed'
TRACKING_REFERENCE = 'tracking/reference'

DEFORMATION_POINTS = 'deformation/points'
DEFORMATION_MESH = 'deformation/mesh'
DEFORMATION_TARGETS = 'deformation/targets'
DEFORMATION_TARGETS_ADD = 'deformation/targets/add'
DIAGNOSTICS = '/diagnostics'

LEFT_FRAME_ID = 'endoscope_left_optical_frame'
RIGHT_FRAME_ID = 'endoscope_right_optical_frame'


def in_namespace(namespace: str, topic: str) -> str:
    """'/endoscope' + 'left/image_rect' -> '/endoscope/left/image_rect'."""
    if topic.startswith('/'):
        return topic
    return f'{namespace.rstrip("/")}/{topic}' if namespace not in ('', '/') else f'/{topic}'


# stream name -> (contract topic, message type)
STREAMS = {
    'image': (LEFT_IMAGE, 'sensor_msgs/msg/Image'),
    'camera_info': (LEFT_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo'),
    'depth': (DEPTH_IMAGE, 'sensor_msgs/msg/Image'),
    'mask': (MASK_IMAGE, 'sensor_msgs/msg/Image'),
    'right_image': (RIGHT_IMAGE, 'sensor_msgs/msg/Image'),
    'right_camera_info': (RIGHT_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo'),
    'keypoints': (TRACKING_KEYPOINTS, 'sensor_msgs/msg/PointCloud2'),
    'camera_pose': (CAMERA_POSE, 'geometry_msgs/msg/PoseStamped'),
}

# image_transport: transport -> suffix of the base topic; every non-raw one is a CompressedImage
TRANSPORT_SUFFIXES = {'raw': '', 'compressed': '/compressed', 'compressedDepth': '/compressedDepth'}
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
# stream -> the transport parameter that picks its topic, and the transports it may take
TRANSPORT_PARAMETER = {
    'image': 'transport.image',
    'right_image': 'transport.image',
    'mask': 'transport.mask',
    'depth': 'transport.depth',
}
TRANSPORTS = {
    'transport.image': ('raw', 'compressed'),
    'transport.mask': ('raw', 'compressed'),
    'transport.depth': ('raw', 'compressedDepth'),
}


def stream_topic(stream: str, transport: str = 'raw') -> tuple[str, str]:
    """(topic, message type) of ``stream`` carried by ``transport``: 'depth' with
    'compressedDepth' -> ('depth/image/compressedDepth', 'sensor_msgs/msg/CompressedImage')."""
    topic, msgtype = STREAMS[stream]
    if transport == 'raw':
        return topic, msgtype
    return topic + TRANSPORT_SUFFIXES[transport], COMPRESSED_IMAGE


# deformation/points and tracking/keypoints: float32 fields in this order
POINT_FIELDS = ('x', 'y', 'z', 'dx', 'dy', 'dz', 'magnitude', 'u0', 'v0', 'rgb', 'sigma')
KEYPOINT_FIELDS = ('u0', 'v0', 'u', 'v', 'visibility', 'confidence')


def frame_stamp_ns(index: int, fps: float, start_stamp_s: float) -> int:
    """The stamp of frame ``index`` of a converted sequence: start + index / fps."""
    return round(start_stamp_s * 1e9) + round(index * 1e9 / fps)
