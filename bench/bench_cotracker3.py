"""CoTracker3 speed: one 16-frame window (8 new frames) at 640 x 512 input, resized to the
model's 384 x 512, for 10 x 10 and 32 x 32 grids. Weights follow the fixture's rule (the
official ones are not obtainable here; speed does not depend on their values).

Run: .venv/bin/python bench/bench_cotracker3.py [--device cuda] [--grids 10 32]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from tadf_ros.tracking import GridSpec, grid_points
from tadf_ros.tracking.cotracker3 import fixture_state_dict, load_model
from tadf_ros.tracking.cotracker3.backend import CoTracker3Backend
from tadf_ros.tracking.cotracker3.model import CoTracker3Online


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--device', default='cuda' if torch.cuda.is_available() else 'cpu')
    parser.add_argument('--grids', type=int, nargs='+', default=[10, 32])
    parser.add_argument('--frames', type=int, default=24)
    args = parser.parse_args()
    keys = [(n, list(t.shape)) for n, t in CoTracker3Online().state_dict().items()]
    model = load_model(fixture_state_dict(keys), args.device)
    rng = np.random.default_rng(0)
    video = rng.integers(0, 256, (args.frames, 512, 640, 3), dtype=np.uint8)
    mask = np.zeros((512, 640), bool)
    print(f'device {args.device}, torch threads {torch.get_num_threads()}')
    print(
        '| grid | ms per window (8 new frames) | ms per frame | latency (frames) |\n'
        '|---|---|---|---|'
    )
    for grid in args.grids:
        backend = CoTracker3Backend(model)
        backend.start(video[0], grid_points(640, 512, GridSpec(grid, grid)), mask)
        windows = []
        for index in range(1, args.frames):
            start = time.perf_counter()
            ready = backend.track(video[index], mask)
            if args.device == 'cuda':
                torch.cuda.synchronize()
            if ready:
                windows.append(time.perf_counter() - start)
        per_window = 1000 * float(np.median(windows))
        print(
            f'| {grid} x {grid} | {per_window:.0f} | {per_window / backend.step:.0f} | '
            f'{backend.latency_frames} |'
        )


if __name__ == '__main__':
    main()
