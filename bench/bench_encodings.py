"""Appearance encodings of the radiance field: tri-plane features (default) against
EndoSurf's frequency encoding, on a textured plane moved sideways by a known amount.

Prints seconds per iteration and the error of the recovered shift after N iterations.
Run: .venv/bin/python bench/bench_encodings.py [--iterations 300]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))

from test_model import _rigid_scene, small_config  # noqa: E402

from tadf_ros.geometry.pinhole import depth_to_points, regular_query_grid  # noqa: E402
from tadf_ros.geometry.track_field import DenseTrackField
from tadf_ros.model.trainer import Trainer  # noqa: E402


def run(encoding: str, iterations: int) -> tuple[float, float, float]:
    intrinsics, depth, images, fields = _rigid_scene(shift_px=3.0)
    config = small_config(train_scale=1.0, learning_rate=3e-3)
    config.radiance.position_encoding = encoding
    trainer = Trainer.for_reference(config, intrinsics, depth, 0, recent_ray_fraction=0.0)
    excluded = np.zeros(depth.shape, bool)
    for t, (image, field) in enumerate(zip(images, fields, strict=True)):
        trainer.add_frame(t * 10**8, image, depth, excluded, DenseTrackField(field))
    start = time.perf_counter()
    for _ in range(iterations):
        losses = trainer.step()
    seconds = (time.perf_counter() - start) / iterations
    uv = regular_query_grid(64, 48, 8)
    x_ref = depth_to_points(depth, intrinsics)[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    truth = np.array([3 * 3.0 * 0.08 / 60.0, 0.0, 0.0])
    error = np.median(
        np.linalg.norm(trainer.deformation(x_ref, 3 * 10**8, fields[3]) - truth, axis=1)
    )
    return seconds, error * 1000, losses['color']


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--iterations', type=int, default=300)
    args = parser.parse_args()
    print(f'rigid shift of 12 mm, {args.iterations} iterations\n')
    print(
        '| radiance position encoding | s / iteration | median error (mm) | colour L1 |\n'
        '|---|---|---|---|'
    )
    for encoding in ('planes', 'frequency'):
        seconds, error, color = run(encoding, args.iterations)
        print(f'| {encoding} | {seconds:.3f} | {error:.2f} | {color:.4f} |')


if __name__ == '__main__':
    main()
