"""The synthetic surgical scene of the phantoms (data/phantom.py renders and writes it).

Tissue is a textured height field seen by a rectified stereo endoscope. Each tissue point has
material coordinates m = (a, b): its lateral position (metres) on the reference surface.
Its position at frame t is X(m, t) = S(m) + D(m, t) with S the reference surface and D the
motion (breathing everywhere, plus a local pull where a tool grasps the tissue); an instrument
enters from a side or corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import ConfigError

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
