"""The phantoms: the synthetic scene (data/phantom_scene.py) rendered with exact ground truth
and written as an EndoNeRF-format sequence. A pixel's colour is the texture at the material
point its ray hits, found by solving proj(X(m, t)) = pixel per pixel, so images, depth and the
`gt/` arrays agree exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from tadf_ros.data.endonerf import CAMERA_POSES
from tadf_ros.data.phantom_scene import PhantomConfig, PhantomScene
from tadf_ros.geometry.pinhole import nearest_pixel


@dataclass(frozen=True)
class RenderedView:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, of what the pixel sees (tissue or tool)
    tool_mask: np.ndarray  # (H, W) bool
    material: np.ndarray  # (H, W, 2) material coordinates of the tissue under each pixel


def render(scene: PhantomScene, t: float, camera_x: float = 0.0) -> RenderedView:
    c = scene.config
    v, u = np.mgrid[0 : c.height, 0 : c.width].astype(np.float64)
    material = scene.solve_material(u, v, t, camera_x)
    points = scene.position(material[..., 0], material[..., 1], t)
    tissue_depth = points[..., 2]
    colour = scene.albedo(material[..., 0], material[..., 1])
    if c.lighting:
        colour = colour * np.clip((c.distance_m / tissue_depth) ** 2, 0, 1.6)[..., None] * 0.9
    if c.highlights:
        gy, gx = np.gradient(tissue_depth)
        facing = 1.0 / np.sqrt(
            1 + (gx * scene.focal / tissue_depth) ** 2 + (gy * scene.focal / tissue_depth) ** 2
        )
        colour = colour + (facing**400)[..., None] * 0.9
    tool_depth = scene.tool_depth(u, v, t, camera_x)
    tool_mask = tool_depth < tissue_depth
    shade = 0.45 + 0.25 * np.cos(u * 0.05 + v * 0.03)
    colour[tool_mask] = np.stack([shade, shade, shade * 1.05], axis=-1)[tool_mask]
    depth = np.where(tool_mask, tool_depth, tissue_depth).astype(np.float32)
    rgb = np.clip(colour * 255 + 0.5, 0, 255).astype(np.uint8)
    return RenderedView(rgb=rgb, depth_m=depth, tool_mask=tool_mask, material=material)


def camera_offset(config: PhantomConfig, t: float) -> float:
    """x of the left camera at frame t (metres, in the reference camera frame)."""
    return config.camera_motion_m * float(
        np.sin(2 * np.pi * t / config.camera_motion_period_frames)
    )


def reference_positions(config: PhantomConfig, uv: np.ndarray) -> np.ndarray:
    """The exact reference-frame position (N, 3, metres, the reference camera's frame) of the
    tissue seen at pixels ``uv`` (N, 2) of frame 0, under the tool too: what a published
    position x_ref + Δx is scored against at frame 0 (the depth files hold whole mm)."""
    scene = PhantomScene(config)
    camera_x = camera_offset(config, 0)
    uv = np.asarray(uv, np.float64)
    material = scene.solve_material(uv[:, 0], uv[:, 1], 0, camera_x)
    points = scene.position(material[:, 0], material[:, 1], 0)
    return points - np.array([camera_x, 0.0, 0.0])


def _frame_name(index: int, kind: str) -> str:
    return f'frame-{index:06d}.{kind}.png'


def write_phantom(out: Path | str, config: PhantomConfig, progress=None) -> Path:
    """Write an EndoNeRF-format sequence with right/, calibration.yaml and gt/ to ``out``."""
    out = Path(out)
    for folder in ('images', 'depth', 'masks', 'right', 'gt'):
        (out / folder).mkdir(parents=True, exist_ok=True)
    scene = PhantomScene(config)
    rng = np.random.default_rng(config.seed + 1)
    shape = (config.frames, config.height, config.width)
    deformation = np.lib.format.open_memmap(
        out / 'gt' / 'deformation.npy', 'w+', np.float32, shape + (3,)
    )
    tracks = np.lib.format.open_memmap(out / 'gt' / 'tracks.npy', 'w+', np.float32, shape + (2,))
    visible = np.lib.format.open_memmap(out / 'gt' / 'visible.npy', 'w+', np.bool_, shape)
    reference: RenderedView | None = None
    depth_range = [np.inf, 0.0]
    camera_x = [camera_offset(config, t) for t in range(config.frames)]
    for t in range(config.frames):
        left = render(scene, t, camera_x=camera_x[t])
        right = render(scene, t, camera_x=camera_x[t] + config.baseline_m)
        if reference is None:
            reference = left
        a, b = reference.material[..., 0], reference.material[..., 1]
        moved = scene.position(a, b, t)
        pixels = scene.project(moved, camera_x[t])
        deformation[t] = np.where(
            reference.tool_mask[..., None], np.nan, scene.displacement(a, b, t)
        ).astype(np.float32)
        tracks[t] = pixels.astype(np.float32)
        column, row = np.rint(pixels[..., 0]), np.rint(pixels[..., 1])
        inside = (column >= 0) & (column < config.width) & (row >= 0) & (row < config.height)
        under_tool = left.tool_mask[nearest_pixel(pixels, config.width, config.height)[::-1]]
        visible[t] = inside & ~under_tool & ~reference.tool_mask
        depth = left.depth_m.astype(np.float64)
        if config.depth_noise_m > 0:
            depth = depth + rng.normal(0, config.depth_noise_m, depth.shape)
        depth_mm = np.clip(np.rint(depth * 1000), 0, 65535).astype(np.uint16)
        if config.depth_dropout > 0:
            depth_mm[rng.random(depth_mm.shape) < config.depth_dropout] = 0
        depth_range = [
            min(depth_range[0], float(depth_mm[depth_mm > 0].min())),
            max(depth_range[1], float(depth_mm.max())),
        ]
        cv2.imwrite(
            str(out / 'images' / _frame_name(t, 'color')), cv2.cvtColor(left.rgb, cv2.COLOR_RGB2BGR)
        )
        cv2.imwrite(
            str(out / 'right' / _frame_name(t, 'color')), cv2.cvtColor(right.rgb, cv2.COLOR_RGB2BGR)
        )
        cv2.imwrite(str(out / 'depth' / _frame_name(t, 'depth')), depth_mm)
        cv2.imwrite(
            str(out / 'masks' / _frame_name(t, 'mask')), left.tool_mask.astype(np.uint8) * 255
        )
        if progress is not None:
            progress(t + 1, config.frames)
    for array in (deformation, tracks, visible):
        array.flush()
    intrinsics = config.intrinsics
    hwf = np.array(
        [[1, 0, 0, 0, config.height], [0, 1, 0, 0, config.width], [0, 0, 1, 0, intrinsics.fx]],
        dtype=np.float64,
    )
    poses = np.tile(np.concatenate([hwf.reshape(-1), depth_range]), (config.frames, 1))
    np.save(out / 'poses_bounds.npy', poses)
    if config.camera_motion_m:
        camera_poses = np.tile(np.eye(4), (config.frames, 1, 1))
        camera_poses[:, 0, 3] = camera_x
        np.save(out / CAMERA_POSES, camera_poses)
    calibration = {
        'fx': intrinsics.fx,
        'fy': intrinsics.fy,
        'cx': intrinsics.cx,
        'cy': intrinsics.cy,
        'baseline_m': config.baseline_m,
        'width': config.width,
        'height': config.height,
    }
    (out / 'calibration.yaml').write_text(yaml.safe_dump(calibration, sort_keys=False))
    (out / 'phantom.yaml').write_text(
        yaml.safe_dump(
            {
                k: list(value) if isinstance(value, tuple) else value
                for k, value in ((k, getattr(config, k)) for k in config.__dataclass_fields__)
            },
            sort_keys=False,
        )
    )
    return out
