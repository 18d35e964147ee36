"""The CoTracker3 online model: sliding windows of ``window_len`` frames, step window_len / 2."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from tadf_ros.tracking.cotracker3.network import (
    INPUT_DIM,
    LATENT_DIM,
    MODEL_RESOLUTION,
    Encoder,
    FeedForward,
    UpdateTransformer,
)


def _sample(volume: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Trilinear samples of volume (B, C, T, H, W) at points (B, ..., 3) given as (t, x, y) in
    voxel units (align_corners, border padding) -> (B, C, ...)."""
    frames, height, width = volume.shape[2:]
    grid = (
        points[..., [1, 2, 0]]
        * torch.tensor(
            [2 / max(width - 1, 1), 2 / max(height - 1, 1), 2 / max(frames - 1, 1)],
            device=points.device,
        )
        - 1
    )
    return F.grid_sample(volume, grid, align_corners=True, padding_mode='border')


def positional_encoding(x: torch.Tensor, degrees: int) -> torch.Tensor:
    """[x, sin(2^k x), cos(2^k x)] for k < degrees, scale-major (the official ordering)."""
    scales = 2.0 ** torch.arange(degrees, dtype=x.dtype, device=x.device)
    scaled = (x[..., None, :] * scales[:, None]).reshape(*x.shape[:-1], -1)
    return torch.cat([x, torch.sin(torch.cat([scaled, scaled + 0.5 * math.pi], -1))], -1)


@dataclass
class OnlineState:
    index: int = 0
    track_support: list | None = None  # per level (B, 49, N, C)
    coords: torch.Tensor | None = None  # (B, T, N, 2) input pixels (all frames so far)
    visibility: torch.Tensor | None = None  # logits (B, T, N)
    confidence: torch.Tensor | None = None


