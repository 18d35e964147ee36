"""CoTracker3 (online), re-implemented in plain torch so that the official checkpoints
(`scaled_online.pth`, `baseline_online.pth`) load unchanged: module names and shapes follow the
official state_dict (`fnet.*`, `corr_mlp.*`, `updateformer.*`, the `time_emb` buffer).

Architecture (Karaev et al., CoTracker3, 2024): a CNN encoder at stride 4 with L2-normalised
features and a 4-level average-pooled pyramid; per query, 7 x 7 support features around its
reference location; per iteration, 7 x 7 local correlations of every support feature with every
7 x 7 neighbourhood of the current estimate (2401 values per level), embedded by an MLP; a
transformer alternating attention over time with attention between the tracks and 64 virtual
tracks; it updates positions, visibility and confidence logits.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

LATENT_DIM = 128
HIDDEN_SIZE = 384
INPUT_DIM = 1110
NUM_HEADS = 8
MODEL_RESOLUTION = (384, 512)  # (H, W) the official model is trained at


class FeedForward(nn.Module):
    """fc1 -> GELU -> fc2 (the tanh approximation of GELU inside attention blocks)."""

    def __init__(self, features: int, hidden: int, out: int, tanh_gelu: bool) -> None:
        super().__init__()
        self.fc1 = nn.Linear(features, hidden)
        self.fc2 = nn.Linear(hidden, out)
        self.approximate = 'tanh' if tanh_gelu else 'none'

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x), approximate=self.approximate))


class ResidualBlock(nn.Module):
    def __init__(self, in_planes: int, planes: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, 3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1)
        self.norm1 = nn.InstanceNorm2d(planes)
        self.norm2 = nn.InstanceNorm2d(planes)
        self.downsample = None
        if stride != 1:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_planes, planes, 1, stride=stride), nn.InstanceNorm2d(planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class Encoder(nn.Module):
    """Feature encoder at stride 4 (instance normalisation, four residual stages)."""

    def __init__(self, stride: int = 4, output_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.stride = stride
        widths = (output_dim // 2, output_dim // 4 * 3, output_dim, output_dim)
        self.conv1 = nn.Conv2d(3, widths[0], 7, stride=2, padding=3)
        self.norm1 = nn.InstanceNorm2d(widths[0])
        in_planes = widths[0]
        for index, (width, stride_) in enumerate(zip(widths, (1, 2, 2, 2), strict=True)):
            setattr(
                self,
                f'layer{index + 1}',
                nn.Sequential(
                    ResidualBlock(in_planes, width, stride_), ResidualBlock(width, width, 1)
                ),
            )
            in_planes = width
        self.conv2 = nn.Conv2d(sum(widths), output_dim * 2, 3, padding=1)
        self.norm2 = nn.InstanceNorm2d(output_dim * 2)
        self.conv3 = nn.Conv2d(output_dim * 2, output_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        height, width = x.shape[-2:]
        x = F.relu(self.norm1(self.conv1(x)))
        stages = []
        for index in range(1, 5):
            x = getattr(self, f'layer{index}')(x)
            stages.append(
                F.interpolate(
                    x,
                    (height // self.stride, width // self.stride),
                    mode='bilinear',
                    align_corners=True,
                )
            )
        x = F.relu(self.norm2(self.conv2(torch.cat(stages, dim=1))))
        return self.conv3(x)


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int = NUM_HEADS, head_dim: int = 48) -> None:
        super().__init__()
        inner = heads * head_dim
        self.heads = heads
        self.scale = head_dim**-0.5
        self.to_q = nn.Linear(dim, inner)
        self.to_kv = nn.Linear(dim, inner * 2)
        self.to_out = nn.Linear(inner, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        context = x if context is None else context
        batch, queries, channels = x.shape
        heads = self.heads
        q = self.to_q(x).reshape(batch, queries, heads, channels // heads).transpose(1, 2)
        k, v = self.to_kv(context).chunk(2, dim=-1)
        keys = context.shape[1]
        k = k.reshape(batch, keys, heads, channels // heads).transpose(1, 2)
        v = v.reshape(batch, keys, heads, channels // heads).transpose(1, 2)
        weights = ((q @ k.transpose(-2, -1)) * self.scale).softmax(dim=-1)
        return self.to_out((weights @ v).transpose(1, 2).reshape(batch, queries, channels))


class SelfAttentionBlock(nn.Module):
    def __init__(self, dim: int = HIDDEN_SIZE) -> None:
        super().__init__()
        self.attn = Attention(dim)
        self.mlp = FeedForward(dim, dim * 4, dim, tanh_gelu=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(F.layer_norm(x, x.shape[-1:], eps=1e-6))
        return x + self.mlp(F.layer_norm(x, x.shape[-1:], eps=1e-6))


class CrossAttentionBlock(nn.Module):
    def __init__(self, dim: int = HIDDEN_SIZE) -> None:
        super().__init__()
        self.norm_context = nn.LayerNorm(dim)
        self.cross_attn = Attention(dim)
        self.mlp = FeedForward(dim, dim * 4, dim, tanh_gelu=True)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        x = x + self.cross_attn(F.layer_norm(x, x.shape[-1:], eps=1e-6), self.norm_context(context))
        return x + self.mlp(F.layer_norm(x, x.shape[-1:], eps=1e-6))


class UpdateTransformer(nn.Module):
    """Attention over time per track, then tracks <-> virtual tracks over space, three times."""

    def __init__(self, depth: int = 3, virtual_tracks: int = 64) -> None:
        super().__init__()
        self.input_transform = nn.Linear(INPUT_DIM, HIDDEN_SIZE)
        self.flow_head = nn.Linear(HIDDEN_SIZE, 2)
        self.vis_conf_head = nn.Linear(HIDDEN_SIZE, 2)
        self.virual_tracks = nn.Parameter(torch.zeros(1, virtual_tracks, 1, HIDDEN_SIZE))
        self.time_blocks = nn.ModuleList(SelfAttentionBlock() for _ in range(depth))
        self.space_virtual_blocks = nn.ModuleList(SelfAttentionBlock() for _ in range(depth))
        self.space_point2virtual_blocks = nn.ModuleList(CrossAttentionBlock() for _ in range(depth))
        self.space_virtual2point_blocks = nn.ModuleList(CrossAttentionBlock() for _ in range(depth))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, T, INPUT_DIM) -> (B, N, T, 4): Δx, Δy, Δvisibility, Δconfidence."""
        tokens = self.input_transform(x)
        batch, points, frames, _ = tokens.shape
        virtual = self.virual_tracks.shape[1]
        tokens = torch.cat([tokens, self.virual_tracks.repeat(batch, 1, frames, 1)], dim=1)
        total = tokens.shape[1]
        for index, time_block in enumerate(self.time_blocks):
            tokens = time_block(tokens.reshape(batch * total, frames, -1)).view(
                batch, total, frames, -1
            )
            space = tokens.permute(0, 2, 1, 3).reshape(batch * frames, total, -1)
            point_tokens, virtual_tokens = space[:, : total - virtual], space[:, total - virtual :]
            virtual_tokens = self.space_virtual2point_blocks[index](virtual_tokens, point_tokens)
            virtual_tokens = self.space_virtual_blocks[index](virtual_tokens)
            point_tokens = self.space_point2virtual_blocks[index](point_tokens, virtual_tokens)
            tokens = (
                torch.cat([point_tokens, virtual_tokens], dim=1)
                .view(batch, frames, total, -1)
                .permute(0, 2, 1, 3)
            )
        tokens = tokens[:, :points]
        return torch.cat([self.flow_head(tokens), self.vis_conf_head(tokens)], dim=-1)
