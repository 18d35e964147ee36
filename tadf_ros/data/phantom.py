"""A synthetic surgical scene with exact ground truth, written as an EndoNeRF-format sequence.

Tissue is a textured height field seen by a rectified stereo endoscope. Each tissue point has
material coordinates m = (a, b): its lateral position (metres) on the reference surface.
Its position at frame t is X(m, t) = S(m) + D(m, t) with S the reference surface and D the
motion (breathing everywhere, plus a local pull where a tool grasps the tissue). A pixel's
colour is the texture at the material point its ray hits, found by solving proj(X(m, t)) = pixel
per pixel, so images, depth and the `gt/` arrays agree exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.endonerf import CAMERA_POSES
from tadf_ros.errors import ConfigError
from tadf_ros.geometry.pinhole import nearest_pixel

ENDONERF_FOCAL_PX = 569.47
ENDONERF_WIDTH = 640
# the image side or corner a grasping tool's shaft comes from, as (x, y) directions
TOOL_ENTRIES = {
    'top-right': (1, -1),
    'top': (0, -1),
    'top-left': (-1, -1),
    'left': (-1, 0),
    'bottom-left': (-1, 1),
    'bottom': (0, 1),
    'bottom-right': (1, 1),
    'right': (1, 0),
}


@dataclass(frozen=True)
class PhantomConfig:
    frames: int = 60
    width: int = 640
    height: int = 512
    seed: int = 0
    baseline_m: float = 0.005
    distance_m: float = 0.075
    tilt: float = 0.25
    breathing_amplitude_m: float = 0.0015
    breathing_period_frames: float = 45.0
    pull_m: float = 0.006
    pull_radius_m: float = 0.008
    tool: bool = True
    tool_radius_m: float = 0.0022
    # where the grasping tool's shaft comes from: a side or a corner of the image
    tool_entry: str = 'top-right'
    # the grasp point, as shares of the half image (x right, y down); None: drawn from the seed
    grasp_at: tuple[float, float] | None = None
    # the tool does not grasp: it sweeps over the tissue along the lower image border, in from
    # the left and back out, its shaft leaving the image downwards (an instrument beside tissue)
    tool_sweep: bool = False
    depth_noise_m: float = 0.0
    depth_dropout: float = 0.0
    highlights: bool = False
    texture_poor: bool = False
    lighting: bool = True
    # the camera sweeps sideways (x) by this much, m(t) = A sin(2 pi t / period), m(0) = 0;
    # camera_poses.npy holds its poses and gt/ excludes its motion
    camera_motion_m: float = 0.0
    camera_motion_period_frames: float = 30.0

    def __post_init__(self) -> None:
        if self.frames < 2:
            raise ConfigError(f'a phantom needs at least 2 frames, got {self.frames}')
        if self.width < 32 or self.height < 32:
            raise ConfigError(f'phantom size {self.width} x {self.height} is under 32 x 32')
        if not 0.0 <= self.depth_dropout < 1.0:
            raise ConfigError(f'depth_dropout must be in [0, 1), got {self.depth_dropout}')
        if self.tool_entry not in TOOL_ENTRIES:
            raise ConfigError(
                f'tool_entry must be one of {", ".join(TOOL_ENTRIES)}, got {self.tool_entry!r}'
            )
        if not self.pull_radius_m > 0:
            raise ConfigError(f'pull_radius_m must be positive, got {self.pull_radius_m}')

    @property
    def intrinsics(self) -> CameraIntrinsics:
        focal = ENDONERF_FOCAL_PX * self.width / ENDONERF_WIDTH
        return CameraIntrinsics.pinhole(
            self.width, self.height, focal, focal, (self.width - 1) / 2, (self.height - 1) / 2
        )


class PhantomScene:
    """The analytic scene: surface, motion, texture and tool of one seed."""

    def __init__(self, config: PhantomConfig) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        intrinsics = config.intrinsics
        self.focal = intrinsics.fx
        self.cx, self.cy = intrinsics.cx, intrinsics.cy
        half_width = config.width / 2 / self.focal * config.distance_m
        half_height = config.height / 2 / self.focal * config.distance_m
        self._bumps = [
            (
                rng.uniform(-half_width, half_width),
                rng.uniform(-half_height, half_height),
                rng.uniform(0.006, 0.015),
                rng.uniform(-0.004, 0.004),
            )
            for _ in range(6)
        ]
        self._tilt_direction = rng.uniform(0, 2 * np.pi)
        count = 24
        angles = rng.uniform(0, np.pi, count)
        wavelengths = np.exp(rng.uniform(np.log(0.0012), np.log(0.008), count))
        self._waves = (
            np.cos(angles) * 2 * np.pi / wavelengths,
            np.sin(angles) * 2 * np.pi / wavelengths,
            rng.uniform(0, 2 * np.pi, count),
            rng.uniform(0.4, 1.0, count) / np.sqrt(count),
            rng.uniform(0, 1, (count, 3)),
        )
        self._vessel_phase = rng.uniform(0, 2 * np.pi, 4)
        self._poor_centre = (rng.uniform(-half_width, 0) * 0.6, rng.uniform(0, half_height) * 0.6)
        self.grasp = np.array(
            [rng.uniform(0.15, 0.4) * half_width, rng.uniform(-0.3, 0.3) * half_height]
        )
        direction = np.array([rng.uniform(0.3, 0.6), rng.uniform(-0.3, 0.3), -1.0])
        direction /= np.linalg.norm(direction)
        # a narrow pull is held to a lateral stretch of at most 0.4 (its steepest slope of
        # pull * lateral * exp(-1/2) / radius) so that the pulled surface does not fold over
        steepest = np.exp(-0.5) * config.pull_m * np.hypot(*direction[:2]) / config.pull_radius_m
        if steepest > 0.4:
            direction[:2] *= 0.4 / steepest
        self._pull_direction = direction / np.linalg.norm(direction)
        if config.grasp_at is not None:
            self.grasp = np.array(
                [config.grasp_at[0] * half_width, config.grasp_at[1] * half_height]
            )
        entry_x, entry_y = TOOL_ENTRIES[config.tool_entry]
        self._tool_far = np.array([2.5 * entry_x * half_width, 2.0 * entry_y * half_height, 0.02])
        frames = config.frames
        self.enter_frame = max(1, int(0.1 * frames))
        self.grasp_frame = max(self.enter_frame + 1, int(0.3 * frames))
        self.pulled_frame = max(self.grasp_frame + 1, int(0.6 * frames))
        self.release_frame = max(self.pulled_frame + 1, int(0.8 * frames))
        self.leave_frame = max(self.release_frame + 1, int(0.92 * frames))

    # geometry -------------------------------------------------------------------------------
    def reference_depth(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        c = self.config
        depth = c.distance_m + c.tilt * (
            np.cos(self._tilt_direction) * a + np.sin(self._tilt_direction) * b
        )
        for ca, cb, sigma, height in self._bumps:
            depth = depth + height * np.exp(-((a - ca) ** 2 + (b - cb) ** 2) / (2 * sigma**2))
        return depth

    def pull_amount(self, t: float) -> float:
        """Share of the full pull applied at frame t (0 before the grasp, 1 when pulled)."""
        if not self.config.tool or self.config.tool_sweep or t <= self.grasp_frame:
            return 0.0
        if t <= self.pulled_frame:
            s = (t - self.grasp_frame) / (self.pulled_frame - self.grasp_frame)
        elif t <= self.release_frame:
            s = 1.0
        elif t <= self.leave_frame:
            s = 1.0 - 0.7 * (t - self.release_frame) / (self.leave_frame - self.release_frame)
        else:
            s = 0.3
        return float(0.5 - 0.5 * np.cos(np.pi * s)) if s < 1.0 else 1.0

    def displacement(self, a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
        """D(m, t): (..., 3) metres."""
        c = self.config
        phase = np.sin(2 * np.pi * t / c.breathing_period_frames)
        spatial = 1.0 + 8.0 * a
        breathing = c.breathing_amplitude_m * phase * spatial
        dx = 0.15 * breathing
        dy = 0.1 * breathing
        dz = -breathing
        pull = self.pull_amount(t)
        if pull > 0:
            weight = (
                c.pull_m
                * pull
                * np.exp(
                    -((a - self.grasp[0]) ** 2 + (b - self.grasp[1]) ** 2)
                    / (2 * c.pull_radius_m**2)
                )
            )
            dx = dx + weight * self._pull_direction[0]
            dy = dy + weight * self._pull_direction[1]
            dz = dz + weight * self._pull_direction[2]
        return np.stack(np.broadcast_arrays(dx, dy, dz), axis=-1)

    def position(self, a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
        d = self.displacement(a, b, t)
        return np.stack(
            [a + d[..., 0], b + d[..., 1], self.reference_depth(a, b) + d[..., 2]], axis=-1
        )

    def project(self, points: np.ndarray, camera_x: float = 0.0) -> np.ndarray:
        z = points[..., 2]
        u = self.focal * (points[..., 0] - camera_x) / z + self.cx
        v = self.focal * points[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1)

    def solve_material(
        self,
        u: np.ndarray,
        v: np.ndarray,
        t: float,
        camera_x: float = 0.0,
        tolerance_px: float = 1e-4,
        iterations: int = 400,
        full_steps: int = 60,
    ) -> np.ndarray:
        """Material coordinates (..., 2) of the tissue seen at pixels (u, v) at frame t;
        after ``full_steps`` the steps are halved (a steep pull makes full steps oscillate)."""
        shape = np.shape(u)
        u, v = np.ravel(u).astype(np.float64), np.ravel(v).astype(np.float64)
        a = (u - self.cx) / self.focal * self.config.distance_m + camera_x
        b = (v - self.cy) / self.focal * self.config.distance_m
        active = np.arange(u.size)  # the pixels not converged yet
        for step in range(iterations):
            points = self.position(a[active], b[active], t)
            pixels = self.project(points, camera_x)
            du, dv = u[active] - pixels[..., 0], v[active] - pixels[..., 1]
            scale = points[..., 2] / self.focal * (1.0 if step < full_steps else 0.5)
            a[active] += du * scale
            b[active] += dv * scale
            active = active[np.maximum(np.abs(du), np.abs(dv)) >= tolerance_px]
            if not active.size:
                break
        else:
            raise RuntimeError(f'phantom ray solve did not converge at frame {t}')
        return np.stack([a, b], axis=-1).reshape(shape + (2,))

    # appearance -----------------------------------------------------------------------------
    def albedo(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Tissue colour (..., 3) in [0, 1] at material coordinates.

        The texture scales with the image, so that a small phantom looks like a downsampled
        large one rather than an aliased one.
        """
        scale = self.config.width / ENDONERF_WIDTH
        a, b = a * scale, b * scale
        kx, ky, phase, amplitude, tint = self._waves
        variation = np.zeros(a.shape + (3,))
        for i in range(len(kx)):
            wave = amplitude[i] * np.sin(kx[i] * a + ky[i] * b + phase[i])
            variation += wave[..., None] * (0.6 + 0.4 * tint[i])
        vessels = np.zeros_like(a)
        for i, offset in enumerate(self._vessel_phase):
            warped = np.sin((a * (1 + i) + 0.5 * b) * 180 + 3 * np.sin(b * 150 + offset))
            vessels = np.maximum(vessels, np.exp(-(warped**2) / 0.01))
        contrast = np.ones_like(a)
        if self.config.texture_poor:
            pa, pb = self._poor_centre[0] * scale, self._poor_centre[1] * scale
            inside = np.exp(-((a - pa) ** 2 + (b - pb) ** 2) / (2 * (0.008 * scale) ** 2))
            contrast = 1.0 - 0.95 * inside
            vessels = vessels * contrast
        base = np.array([0.78, 0.42, 0.40])
        colour = base + 0.22 * variation * contrast[..., None]
        colour = colour * (1 - 0.45 * vessels[..., None]) + vessels[..., None] * np.array(
            [0.25, 0.0, 0.02]
        )
        return np.clip(colour, 0, 1)

    # tool -----------------------------------------------------------------------------------
    def tool_tip(self, t: float) -> np.ndarray | None:
        if not self.config.tool or t < self.enter_frame:
            return None
        if self.config.tool_sweep:
            return self._sweep_tip(t)
        grasp_point = self.position(self.grasp[0], self.grasp[1], t) - np.array([0, 0, 0.001])
        if self.grasp_frame <= t <= self.release_frame:
            return grasp_point
        if t < self.grasp_frame:
            s = (t - self.enter_frame) / (self.grasp_frame - self.enter_frame)
        else:
            s = 1.0 - min(1.0, (t - self.release_frame) / (self.leave_frame - self.release_frame))
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        return (1 - s) * self._tool_far + s * grasp_point

    def _sweep_tip(self, t: float) -> np.ndarray | None:
        """Tip of the sweeping tool: 1.5 mm over the tissue, 50 px above the lower border,
        from beyond the left border to the image centre and back."""
        if t > self.leave_frame:
            return None
        span = self.leave_frame - self.enter_frame
        s = 1.0 - abs(2.0 * (t - self.enter_frame) / span - 1.0)
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        c = self.config
        v = c.height - 50.0
        u = -40.0 + s * (c.width / 2 + 40.0)
        depth = c.distance_m
        a, b = (u - self.cx) / self.focal * depth, (v - self.cy) / self.focal * depth
        surface = self.position(np.asarray(a), np.asarray(b), t)
        return np.array([surface[0], surface[1], surface[2] - 0.0015])

    def _tool_far_end(self, tip: np.ndarray) -> np.ndarray:
        if self.config.tool_sweep:
            return tip + np.array([-0.05, 0.012, -0.01])
        return self._tool_far

    def tool_depth(
        self, u: np.ndarray, v: np.ndarray, t: float, camera_x: float = 0.0
    ) -> np.ndarray:
        """Depth (m) of the tool shaft along each pixel ray; inf where the ray misses it."""
        tip = self.tool_tip(t)
        if tip is None:
            return np.full(u.shape, np.inf)
        rays = np.stack(
            [(u - self.cx) / self.focal, (v - self.cy) / self.focal, np.ones_like(u)], axis=-1
        )
        origin = np.array([camera_x, 0.0, 0.0])
        axis = self._tool_far_end(tip) - tip
        w0 = origin - tip
        ray_ray = np.einsum('...i,...i->...', rays, rays)
        ray_axis = rays @ axis
        axis_axis = axis @ axis
        ray_w0 = rays @ w0
        axis_w0 = axis @ w0
        denominator = ray_ray * axis_axis - ray_axis**2
        along_axis = np.clip(
            (ray_ray * axis_w0 - ray_axis * ray_w0) / np.maximum(denominator, 1e-18), 0.0, 1.0
        )
        along_ray = (along_axis * ray_axis - ray_w0) / ray_ray
        closest_ray = origin + along_ray[..., None] * rays
        closest_axis = tip + along_axis[..., None] * axis
        distance = np.linalg.norm(closest_ray - closest_axis, axis=-1)
        radius = self.config.tool_radius_m * (1 + 0.5 * along_axis)
        hit = (distance < radius) & (along_ray > 0)
        depth = np.where(hit, along_ray - np.sqrt(np.maximum(radius**2 - distance**2, 0)), np.inf)
        return depth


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
