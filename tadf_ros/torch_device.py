"""The torch device of a configuration value: auto, cpu or cuda."""

from __future__ import annotations

import torch

from tadf_ros.errors import ConfigError


def select_device(name: str) -> torch.device:
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if name == 'cuda' and not torch.cuda.is_available():
        raise ConfigError('device cuda was asked for, but torch sees no CUDA device')
    return torch.device(name)


def flush_denormals() -> None:
    """Treat subnormal floats as zero in the calling thread's CPU arithmetic (threads it starts
    inherit it). The SDF's Softplus(beta=100) and the gradients through it produce subnormals,
    which x86 computes with 10-100 x slower; flushing them halves a training step on a CPU."""
    torch.set_flush_denormal(True)
