"""The Lucas-Kanade backend's configuration: the tracker node's ``lk.*`` parameters are its
described fields."""

from __future__ import annotations

from dataclasses import dataclass

from tadf_ros.described import described
from tadf_ros.errors import ConfigError


@dataclass(frozen=True)
class LucasKanadeConfig:
    window_px: int = described(21, 'Lucas-Kanade window size (odd, px)', 5, 101)
    pyramid_levels: int = described(
        2,
        'Lucas-Kanade pyramid levels above the image, searched by the sequential match, the '
        'backward checks and an anchored match whose prediction fails at full resolution',
        0,
        8,
    )
    iterations: int = described(10, 'Lucas-Kanade iterations per level', 1, 100)
    fb_threshold_px: float = described(
        1.0, 'forward-backward error above which a track fails (px)', 0.05, 20.0
    )
    settled_px: float = described(
        1.0,
        'a key point whose anchored match passed its backward check in the previous frame and '
        'moved less than this since skips the check (px; 0: every point checked every frame)',
        0.0,
        20.0,
    )
    settled_check_frames: int = described(
        3,
        'a key point that skips the backward check is checked again every this many frames',
        1,
        100,
    )
    sequential_confidence: float = 0.6
    sequential_max_frames: int = described(
        5,
        'a key point tracked sequentially (its anchored match failing) this many frames in a row '
        'is hidden until an anchored match finds it again (0: no limit)',
        0,
        1000,
    )
    mask_dilation_px: int = described(
        5, 'dilation of the tool mask before hiding key points (px)', 0, 50
    )
    border_px: float = 2.0
    highlight_level: float = described(
        0.8,
        'pixels whose every colour channel is above this (0..1) are specular highlights, '
        'excluded from tracking as the mask is (1: none)',
        0.0,
        1.0,
    )
    masked_reacquisition: bool = described(
        True,
        'match key points whose window holds part of the mask by a window that weighs the mask '
        "zero (OpenCV's window takes none), instead of hiding them or following the instrument",
    )

    def __post_init__(self) -> None:
        if self.window_px < 5 or self.window_px % 2 == 0:
            raise ConfigError(f'window_px must be odd and >= 5, got {self.window_px}')
        if not 0 <= self.pyramid_levels <= 8:
            raise ConfigError(f'pyramid_levels must be in 0..8, got {self.pyramid_levels}')
        if self.settled_px < 0 or self.settled_check_frames < 1:
            raise ConfigError('settled_px must be >= 0 and settled_check_frames >= 1')
        if self.fb_threshold_px <= 0:
            raise ConfigError(f'fb_threshold_px must be positive, got {self.fb_threshold_px}')
        if not 0 < self.sequential_confidence <= 1:
            raise ConfigError('sequential_confidence must be in (0, 1]')
