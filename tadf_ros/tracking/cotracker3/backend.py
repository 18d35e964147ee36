"""CoTracker3 as a tracker backend, driven online in its windowed mode.

Frames are resized to the model resolution and buffered; each time ``window_len`` new-enough
frames are there, one window (step window_len / 2) runs, exactly as the official online mode.
A frame's tracks are final once no later window covers it, so results come out ``step`` frames
at a time and up to ``window_len - 1`` frames late (``latency_frames``). The windowed mode is
the one the checkpoints were trained for; a frame-by-frame mode would need the window's
transformer re-run for every frame (window_len / step = 2 x more compute per frame here) and
gives provisional tracks that the next window revises anyway.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tadf_ros.errors import CheckpointError
from tadf_ros.geometry.pinhole import nearest_pixel
from tadf_ros.tracking.backend import Ready, TrackState
from tadf_ros.tracking.cotracker3.model import CoTracker3Online
from tadf_ros.tracking.cotracker3.protocol import load_model

CHECKPOINT_HELP = (
    'CoTracker3 needs its official online checkpoint (scaled_online.pth or '
    'baseline_online.pth, published by Meta under CC-BY-NC 4.0 at '
    'https://huggingface.co/facebook/cotracker3; tadf_ros does not ship it): '
    'download it and set the parameter cotracker3.checkpoint to its path'
)


def load_checkpoint(path: Path | str, device: str = 'cpu') -> CoTracker3Online:
    """The model of an official checkpoint (a state_dict, possibly under 'model')."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path} does not exist. {CHECKPOINT_HELP}')
    state = torch.load(path, map_location='cpu', weights_only=True)
    if isinstance(state, dict) and 'model' in state and isinstance(state['model'], dict):
        state = state['model']
    return load_model(state, device)


class CoTracker3Backend:
    def __init__(
        self,
        model: CoTracker3Online,
        resolution: tuple[int, int] = (384, 512),
        iterations: int = 6,
        visibility_threshold: float = 0.5,
    ) -> None:
        self.model = model
        self.device = next(model.parameters()).device
        self.resolution = resolution  # (height, width) fed to the model
        self.iterations = iterations
        self.visibility_threshold = visibility_threshold
        self.window = model.window_len
        self.step = model.window_len // 2
        self.latency_frames = self.window - 1
        self._reset_stream()

    def _reset_stream(self) -> None:
        self._frames: list[torch.Tensor] = []  # from frame index self._first on
        self._masks: dict[int, np.ndarray] = {}
        self._first = 0
        self._next_window = 0
        self._emitted = 0
        self._latest: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._scale = np.ones(2)

    def _to_model(self, rgb: np.ndarray) -> torch.Tensor:
        frame = torch.from_numpy(np.array(rgb, copy=True)).to(self.device)
        frame = frame.permute(2, 0, 1).float()[None]
        return F.interpolate(frame, self.resolution, mode='bilinear', align_corners=True)[0]

    def start(self, rgb: np.ndarray, points: np.ndarray, excluded: np.ndarray) -> Ready:
        self.model.reset()
        self._reset_stream()
        height, width = rgb.shape[:2]
        self._scale = np.array(
            [(self.resolution[1] - 1) / (width - 1), (self.resolution[0] - 1) / (height - 1)]
        )
        scaled = np.asarray(points, np.float64) * self._scale
        queries = np.concatenate([np.zeros((len(points), 1)), scaled], axis=1)
        self._queries = torch.tensor(queries, dtype=torch.float32, device=self.device)[None]
        self._frames.append(self._to_model(rgb))
        self._masks[0] = excluded
        return []

    def track(self, rgb: np.ndarray, excluded: np.ndarray) -> Ready:
        self._frames.append(self._to_model(rgb))
        self._masks[self._first + len(self._frames) - 1] = excluded
        ready: Ready = []
        while self._first + len(self._frames) >= self._next_window + self.window:
            self._run(self._next_window + self.window)
            ready += self._emit(self._next_window + self.step)
            self._next_window += self.step
            self._drop_before(self._next_window)
        return ready

    def flush(self) -> Ready:
        total = self._first + len(self._frames)
        if total > self._next_window + self.window - self.step:
            self._run(total)
        return self._emit(total)

    def _run(self, end: int) -> None:
        start = self._next_window
        chunk = torch.stack(self._frames[start - self._first : end - self._first])[None]
        self._latest = self.model.forward_online(chunk, self._queries, self.iterations)

    def _emit(self, end: int) -> Ready:
        if self._latest is None:
            return []
        coords, visibility, confidence = (t[0].cpu().numpy() for t in self._latest)
        end = min(end, coords.shape[0])
        ready = []
        for index in range(self._emitted, end):
            points = (coords[index] / self._scale).astype(np.float32)
            mask = self._masks.pop(index)
            height, width = mask.shape
            column, row = nearest_pixel(points, width, height)
            inside = (
                (points[:, 0] >= 0)
                & (points[:, 0] <= width - 1)
                & (points[:, 1] >= 0)
                & (points[:, 1] <= height - 1)
            )
            visible = (visibility[index] > self.visibility_threshold) & inside & ~mask[row, column]
            ready.append(
                (
                    index,
                    TrackState(
                        points,
                        visible,
                        np.where(visible, confidence[index], 0.0).astype(np.float32),
                    ),
                )
            )
        self._emitted = max(self._emitted, end)
        return ready

    def _drop_before(self, index: int) -> None:
        drop = index - self._first
        if drop > 0:
            del self._frames[:drop]
            self._first = index
