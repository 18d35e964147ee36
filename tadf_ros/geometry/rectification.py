"""Raw camera images made rectified, as image_proc makes them: the maps of OpenCV's
initUndistortRectifyMap from a CameraInfo's K, D, R and P, built once per calibration; and
the other way (a rectified image as the raw camera saw it), to write raw recordings."""

from __future__ import annotations

import cv2
import numpy as np

from tadf_ros.camera import FISHEYE_MODEL, RawCamera


class _Remapping:
    """Images moved through per-pixel maps (``map_u``, ``map_v``: where each output pixel lies
    in the input image): colour bicubically (a bilinear resampling blurs the texture the
    tracker and the stereo matcher follow: docs/RESULTS.md, "Stereo disparities"), masks and
    depth by their nearest pixel, depth rescaled by ``depth_scale`` to the output camera's
    axis."""

    map_u: np.ndarray
    map_v: np.ndarray
    depth_scale: np.ndarray

    def image(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(
            image, self.map_u, self.map_v, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT
        )

    def _nearest(self, values: np.ndarray, outside_value: float) -> np.ndarray:
        return cv2.remap(
            values,
            self.map_u,
            self.map_v,
            cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=outside_value,
        )

    def depth(self, depth_m: np.ndarray) -> np.ndarray:
        """A depth map (m, NaN invalid) moved: each pixel the depth of its nearest input
        pixel, along the output camera's axis."""
        return self._nearest(depth_m.astype(np.float32), float('nan')) * self.depth_scale


class Rectifier(_Remapping):
    """One raw camera's images rectified: colour images bilinearly, masks and depth by their
    nearest raw pixel. Rectified pixels that see outside the raw image are ``outside``."""

    def __init__(self, camera: RawCamera) -> None:
        size = (camera.width, camera.height)
        k, r, p = (np.asarray(a, np.float64) for a in (camera.k, camera.r, camera.rectified_matrix))
        d = camera.distortion_coefficients()
        if camera.distortion_model == FISHEYE_MODEL:
            self.map_u, self.map_v = cv2.fisheye.initUndistortRectifyMap(
                k, d, r, p[:, :3], size, cv2.CV_32FC1
            )
        else:
            self.map_u, self.map_v = cv2.initUndistortRectifyMap(k, d, r, p, size, cv2.CV_32FC1)
        self.outside = ~(
            (self.map_u >= -0.5)
            & (self.map_u <= camera.width - 0.5)
            & (self.map_v >= -0.5)
            & (self.map_v <= camera.height - 0.5)
        )
        # depth is along the raw camera's axis: a rectified pixel's ray r (z = 1) is R^T r in
        # the raw camera, whose depth is the rectified one times (R^T r)_z
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        rays = np.stack([u, v, np.ones_like(u)], -1).astype(np.float64) @ np.linalg.inv(p[:, :3]).T
        self.depth_scale = (1.0 / (rays @ r)[..., 2]).astype(np.float32)

    def mask(self, excluded: np.ndarray) -> np.ndarray:
        """A bool mask (True excluded) rectified; pixels outside the raw image are excluded."""
        return self._nearest(excluded.astype(np.uint8), 1).astype(bool) | self.outside


class Rectifiers:
    """Rectifiers by calibration, built the first time a calibration is seen (a driver
    sends the same camera_info with every image); None for a rectified camera."""

    def __init__(self, size: int = 4) -> None:
        self._size = size
        self._built: dict[bytes, Rectifier] = {}

    def for_camera(self, camera: RawCamera) -> Rectifier | None:
        if camera.is_rectified:
            return None
        key = camera.key()
        if key not in self._built:
            if len(self._built) >= self._size:
                self._built.pop(next(iter(self._built)))
            self._built[key] = Rectifier(camera)
        return self._built[key]


class RawView(_Remapping):
    """Rectified images as ``camera`` saw them raw (what writes a raw recording of a
    rectified sequence): for each raw pixel, where it lies in the rectified image."""

    def __init__(self, camera: RawCamera) -> None:
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        pixels = np.stack([u, v], -1).reshape(-1, 1, 2).astype(np.float64)
        k, r, p = (np.asarray(a, np.float64) for a in (camera.k, camera.r, camera.rectified_matrix))
        d = camera.distortion_coefficients()
        undistort = (
            cv2.fisheye.undistortPoints
            if camera.distortion_model == FISHEYE_MODEL
            else cv2.undistortPoints
        )
        shape = (camera.height, camera.width, 2)
        rectified = undistort(pixels, k, d, R=r, P=p[:, :3]).reshape(shape).astype(np.float32)
        self.map_u, self.map_v = rectified[..., 0], rectified[..., 1]
        # a raw pixel's ray (z = 1) is R ray in the rectified camera: the raw depth is the
        # rectified one over (R ray)_z
        normalised = undistort(pixels, k, d).reshape(shape)
        rays = np.concatenate([normalised, np.ones(shape[:2] + (1,))], -1)
        self.depth_scale = (1.0 / (rays @ r.T)[..., 2]).astype(np.float32)

    def mask(self, rectified: np.ndarray) -> np.ndarray:
        """A uint8 mask as the raw camera saw it (0 outside the rectified image)."""
        return self._nearest(rectified, 0)
