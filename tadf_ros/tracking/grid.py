"""The uniform Hg x Wg grid of key points sampled on the reference frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tadf_ros.errors import ConfigError


@dataclass(frozen=True)
class GridSpec:
    rows: int = 32
    cols: int = 32
    margin_px: float = 8.0

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2:
            raise ConfigError(f'a grid needs at least 2 x 2 points, got {self.rows} x {self.cols}')
        if self.margin_px < 0:
            raise ConfigError(f'margin_px must not be negative, got {self.margin_px}')

    def axes(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Column positions u (cols,) and row positions v (rows,) of the key points."""
        if 2 * self.margin_px >= min(width, height) - 1:
            raise ConfigError(f'margin {self.margin_px} px leaves no room in {width} x {height}')
        u = np.linspace(self.margin_px, width - 1 - self.margin_px, self.cols)
        v = np.linspace(self.margin_px, height - 1 - self.margin_px, self.rows)
        return u, v


def grid_points(width: int, height: int, spec: GridSpec) -> np.ndarray:
    """(rows * cols, 2) float32 (u, v) key points, row-major (v slowest)."""
    u, v = spec.axes(width, height)
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1).reshape(-1, 2).astype(np.float32)
