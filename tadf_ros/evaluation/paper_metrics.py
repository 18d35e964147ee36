"""The paper's metrics: masked PSNR / SSIM / LPIPS, deformation MSE / MaxSE against the depth
point cloud, and errors against ground truth."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def psnr(predicted: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR (dB) of images in [0, 1] over ``mask`` (True = scored pixel)."""
    error = (np.asarray(predicted, np.float64) - np.asarray(target, np.float64)) ** 2
    if mask is not None:
        error = error[mask]
    mse = float(error.mean())
    return float('inf') if mse == 0 else float(10 * np.log10(1.0 / mse))


def ssim(predicted: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean SSIM (images in [0, 1], Gaussian window as in the paper) over ``mask``."""
    from skimage.metrics import structural_similarity

    _, full = structural_similarity(
        np.asarray(predicted, np.float64),
        np.asarray(target, np.float64),
        channel_axis=2,
        data_range=1.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        full=True,
    )
    full = full.mean(axis=2)
    return float(full[mask].mean() if mask is not None else full.mean())


def point_cloud_errors(deformed_m: np.ndarray, cloud_m: np.ndarray) -> tuple[float, float]:
    """(MSE, MaxSE) in mm² of deformed points against their nearest points of a cloud."""
    deformed = deformed_m[np.isfinite(deformed_m).all(axis=1)]
    cloud = cloud_m[np.isfinite(cloud_m).all(axis=1)]
    if len(deformed) == 0 or len(cloud) == 0:
        return float('nan'), float('nan')
    distance, _ = cKDTree(cloud).query(deformed, workers=-1)
    squared = (distance * 1000) ** 2
    return float(squared.mean()), float(squared.max())


def ground_truth_errors(
    estimated_m: np.ndarray, true_m: np.ndarray, include: np.ndarray | None = None
) -> dict[str, float]:
    """RMSE, median, max and 95th percentile (mm) of |Δx - Δx_gt| over known points."""
    known = np.isfinite(estimated_m).all(axis=-1) & np.isfinite(true_m).all(axis=-1)
    if include is not None:
        known &= include
    if not known.any():
        return {
            'rmse_mm': float('nan'),
            'median_mm': float('nan'),
            'max_mm': float('nan'),
            'p95_mm': float('nan'),
            'points': 0,
        }
    error = np.linalg.norm(estimated_m[known] - true_m[known], axis=-1) * 1000
    return {
        'rmse_mm': float(np.sqrt((error**2).mean())),
        'median_mm': float(np.median(error)),
        'max_mm': float(error.max()),
        'p95_mm': float(np.percentile(error, 95)),
        'points': int(known.sum()),
    }
