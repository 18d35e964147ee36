"""The tracker's output messages in the contract's layouts, as CDR bytes."""

from __future__ import annotations

import cv2
import numpy as np

from msg_adapters import (
    array_to_compressed_image,
    array_to_image,
    array_to_pointcloud,
    serialize,
)
from tadf_ros.contract import KEYPOINT_FIELDS
from tadf_ros.geometry.colormap import heatmap_overlay
from tadf_ros.tracking.grid_tracker import TrackingResult

KEYPOINT_DTYPE = np.dtype([(name, '<f4') for name in KEYPOINT_FIELDS])


def keypoint_array(result: TrackingResult) -> np.ndarray:
    points = np.zeros(len(result.points), KEYPOINT_DTYPE)
    points['u0'], points['v0'] = result.reference_points[:, 0], result.reference_points[:, 1]
    points['u'], points['v'] = result.points[:, 0], result.points[:, 1]
    points['visibility'] = result.visible.astype(np.float32)
    points['confidence'] = result.confidence
    return points


def displacement_cdr(result: TrackingResult, stamp_ns: int, frame_id: str) -> bytes:
    return serialize(
        array_to_image(result.dense_displacement, '32FC2', stamp_ns=stamp_ns, frame_id=frame_id)
    )


def keypoints_cdr(result: TrackingResult, stamp_ns: int, frame_id: str) -> bytes:
    return serialize(
        array_to_pointcloud(keypoint_array(result), stamp_ns=stamp_ns, frame_id=frame_id)
    )


def heatmap_cdrs(
    result: TrackingResult, rgb: np.ndarray, stamp_ns: int, frame_id: str
) -> tuple[bytes, bytes]:
    """The heatmap as a raw rgb8 Image and as a jpeg CompressedImage (CDR bytes)."""
    field = result.dense_displacement
    overlay = heatmap_overlay(rgb, cv2.magnitude(field[..., 0].copy(), field[..., 1].copy()))
    return (
        serialize(array_to_image(overlay, 'rgb8', stamp_ns=stamp_ns, frame_id=frame_id)),
        serialize(array_to_compressed_image(overlay, 'jpeg', stamp_ns=stamp_ns, frame_id=frame_id)),
    )
