"""Checkpoint files: a typed trainer state written atomically and read back without running
code (``torch.load(weights_only=True)``: tensors, numbers, strings, lists and dicts only)."""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tadf_ros.errors import CheckpointError

FORMAT = 'tadf_ros.trainer/1'


@dataclass
class TrainerCheckpoint:
    config: dict  # TADFConfig.to_dict()
    model: dict  # state_dict
    optimizer: dict  # state_dict
    iteration: int
    generator: torch.Tensor  # torch.Generator state
    replacement: dict  # numpy bit generator state of the frame buffer
    normalisation: dict  # center (list), scale
    bounds: dict  # near, far
    intrinsics: dict  # width, height, fx, fy, cx, cy
    reference_stamp_ns: int
    recent_ray_fraction: float
    frames: dict | None  # FrameBuffer.state(), or None for a model-only checkpoint
    extras: dict  # the caller's; numpy arrays are stored as tensors and come back as arrays


def _to_storable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {'__ndarray__': torch.from_numpy(np.ascontiguousarray(value))}
    if isinstance(value, dict):
        return {key: _to_storable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_storable(item) for item in value]
    return value


def _from_storable(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {'__ndarray__'}:
            return value['__ndarray__'].numpy()
        return {key: _from_storable(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_from_storable(item) for item in value]
    return value


def save_checkpoint(checkpoint: TrainerCheckpoint, path: Path | str) -> Path:
    """Write ``checkpoint`` to ``path`` atomically (temporary file, synced, then renamed); a
    CheckpointError (no partial file left) when it cannot be written, e.g. on a full disk."""
    path = Path(path)
    temporary = path.with_suffix(path.suffix + '.tmp')
    state = asdict(checkpoint) | {'format': FORMAT}
    state['extras'] = _to_storable(checkpoint.extras)
    # serialised in memory first: torch.save on a full disk fails with an opaque RuntimeError
    serialised = io.BytesIO()
    torch.save(state, serialised)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(temporary, 'wb') as file:
            file.write(serialised.getbuffer())
            file.flush()
            os.fsync(file.fileno())
        temporary.replace(path)
    except OSError as error:
        with contextlib.suppress(OSError):
            temporary.unlink(missing_ok=True)
        raise CheckpointError(
            f'cannot write checkpoint {path}: {error.strerror or error}'
        ) from None
    return path


def load_checkpoint(path: Path | str) -> TrainerCheckpoint:
    """Read a checkpoint; CheckpointError (naming the file) for a missing, corrupt, truncated or
    foreign file. Never unpickles code."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'checkpoint {path} does not exist')
    try:
        state = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as error:  # torch raises several types for damaged or unsafe files
        raise CheckpointError(
            f'cannot read checkpoint {path}: {type(error).__name__}: '
            f'{str(error).splitlines()[0] if str(error) else ""}'
        ) from None
    if not isinstance(state, dict) or state.get('format') != FORMAT:
        raise CheckpointError(f'{path} is not a tadf_ros trainer checkpoint ({FORMAT})')
    names = [f.name for f in fields(TrainerCheckpoint)]
    missing = [name for name in names if name not in state]
    if missing:
        raise CheckpointError(f'checkpoint {path} lacks {missing}')
    values = {name: state[name] for name in names}
    values['extras'] = _from_storable(values['extras'])
    return TrainerCheckpoint(**values)
