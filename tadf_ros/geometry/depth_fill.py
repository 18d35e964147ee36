"""Small holes in a depth map (specular highlights, stereo mismatches) filled from their rim.

A hole is a connected region of invalid pixels. It is filled only when none of its pixels is
farther than ``max_hole_px`` from valid depth, so that wide regions without measurement (the
border the right camera never sees, an instrument's shadow) stay invalid rather than being
extrapolated. A filled pixel takes the Gaussian-weighted mean of the valid depth around it
(normalised convolution: invalid pixels weigh nothing), so its value comes from the hole's rim.
"""

from __future__ import annotations

import cv2
import numpy as np

from tadf_ros.errors import ConfigError

DEFAULT_MAX_HOLE_PX = 8.0
LARGEST_MAX_HOLE_PX = 64.0  # the largest setting the node and tadf-eval accept


def _fill_sources(depth_m: np.ndarray, excluded: np.ndarray | None) -> np.ndarray:
    """(H, W) bool: the pixels whose depth may fill a hole (measured, not excluded)."""
    source = np.isfinite(depth_m) & (depth_m > 0)
    return source if excluded is None else source & ~excluded


def fillable_holes(
    depth_m: np.ndarray, max_hole_px: float, excluded: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) bool: the invalid pixels (not ``excluded``) of holes whose every pixel lies
    within ``max_hole_px`` of valid depth."""
    source = _fill_sources(depth_m, excluded)
    invalid = ~source if excluded is None else ~source & ~excluded
    if max_hole_px <= 0 or not invalid.any() or not source.any():
        return np.zeros(depth_m.shape, bool)
    distance = cv2.distanceTransform((~source).astype(np.uint8), cv2.DIST_L2, 3)
    count, labels = cv2.connectedComponents(invalid.astype(np.uint8), connectivity=8)
    farthest = np.zeros(count, np.float32)
    np.maximum.at(farthest, labels[invalid], distance[invalid])
    small = farthest <= max_hole_px
    small[0] = False  # label 0: the pixels that are not holes
    return small[labels]


def fill_depth_holes(
    depth_m: np.ndarray, max_hole_px: float, excluded: np.ndarray | None = None
) -> np.ndarray:
    """A float32 copy of ``depth_m`` (H, W metres, NaN or <= 0 invalid) with its small holes
    filled; ``excluded`` pixels (instruments) are neither filled nor used to fill."""
    if max_hole_px < 0:
        raise ConfigError(f'max_hole_px must be >= 0, got {max_hole_px}')
    depth = np.array(depth_m, np.float32)
    holes = fillable_holes(depth, max_hole_px, excluded)
    if not holes.any():
        return depth
    source = _fill_sources(depth, excluded)
    radius = int(np.ceil(max_hole_px)) + 1
    size, sigma = (2 * radius + 1, 2 * radius + 1), radius / 2
    weight = cv2.GaussianBlur(source.astype(np.float32), size, sigma)
    total = cv2.GaussianBlur(np.where(source, depth, 0).astype(np.float32), size, sigma)
    reached = holes & (weight > 1e-6)
    depth[reached] = total[reached] / weight[reached]
    return depth
