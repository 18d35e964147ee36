"""The conformance protocol of ../shared/cotracker3_fixture and the fixture's weight rule."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from tadf_ros.tracking.cotracker3.model import CoTracker3Online


def fixture_state_dict(
    keys: Sequence[tuple[str, Sequence[int]]], seed: int = 2026
) -> dict[str, torch.Tensor]:
    """Weights made by the fixture's rule, in the order of ``keys`` ([name, shape] pairs)."""
    rng = np.random.default_rng(seed)
    state = {}
    for name, shape in keys:
        count = int(np.prod(shape))
        uniform = rng.uniform(-1, 1, count).astype(np.float32)
        if name == 'time_emb':
            values = np.float32(0.5) * uniform
        elif name.endswith('virual_tracks'):
            values = rng.standard_normal(count).astype(np.float32)
        elif len(shape) >= 2:
            fan_in = np.prod(np.asarray(shape[1:], dtype=np.float32), dtype=np.float32)
            values = uniform * np.sqrt(np.float32(3) / fan_in, dtype=np.float32)
        elif name.endswith('weight'):
            values = np.float32(1) + np.float32(0.1) * uniform
        else:
            values = np.float32(0.02) * uniform
        state[name] = torch.from_numpy(np.ascontiguousarray(values, np.float32).reshape(shape))
    return state


def load_model(state_dict: dict[str, torch.Tensor], device: str = 'cpu') -> CoTracker3Online:
    """A CoTracker3Online holding ``state_dict`` exactly (strict: same names and shapes)."""
    window = int(state_dict['time_emb'].shape[1])
    model = CoTracker3Online(window_len=window)
    model.load_state_dict(state_dict, strict=True)
    return model.to(device).eval()


def run_protocol(
    state_dict: dict[str, torch.Tensor], video: np.ndarray, queries: np.ndarray
) -> dict[str, np.ndarray]:
    """Run the model at the input resolution in online mode: after a reset, one call per
    window of window_len frames starting at 0, step, 2 step, ..., with the same queries,
    6 iterations. ``video`` uint8 (T, H, W, 3), ``queries`` float32 (N, 3) rows (t, x, y).
    Returns tracks (T, N, 2), visibility (T, N) and confidence (T, N) of the last call."""
    model = load_model(state_dict)
    frames = torch.from_numpy(np.asarray(video)).permute(0, 3, 1, 2).float()[None]
    query = torch.from_numpy(np.asarray(queries, np.float32))[None]
    window, step = model.window_len, model.window_len // 2
    model.reset()
    starts = range(0, max(len(video) - window, 0) + 1, step)
    for start in starts:
        result = model.forward_online(frames[:, start : start + window], query, iterations=6)
    coords, visibility, confidence = result  # starts is never empty
    return {
        'tracks': coords[0].numpy(),
        'visibility': visibility[0].numpy(),
        'confidence': confidence[0].numpy(),
    }
