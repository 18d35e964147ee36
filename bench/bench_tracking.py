"""Tracker accuracy against phantom ground truth and per-frame speed at 640 x 512.

Run: .venv/bin/python bench/bench_tracking.py [--clean DIR] [--noisy DIR]
(without folders, the phantoms are generated into a temporary folder first)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from tadf_ros.allocator import keep_freed_memory
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.evaluation.track_metrics import track_accuracy
from tadf_ros.tracking import GridSpec, GridTracker, LucasKanadeTracker


def accuracy(root: Path, grid: int = 32) -> dict:
    sequence = EndoNerfSequence(root)
    gt = load_ground_truth(root)
    tracker = GridTracker(GridSpec(grid, grid), LucasKanadeTracker(grid_shape=(grid, grid)))
    points, visible = [], []
    for frame in sequence:
        result = tracker.process(frame.rgb, frame.excluded)
        points.append(result.points)
        visible.append(result.visible)
    points, visible = np.array(points), np.array(visible)
    truth = ground_truth_at_pixels(gt, points[0])
    true, true_visible = truth.tracks, truth.visible
    tracked = track_accuracy(points, visible, true, true_visible)
    still = track_accuracy(np.repeat(points[:1], len(points), 0), visible, true, true_visible)
    return {'tracked': tracked, 'standing_still': still}


def speed(root: Path, grids=(16, 32, 64)) -> dict[int, float]:
    frames = [f for f in EndoNerfSequence(root)][:40]
    timings = {}
    for grid in grids:
        tracker = GridTracker(GridSpec(grid, grid), LucasKanadeTracker(grid_shape=(grid, grid)))
        tracker.process(frames[0].rgb, frames[0].excluded)
        times = []
        for frame in frames[1:]:
            start = time.perf_counter()
            tracker.process(frame.rgb, frame.excluded)
            times.append(time.perf_counter() - start)
        timings[grid] = 1000 * float(np.median(times))
    return timings


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--clean', type=Path)
    parser.add_argument('--noisy', type=Path)
    args = parser.parse_args()
    keep_freed_memory()  # as the nodes keep it: a frame's temporaries do not fault in again
    with tempfile.TemporaryDirectory() as folder:
        clean = args.clean or write_phantom(Path(folder) / 'clean', PhantomConfig(seed=0))
        noisy = args.noisy or write_phantom(
            Path(folder) / 'noisy',
            PhantomConfig(
                seed=1, depth_noise_m=0.0005, depth_dropout=0.02, highlights=True, texture_poor=True
            ),
        )
        print(
            '| phantom | tracker | δ_avg | <1 px | median EPE (px) | p95 EPE (px) | '
            'occlusion accuracy |\n|---|---|---|---|---|---|---|'
        )
        for name, root in (
            ('tool, clean', clean),
            ('tool, depth noise + highlights + texture-poor', noisy),
        ):
            for label, result in accuracy(root).items():
                print(
                    f'| {name} | {label} | {result.delta_avg:.3f} | {result.within[1]:.3f} | '
                    f'{result.median_epe_px:.3f} | {result.p95_epe_px:.3f} | '
                    f'{result.occlusion_accuracy:.3f} |'
                )
        print('\n| grid | median ms per 640 x 512 frame (tracking + interpolation) |\n|---|---|')
        for grid, ms in speed(clean).items():
            print(f'| {grid} x {grid} | {ms:.1f} |')


if __name__ == '__main__':
    main()
