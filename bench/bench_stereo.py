"""Stereo depth (SGBM) against the phantom's true depth, as `depth_source: stereo` uses it.

Run: .venv/bin/python bench/bench_stereo.py
"""

from __future__ import annotations

import time

import numpy as np

from tadf_ros.data.phantom import PhantomConfig, PhantomScene, render
from tadf_ros.geometry.stereo import StereoConfig, stereo_depth


def main() -> None:
    config = PhantomConfig(frames=60)
    scene = PhantomScene(config)
    print('| frame | valid share | median error (mm) | p95 error (mm) | ms |\n'
          '|---|---|---|---|---|')
    for frame in (0, 20, 40):
        left = render(scene, frame)
        right = render(scene, frame, camera_x=config.baseline_m)
        start = time.perf_counter()
        depth = stereo_depth(left.rgb, right.rgb, config.intrinsics, config.baseline_m,
                             StereoConfig())
        elapsed = 1000 * (time.perf_counter() - start)
        valid = np.isfinite(depth) & ~left.tool_mask
        error = np.abs(depth - left.depth_m)[valid] * 1000
        print(f'| {frame} | {valid.mean():.3f} | {np.median(error):.3f} | '
              f'{np.percentile(error, 95):.3f} | {elapsed:.0f} |')


if __name__ == '__main__':
    main()
