"""The torch device of a configuration value: auto, cpu or cuda."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import torch

from tadf_ros.errors import ConfigError


def select_device(name: str) -> torch.device:
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if name == 'cuda' and not torch.cuda.is_available():
        raise ConfigError('device cuda was asked for, but torch sees no CUDA device')
    return torch.device(name)


_flushing = threading.local()


@contextlib.contextmanager
def denormals_flushed() -> Iterator[None]:
    """Within the block (or the decorated function), treat subnormal floats as zero in the
    calling thread's CPU arithmetic; threads started inside inherit it. The SDF's
    Softplus(beta=100) and the gradients through it produce subnormals, which x86 computes 10-100
    x slower: flushing them halves a training step on a CPU. The thread's previous mode comes
    back after the block, because other code must not run with it: scipy's cKDTree recursed
    without end (a segmentation fault) building a tree of a real depth point cloud with it on."""
    depth = getattr(_flushing, 'depth', 0)
    if depth == 0:
        torch.set_flush_denormal(True)
    _flushing.depth = depth + 1
    try:
        yield
    finally:
        _flushing.depth = depth
        if depth == 0:
            torch.set_flush_denormal(False)
