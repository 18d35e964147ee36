"""LPIPS (Zhang et al., 2018) with the AlexNet backbone, loading a weights file.

The file is the state_dict of the reference implementation's `LPIPS(net='alex')` (keys
`net.slice{1..5}.*` for the AlexNet features and `lin{0..4}.model.1.weight` for the learned
layer weights). No weights ship with tadf_ros and none can be downloaded here, so LPIPS is only
computed when such a file is given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from tadf_ros.errors import CheckpointError, ConfigError

CHANNELS = (64, 192, 384, 256, 256)


class _AlexFeatures(nn.Module):
    """The five ReLU outputs of AlexNet's features, module indices as in torchvision."""

    def __init__(self) -> None:
        super().__init__()
        relu = nn.ReLU
        pool = nn.MaxPool2d(kernel_size=3, stride=2)
        layers = [
            nn.Conv2d(3, 64, 11, stride=4, padding=2),
            relu(),
            pool,
            nn.Conv2d(64, 192, 5, padding=2),
            relu(),
            pool,
            nn.Conv2d(192, 384, 3, padding=1),
            relu(),
            nn.Conv2d(384, 256, 3, padding=1),
            relu(),
            nn.Conv2d(256, 256, 3, padding=1),
            relu(),
        ]
        for index, (start, end) in enumerate(((0, 2), (2, 5), (5, 8), (8, 10), (10, 12))):
            stage = nn.Sequential()
            for position in range(start, end):
                stage.add_module(str(position), layers[position])
            setattr(self, f'slice{index + 1}', stage)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outputs = []
        for index in range(1, 6):
            x = getattr(self, f'slice{index}')(x)
            outputs.append(x)
        return outputs


class _Linear(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Dropout(), nn.Conv2d(channels, 1, 1, bias=False))


class LPIPS(nn.Module):
    shift: torch.Tensor  # buffers
    scale: torch.Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer('shift', torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1))
        self.register_buffer('scale', torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1))
        self.net = _AlexFeatures()
        for index, channels in enumerate(CHANNELS):
            setattr(self, f'lin{index}', _Linear(channels))

    @classmethod
    def from_file(cls, path: Path | str) -> LPIPS:
        state = torch.load(path, map_location='cpu', weights_only=True)
        state = {k: v for k, v in state.items() if not k.startswith('scaling_layer.')}
        model = cls()
        missing, unexpected = model.load_state_dict(state, strict=False)
        missing = [k for k in missing if k not in ('shift', 'scale')]
        if missing or unexpected:
            raise CheckpointError(
                f'{path} is not an LPIPS (AlexNet) state_dict: missing '
                f'{missing}, unexpected {unexpected}'
            )
        return model.eval()

    @torch.no_grad()
    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """Distances (B,) of images (B, 3, H, W) in [-1, 1]."""
        features = [self.net((image - self.shift) / self.scale) for image in (first, second)]
        total = torch.zeros((), device=first.device)
        for index, (a, b) in enumerate(zip(*features, strict=True)):
            a = a / (a.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            b = b / (b.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            total = total + getattr(self, f'lin{index}').model((a - b) ** 2).mean((2, 3))
        return total[:, 0]

    def distance(
        self, predicted: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None
    ) -> float:
        """LPIPS of (H, W, 3) images in [0, 1]; pixels outside ``mask`` are taken from the
        target in both, so that they add (almost) nothing."""
        predicted = np.asarray(predicted, np.float32)
        target = np.asarray(target, np.float32)
        if mask is not None:
            predicted = np.where(mask[..., None], predicted, target)

        def tensor(image: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None] * 2 - 1

        size = min(predicted.shape[:2])
        if size < 32:
            raise ConfigError(f'LPIPS needs images of at least 32 px, got {predicted.shape[:2]}')
        return float(self(tensor(predicted), tensor(target))[0])
