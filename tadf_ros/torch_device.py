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
