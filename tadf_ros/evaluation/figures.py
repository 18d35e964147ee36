"""Pictures written by the evaluation and the demo report."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tadf_ros.camera import CameraIntrinsics


def render_points_png(path: Path | str, vertices: np.ndarray, colours: np.ndarray,
                      intrinsics: CameraIntrinsics, splat: int = 2) -> np.ndarray:
    """A preview of coloured vertices seen by the camera (nearest wins), written as PNG."""
    image = np.full((intrinsics.height, intrinsics.width, 3), 32, np.uint8)
    finite = np.isfinite(vertices).all(axis=1) & (vertices[:, 2] > 0)
    points, colours = vertices[finite], colours[finite]
    order = np.argsort(-points[:, 2])
    u = np.rint(intrinsics.fx * points[order, 0] / points[order, 2] + intrinsics.cx).astype(int)
    v = np.rint(intrinsics.fy * points[order, 1] / points[order, 2] + intrinsics.cy).astype(int)
    for du in range(splat):
        for dv in range(splat):
            inside = ((u + du >= 0) & (u + du < intrinsics.width) & (v + dv >= 0)
                      & (v + dv < intrinsics.height))
            image[v[inside] + dv, u[inside] + du] = colours[order][inside]
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return image