class CoTracker3Online(nn.Module):
    time_emb: torch.Tensor  # a buffer

    def __init__(
        self,
        window_len: int = 16,
        stride: int = 4,
        corr_radius: int = 3,
        corr_levels: int = 4,
        num_virtual_tracks: int = 64,
        model_resolution: tuple[int, int] = MODEL_RESOLUTION,
    ) -> None:
        super().__init__()
        self.window_len, self.stride = window_len, stride
        self.corr_radius, self.corr_levels = corr_radius, corr_levels
        self.model_resolution = model_resolution
        self.fnet = Encoder(stride)
        self.updateformer = UpdateTransformer(3, num_virtual_tracks)
        side = 2 * corr_radius + 1
        self.corr_mlp = FeedForward(side**4, 384, 256, tanh_gelu=False)
        self.register_buffer('time_emb', torch.zeros(1, window_len, INPUT_DIM))
        self.state = OnlineState()

    def reset(self) -> None:
        self.state = OnlineState()

    # features ----------------------------------------------------------------------------
    def _offsets(self, device: torch.device) -> torch.Tensor:
        """(side, side, 3) support offsets (0, dx_i, dy_j) in the official layout."""
        r = self.corr_radius
        steps = torch.linspace(-r, r, 2 * r + 1, device=device)
        along_x, along_y = torch.meshgrid(steps, steps, indexing='ij')
        return torch.stack([torch.zeros_like(along_x), along_x, along_y], dim=-1)

    def _feature_pyramid(self, video: torch.Tensor) -> list[torch.Tensor]:
        batch, frames = video.shape[:2]
        features = self.fnet(video.reshape(-1, *video.shape[2:]))
        norm = torch.sqrt(
            torch.maximum(
                (features**2).sum(1, keepdim=True), torch.tensor(1e-12, device=features.device)
            )
        )
        features = (features / norm).reshape(batch, frames, LATENT_DIM, *features.shape[-2:])
        pyramid = [features]
        for _ in range(self.corr_levels - 1):
            pooled = F.avg_pool2d(
                features.reshape(batch * frames, LATENT_DIM, *features.shape[-2:]), 2, stride=2
            )
            features = pooled.reshape(batch, frames, LATENT_DIM, *pooled.shape[-2:])
            pyramid.append(features)
        return pyramid

    def _support_features(
        self, features: torch.Tensor, frames: torch.Tensor, coords: torch.Tensor
    ) -> torch.Tensor:
        """(B, side², N, C) features around each query (frames (B, N), coords (B, N, 2))."""
        batch, points = coords.shape[:2]
        centre = torch.cat([frames[..., None].to(coords.dtype), coords], dim=-1)
        support = centre[:, :, None, None] + self._offsets(coords.device)
        support = support.reshape(batch, points, -1, 3).permute(0, 2, 1, 3)
        sampled = _sample(features.permute(0, 2, 1, 3, 4), support[:, :, :, None])
        return sampled[..., 0].permute(0, 2, 3, 1)

    def _correlation(
        self, features: torch.Tensor, coords: torch.Tensor, support: torch.Tensor
    ) -> torch.Tensor:
        """corr_mlp embeddings (B, S, N, 256) of one pyramid level."""
        batch, frames, channels, height, width = features.shape
        points = coords.shape[2]
        side = 2 * self.corr_radius + 1
        flat = coords.reshape(batch * frames, points, 2)
        centre = torch.cat([torch.zeros_like(flat[..., :1]), flat], dim=-1)
        neighbourhood = centre[:, :, None, None] + self._offsets(coords.device)
        sampled = _sample(
            features.reshape(batch * frames, channels, 1, height, width), neighbourhood
        )
        local = sampled.view(batch, frames, channels, points, side, side).permute(0, 1, 3, 4, 5, 2)
        support = support.view(batch, side, side, points, channels).permute(0, 3, 1, 2, 4)
        volume = torch.einsum('btnhwc,bnijc->btnhwij', local, support)
        return self.corr_mlp(volume.reshape(batch * frames * points, side**4)).view(
            batch, frames, points, -1
        )

    # one window ----------------------------------------------------------------------------
    def _window(
        self,
        pyramid: list[torch.Tensor],
        coords: torch.Tensor,
        support: list[torch.Tensor],
        visibility: torch.Tensor,
        confidence: torch.Tensor,
        iterations: int,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, frames = pyramid[0].shape[:2]
        points = coords.shape[2]
        scale = (
            torch.tensor([self.model_resolution[1], self.model_resolution[0]], device=coords.device)
            / self.stride
        )
        for _ in range(iterations):
            coords = coords.detach()
            embeddings = torch.cat(
                [
                    self._correlation(pyramid[level], coords / 2**level, support[level])
                    for level in range(self.corr_levels)
                ],
                dim=-1,
            )
            forward = F.pad(coords[:, :-1] - coords[:, 1:], (0, 0, 0, 0, 0, 1)) / scale
            backward = F.pad(coords[:, 1:] - coords[:, :-1], (0, 0, 0, 0, 1, 0)) / scale
            motion = positional_encoding(torch.cat([forward, backward], -1), 10)
            tokens = torch.cat([visibility, confidence, embeddings, motion], -1)
            tokens = tokens.permute(0, 2, 1, 3).reshape(batch * points, frames, -1)
            tokens = (tokens + self._time_embedding(frames)).view(batch, points, frames, -1)
            delta = self.updateformer(tokens).permute(0, 2, 1, 3)
            coords = coords + delta[..., :2]
            visibility = visibility + delta[..., 2:3]
            confidence = confidence + delta[..., 3:4]
        return coords, visibility[..., 0], confidence[..., 0]

    def _time_embedding(self, frames: int) -> torch.Tensor:
        if frames == self.time_emb.shape[1]:
            return self.time_emb
        return F.interpolate(self.time_emb.permute(0, 2, 1), size=frames, mode='linear').permute(
            0, 2, 1
        )

    # online forward ------------------------------------------------------------------------
    @torch.no_grad()
    def forward_online(
        self, video: torch.Tensor, queries: torch.Tensor, iterations: int = 6
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One online step on a chunk of at most window_len frames starting at the current
        online index (frames 0, step, 2 step, ...).

        ``video`` (B, T, 3, H, W) floats 0..255, ``queries`` (B, N, 3) rows (t, x, y) pixels.
        Returns coords (B, T_all, N, 2), visibility and confidence (sigmoid, (B, T_all, N))
        for every frame seen so far."""
        batch, frames, _, height, width = video.shape
        window, step, state = self.window_len, self.window_len // 2, self.state
        if frames > window:
            raise ValueError(f'an online chunk holds at most {window} frames, got {frames}')
        if height % self.stride or width % self.stride:
            raise ValueError(f'image size {width} x {height} is not a multiple of {self.stride}')
        video = 2 * (video / 255.0) - 1.0
        if window - frames > 0:
            video = torch.cat([video, video[:, -1:].expand(-1, window - frames, -1, -1, -1)], dim=1)
        query_frames = queries[:, :, 0].long()
        query_coords = queries[..., 1:3] / self.stride
        points = queries.shape[1]
        device = video.device
        if state.coords is None:
            coords_all = torch.zeros(batch, frames, points, 2, device=device)
            visibility_all = torch.zeros(batch, frames, points, device=device)
            confidence_all = torch.zeros(batch, frames, points, device=device)
        else:
            pad = min(step, frames - step)
            assert state.visibility is not None and state.confidence is not None
            coords_all = F.pad(state.coords, (0, 0, 0, 0, 0, pad))
            visibility_all = F.pad(state.visibility, (0, 0, 0, pad))
            confidence_all = F.pad(state.confidence, (0, 0, 0, pad))
        pyramid = self._feature_pyramid(video)
        first, last = (0 if state.index == 0 else state.index + step), state.index + window
        new_queries = ((query_frames >= first) & (query_frames < last))[:, None, :, None]
        if state.track_support is None:
            state.track_support = [None] * self.corr_levels
        for level in range(self.corr_levels):
            support = self._support_features(
                pyramid[level], query_frames - state.index, query_coords / 2**level
            )
            if state.track_support[level] is None:
                state.track_support[level] = torch.zeros_like(support)
            state.track_support[level] += support * new_queries
        index = state.index
        coords = query_coords.reshape(batch, 1, points, 2).expand(batch, window, points, 2)
        visibility = torch.zeros(batch, window, points, 1, device=device)
        confidence = torch.zeros(batch, window, points, 1, device=device)
        if index > 0:
            overlap = window - step
            carried = (query_frames < index + overlap)[:, None, :, None]

            def previous(values: torch.Tensor) -> torch.Tensor:
                values = values[:, index : index + overlap]
                return torch.cat(
                    [values, values[:, -1:].expand(-1, step, *values.shape[2:])], dim=1
                )

            coords = torch.where(carried, previous(coords_all / self.stride), coords)
            visibility = torch.where(carried, previous(visibility_all[..., None]), visibility)
            confidence = torch.where(carried, previous(confidence_all[..., None]), confidence)
        active = (query_frames < index + window)[:, None, :, None]
        window_support = [
            (active[:, :, None] * level_support[:, None]).squeeze(1)
            for level_support in state.track_support
        ]
        coords, visibility, confidence = self._window(
            pyramid, coords, window_support, visibility, confidence, iterations
        )
        coords_all[:, index : index + window] = coords[:, :frames] * self.stride
        visibility_all[:, index : index + window] = visibility[:, :frames]
        confidence_all[:, index : index + window] = confidence[:, :frames]
        state.index += step
        state.coords, state.visibility, state.confidence = (
            coords_all,
            visibility_all,
            confidence_all,
        )
        return coords_all, torch.sigmoid(visibility_all), torch.sigmoid(confidence_all)
