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
    """One image as the masked match reads it: (H, W, 2) float32 planes, grey intensity and
    tissue weight (1 tissue, 0 instrument), and for a reference the intensity gradients
    (H, W, 2: along u and v)."""

    planes: np.ndarray
    gradients: np.ndarray | None = None

    @classmethod
    def build(cls, gray: np.ndarray, excluded: np.ndarray, gradients: bool = False) -> MaskedImage:
        image = cls(np.empty((*gray.shape, 2), np.float32)).refilled(gray, excluded)
        if not gradients:
            return image
        intensity = image.planes[..., 0]
        slopes = np.dstack(
            [
                cv2.Scharr(intensity, cv2.CV_32F, 1, 0, scale=1 / 32),
                cv2.Scharr(intensity, cv2.CV_32F, 0, 1, scale=1 / 32),
            ]
        )
        return cls(image.planes, slopes)

    def refilled(self, gray: np.ndarray, excluded: np.ndarray) -> MaskedImage:
        """This image's planes overwritten with another frame of the same size (a new 640 x 512
        pair of planes costs ~1 ms in page faults, a copy into them ~0.2 ms), or a new image."""
        if self.planes.shape[:2] != gray.shape:
            return MaskedImage.build(gray, excluded)
        np.copyto(self.planes[..., 0], gray, casting='unsafe')
        np.subtract(1.0, excluded, out=self.planes[..., 1], dtype=np.float32)
        return self


@dataclass(frozen=True)
class MaskedMatchConfig:
    window_px: int = 21
    iterations: int = 10
    min_tissue_share: float = 0.35  # of the window
    min_correlation: float = 0.95
    min_eigenvalue: float = 1.0  # grey levels squared per px squared, per tissue pixel


def _sample(image: np.ndarray, coordinates: np.ndarray, window: int) -> np.ndarray:
    """Bilinear samples (N, window * window, channels) of the (H, W, channels) ``image`` at
    (N, window * window, 2) coordinates; zero outside the image (no tissue there)."""
    count = coordinates.shape[0]
    flat = coordinates.reshape(count * window, window, 2)
    sampled = cv2.remap(image, flat, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return sampled.reshape(count, window * window, -1)


def _sums(weight: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Weighted sums over each window: (N, P), (N, P, K) -> (N, K)."""
    return np.einsum('np,npk->nk', weight, values)


def _offsets(window: int) -> np.ndarray:
    """(1, window * window, 2) pixel offsets of a window from its centre."""
    half = window // 2
    steps = np.arange(-half, half + 1, dtype=np.float32)
    return np.stack(np.meshgrid(steps, steps), -1).reshape(1, -1, 2)


@dataclass(frozen=True)
class _Windows:
    """The reference windows of the points."""

    template: np.ndarray  # (N, P) intensities
    tissue: np.ndarray  # (N, P) bool
    gradient: np.ndarray  # (N, P, 2)
    products: np.ndarray  # (N, P, 3): uu, uv, vv

    @classmethod
    def at(cls, reference: MaskedImage, coordinates: np.ndarray, window: int) -> _Windows:
        assert reference.gradients is not None
        planes = _sample(reference.planes, coordinates, window)
        gradient = _sample(reference.gradients, coordinates, window)
        gu, gv = gradient[..., 0], gradient[..., 1]
        return cls(
            np.ascontiguousarray(planes[..., 0]),
            planes[..., 1] > 0.99,
            gradient,
            np.stack([gu * gu, gu * gv, gv * gv], -1),
        )

    def subset(self, keep: np.ndarray) -> _Windows:
        return _Windows(
            self.template[keep], self.tissue[keep], self.gradient[keep], self.products[keep]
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
    than 0.03 px; returns positions (N, 2), pass flags (N,) and the correlations (N,)."""
    window = config.window_px
    offsets = _offsets(window)
    windows = _Windows.at(reference, reference_points.astype(np.float32)[:, None] + offsets, window)
    position = start.astype(np.float32).copy()
    index, moving, moving_windows = np.arange(len(position)), position.copy(), windows
    for _ in range(config.iterations):
        sampled = _sample(image.planes, moving[:, None] + offsets, window)
        weight = (moving_windows.tissue & (sampled[..., 1] > 0.99)).astype(np.float32)
        difference = sampled[..., 0] - moving_windows.template
        mean = np.einsum('np,np->n', weight, difference) / np.maximum(weight.sum(1), 1.0)
        difference -= mean[:, None]
        difference *= weight
        step = _solve(
            _sums(weight, moving_windows.products), _sums(difference, moving_windows.gradient)
        )
        moving -= step
        position[index] = moving
        still = np.abs(step).max(1) < 0.03
        if still.all():
            break
        if still.any():
            keep = ~still
            index, moving, moving_windows = index[keep], moving[keep], moving_windows.subset(keep)
    ok, correlation = _accepted(image, position, windows, offsets, config)
    return position, ok, correlation


def _accepted(
    image: MaskedImage,
    position: np.ndarray,
    windows: _Windows,
    offsets: np.ndarray,
    config: MaskedMatchConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Pass flags and correlations of the matches at ``position``."""
    window = config.window_px
    sampled = _sample(image.planes, position[:, None] + offsets, window)
    weight = (windows.tissue & (sampled[..., 1] > 0.99)).astype(np.float32)
    count = weight.sum(1)
    uu, uv, vv = _sums(weight, windows.products).T
    # the smaller eigenvalue of [[uu, uv], [uv, vv]]
    smallest = 0.5 * (uu + vv - np.sqrt((uu - vv) ** 2 + 4 * uv**2)) / np.maximum(count, 1.0)
    correlation = _correlation(windows.template, sampled[..., 0], weight)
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
    inverse = np.divide(1.0, determinant, out=np.zeros_like(determinant), where=determinant > 1e-6)
    step = np.empty_like(b)
    step[:, 0] = (vv * b[:, 0] - uv * b[:, 1]) * inverse
    step[:, 1] = (uu * b[:, 1] - uv * b[:, 0]) * inverse
    return step


def _correlation(template: np.ndarray, patch: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation (N,) of template and patch over the weighted pixels."""
    count = np.maximum(weight.sum(1), 1.0)
    a = template - (np.einsum('np,np->n', weight, template) / count)[:, None]
    b = patch - (np.einsum('np,np->n', weight, patch) / count)[:, None]
    weighted_a, weighted_b = weight * a, weight * b
    numerator = np.einsum('np,np->n', weighted_a, b)
    denominator = np.sqrt(
        np.einsum('np,np->n', weighted_a, a) * np.einsum('np,np->n', weighted_b, b)
    )
    return np.where(denominator > 0, numerator / np.maximum(denominator, 1e-12), 0.0)
