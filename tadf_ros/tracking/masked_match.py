"""Re-acquiring key points beside an instrument: a translation-only Lucas-Kanade whose window
weighs the instrument's pixels zero.

OpenCV's pyramidal Lucas-Kanade takes no mask: a key point whose window still holds part of
the instrument is pulled by the instrument's edge and fails its forward-backward check, so it
stays hidden (and filled from distant points) until the instrument has left its whole window.
Here the point's reference window is matched against the frame with weights that are zero on
the instrument (in this frame and in the reference) and one on tissue, on zero-mean
intensities, from the point's predicted position (at full resolution: through a pyramid it
found 3 more of 2765 on a phantom family, at twice the cost). A match counts when enough of
the window is tissue, that tissue has texture (the weighted gradient matrix's smaller
eigenvalue) and it correlates with the reference window (normalised cross-correlation over
the weighted pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class MaskedImage:
    """One image as the masked match reads it: float32 grey intensities, tissue weights (1
    tissue, 0 instrument) and, for a reference, the intensity gradients (u and v)."""

    intensity: np.ndarray
    weight: np.ndarray
    gradients: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def build(cls, gray: np.ndarray, excluded: np.ndarray, gradients: bool = False) -> MaskedImage:
        intensity = gray.astype(np.float32)
        slopes = None
        if gradients:
            slopes = (
                cv2.Scharr(intensity, cv2.CV_32F, 1, 0, scale=1 / 32),
                cv2.Scharr(intensity, cv2.CV_32F, 0, 1, scale=1 / 32),
            )
        return cls(intensity, (~excluded).astype(np.float32), slopes)


@dataclass(frozen=True)
class MaskedMatchConfig:
    window_px: int = 21
    iterations: int = 10
    min_tissue_share: float = 0.35  # of the window
    min_correlation: float = 0.95
    min_eigenvalue: float = 1.0  # grey levels squared per px squared, per tissue pixel


def _sample(image: np.ndarray, coordinates: np.ndarray, window: int) -> np.ndarray:
    """Bilinear samples (N, window * window) of ``image`` at (N, window * window, 2)
    coordinates; zero outside the image (no tissue there)."""
    count = coordinates.shape[0]
    flat = coordinates.reshape(count * window, window, 2)
    sampled = cv2.remap(image, flat, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return sampled.reshape(count, window * window)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise sums of a * b: (N, P), (N, P) -> (N,)."""
    return np.einsum('np,np->n', a, b)


@dataclass
class _Windows:
    """The reference windows of the points: intensities, tissue and gradient products."""

    template: np.ndarray  # (N, P)
    tissue: np.ndarray  # (N, P) bool
    gu: np.ndarray
    gv: np.ndarray
    guu: np.ndarray
    guv: np.ndarray
    gvv: np.ndarray

    @classmethod
    def at(cls, reference: MaskedImage, coordinates: np.ndarray, window: int) -> _Windows:
        assert reference.gradients is not None
        gu, gv = (_sample(g, coordinates, window) for g in reference.gradients)
        return cls(
            _sample(reference.intensity, coordinates, window),
            _sample(reference.weight, coordinates, window) > 0.99,
            gu,
            gv,
            gu * gu,
            gu * gv,
            gv * gv,
        )


def masked_match(
    reference: MaskedImage,
    image: MaskedImage,
    reference_points: np.ndarray,
    start: np.ndarray,
    config: MaskedMatchConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the windows of ``reference_points`` (N, 2) in ``reference`` lie in ``image``,
    searched from ``start`` (N, 2) by Gauss-Newton steps, each point's until it moves less
    than 0.01 px; returns positions (N, 2), pass flags (N,) and the correlations (N,)."""
    window = config.window_px
    half = window // 2
    steps = np.arange(-half, half + 1, dtype=np.float32)
    offsets = np.stack(np.meshgrid(steps, steps), -1).reshape(1, -1, 2)
    windows = _Windows.at(reference, reference_points.astype(np.float32)[:, None] + offsets, window)
    position = start.astype(np.float32).copy()
    active = np.arange(len(position))
    for _ in range(config.iterations):
        at = position[active, None] + offsets
        weight = windows.tissue[active] & (_sample(image.weight, at, window) > 0.99)
        weight = weight.astype(np.float32)
        difference = _sample(image.intensity, at, window) - windows.template[active]
        count = np.maximum(weight.sum(1), 1.0)
        error = weight * (difference - (_dot(weight, difference) / count)[:, None])
        hessian = np.stack(
            [_dot(weight, g[active]) for g in (windows.guu, windows.guv, windows.gvv)], 1
        )
        b = np.stack([_dot(error, windows.gu[active]), _dot(error, windows.gv[active])], 1)
        step = _solve(hessian, b)
        position[active] -= step
        active = active[np.abs(step).max(1) >= 0.01]
        if not active.size:
            break
    ok, correlation = _accepted(image, position, windows, config)
    return position, ok, correlation


def _accepted(
    image: MaskedImage, position: np.ndarray, windows: _Windows, config: MaskedMatchConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Pass flags and correlations of the matches at ``position``."""
    window = config.window_px
    half = window // 2
    steps = np.arange(-half, half + 1, dtype=np.float32)
    at = position[:, None] + np.stack(np.meshgrid(steps, steps), -1).reshape(1, -1, 2)
    weight = (windows.tissue & (_sample(image.weight, at, window) > 0.99)).astype(np.float32)
    count = weight.sum(1)
    uu, uv, vv = (_dot(weight, g) for g in (windows.guu, windows.guv, windows.gvv))
    # the smaller eigenvalue of [[uu, uv], [uv, vv]]
    smallest = 0.5 * (uu + vv - np.sqrt((uu - vv) ** 2 + 4 * uv**2)) / np.maximum(count, 1.0)
    patch = _sample(image.intensity, at, window)
    correlation = _correlation(windows.template, patch, weight)
    ok = (
        (count >= config.min_tissue_share * window**2)
        & (smallest >= config.min_eigenvalue)
        & (correlation >= config.min_correlation)
        & np.isfinite(position).all(1)
    )
    return ok, correlation


def _solve(hessian: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 2) steps H^-1 b for H = [[uu, uv], [uv, vv]] given as (N, 3); zero where singular."""
    uu, uv, vv = hessian.T
    determinant = uu * vv - uv**2
    good = determinant > 1e-6
    safe = np.where(good, determinant, 1.0)
    step_u = (vv * b[:, 0] - uv * b[:, 1]) / safe
    step_v = (uu * b[:, 1] - uv * b[:, 0]) / safe
    return np.where(good[:, None], np.stack([step_u, step_v], 1), 0.0).astype(np.float32)


def _correlation(template: np.ndarray, patch: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation (N,) of template and patch over the weighted pixels."""
    count = np.maximum(weight.sum(1), 1.0)[:, None]
    a = template - _dot(weight, template)[:, None] / count
    b = patch - _dot(weight, patch)[:, None] / count
    numerator = _dot(weight * a, b)
    denominator = np.sqrt(_dot(weight * a, a) * _dot(weight * b, b))
    return np.where(denominator > 0, numerator / np.maximum(denominator, 1e-12), 0.0)
