"""The live fit against `direct` on phantoms with ground truth, as the deformation node runs
them (the tracker's dense fields, default parameters): RMSE from a third of the sequence on,
on the points both estimate and over all tissue points (an unestimated point counting as zero
motion), the points within 20 px of an instrument, the fit's time per frame, and the
calibration table of sigma (points grouped by sigma into tenths: measured RMSE / mean sigma).

Run: .venv/bin/python bench/bench_fit.py PHANTOM_DIR [PHANTOM_DIR ...]
(make phantoms with tadf-phantom, e.g. `--depth-noise-mm 0.5 --highlights`, `--tool-sweep`)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from tadf_ros.data.ground_truth import ground_truth_at_pixels
from tadf_ros.evaluation.offline import SequenceData
from tadf_ros.geometry.direct import NeighbourhoodCheck, direct_deformation, reference_points
from tadf_ros.geometry.frame_fit import FrameFitter
from tadf_ros.geometry.pinhole import nearest_pixel, regular_query_grid
from tadf_ros.tracking import GridSpec


def _rmse_mm(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(errors**2)) * 1e3) if errors.size else float('nan')


def run(root: Path) -> None:
    data = SequenceData.load(root, GridSpec())
    frames, intrinsics = data.frames, data.sequence.intrinsics
    width, height = data.sequence.width, data.sequence.height
    uv = regular_query_grid(width, height, 8)
    x_ref = reference_points(uv, frames[0].depth_m, intrinsics, depth_radius_px=4)
    column, row = nearest_pixel(uv, width, height)
    fitter = FrameFitter(uv, x_ref, frames[0].depth_m, frames[0].tool_mask[row, column], intrinsics)
    check = NeighbourhoodCheck(uv, 0.003)
    truth_at = ground_truth_at_pixels(data.gt, uv)
    truth = truth_at.deformation
    direct, fit, sigma, seconds = [], [], [], []
    for index, frame in enumerate(frames):
        direct.append(
            check(
                direct_deformation(
                    uv,
                    x_ref,
                    data.fields[index],
                    frame.depth_m,
                    intrinsics,
                    frame.tool_mask,
                    depth_radius_px=4,
                )
            )
        )
        started = time.perf_counter()
        result = fitter.fit(data.fields[index], frame.depth_m, frame.tool_mask)
        seconds.append(time.perf_counter() - started)
        fit.append(result.delta)
        sigma.append(result.sigma)
    start = len(frames) // 3
    tissue = np.isfinite(truth[start:]).all(axis=-1)
    motion = np.linalg.norm(np.nan_to_num(truth[start:]), axis=-1)
    near = np.zeros_like(tissue)
    for t in range(start, len(frames)):
        mask = frames[t].tool_mask.astype(np.uint8)
        if mask.any():
            distance = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 5)
            pixel = np.clip(np.rint(truth_at.tracks[t]).astype(int), 0, [width - 1, height - 1])
            away = distance[pixel[:, 1], pixel[:, 0]]
            near[t - start] = (away > 0) & (away <= 20) & truth_at.visible[t]
    estimates = {'direct': np.stack(direct)[start:], 'fit': np.stack(fit)[start:]}
    both = tissue & np.isfinite(estimates['direct']).all(-1) & np.isfinite(estimates['fit']).all(-1)
    print(f'\n{root.name}: {len(frames)} frames, {len(uv)} points, frames {start}- scored')
    print(
        '| estimate | RMSE on both (mm) | RMSE all tissue (mm) | coverage | within 20 px of '
        'the instrument: share within 0.5 mm |'
    )
    print('|---|---|---|---|---|')
    for name, delta in estimates.items():
        error = np.linalg.norm(delta - truth[start:], axis=-1)
        known = np.isfinite(error)
        everywhere = np.where(known, error, motion)[tissue]
        near_ok = np.where(known, error, np.inf)[near & tissue] <= 0.5e-3
        print(
            f'| {name} | {_rmse_mm(error[both]):.3f} | {_rmse_mm(everywhere):.3f} | '
            f'{known[tissue].mean():.3f} | '
            f'{near_ok.mean() if near_ok.size else float("nan"):.3f} ({near_ok.size}) |'
        )
    times = np.array(seconds[1:]) * 1e3
    print(f'fit: {np.median(times):.1f} ms median, {np.percentile(times, 95):.1f} ms p95 per frame')
    error = np.linalg.norm(estimates['fit'] - truth[start:], axis=-1)[tissue]
    predicted = np.stack(sigma)[start:][tissue]
    order = np.argsort(predicted)
    tenths = [
        (_rmse_mm(error[part]), float(predicted[part].mean() * 1e3))
        for part in np.array_split(order, 10)
    ]
    print(
        'sigma tenths, measured RMSE / mean sigma (mm): '
        + ' '.join(f'{measured:.3f}/{mean:.3f}' for measured, mean in tenths)
    )
    print(
        'ratios: '
        + ' '.join(f'{measured / mean:.2f}' for measured, mean in tenths)
        + f'; highest / lowest tenth RMSE {tenths[-1][0] / tenths[0][0]:.1f}'
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('sequences', type=Path, nargs='+')
    for root in parser.parse_args().sequences:
        run(root)


if __name__ == '__main__':
    main()
