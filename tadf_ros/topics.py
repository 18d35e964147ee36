"""Topic names of the interface contract (relative; the converter writes them under /endoscope)."""

DEFAULT_NAMESPACE = '/endoscope'

LEFT_IMAGE = 'left/image_rect'
LEFT_CAMERA_INFO = 'left/camera_info'
RIGHT_IMAGE = 'right/image_rect'
RIGHT_CAMERA_INFO = 'right/camera_info'
DEPTH_IMAGE = 'depth/image'
MASK_IMAGE = 'mask/image'

TRACKING_DISPLACEMENT = 'tracking/displacement'
TRACKING_KEYPOINTS = 'tracking/keypoints'
TRACKING_HEATMAP = 'tracking/heatmap'

DEFORMATION_POINTS = 'deformation/points'
DEFORMATION_MESH = 'deformation/mesh'
DIAGNOSTICS = '/diagnostics'

LEFT_FRAME_ID = 'endoscope_left_optical_frame'
RIGHT_FRAME_ID = 'endoscope_right_optical_frame'


def in_namespace(namespace: str, topic: str) -> str:
    """'/endoscope' + 'left/image_rect' -> '/endoscope/left/image_rect'."""
    if topic.startswith('/'):
        return topic
    return f'{namespace.rstrip("/")}/{topic}' if namespace not in ('', '/') else f'/{topic}'
