"""Stereo (SGBM) as `depth_source: stereo` uses it: depth against the phantom's true depth, and
disparity against the structured-light ground truth of a real SCARED frame; with --family,
the reference frame of each stereo member of `bench_fit.py`'s family of that seed against its
exact surface.

Run: .venv/bin/python bench/bench_stereo.py [--shared ../shared] [--family SEED [--members 8]]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from bench_fit import _materialised, family
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.phantom import reference_positions, render
from tadf_ros.data.phantom_scene import PhantomConfig, PhantomScene
from tadf_ros.geometry.depth_smoothing import robust_local_depth
from tadf_ros.geometry.stereo import StereoConfig, stereo_depth, stereo_disparity

# the SCARED frame has no calibration: its disparity ranges are given in pixels (24-31 px
# there), with the matcher's other settings
SCARED_CONFIGS = [
    (64, StereoConfig(block_size=5, uniqueness_ratio=10, refine_radius_px=0)),
    (64, StereoConfig(block_size=5, uniqueness_ratio=10, refine_radius_px=3)),
    (64, StereoConfig(block_size=5, uniqueness_ratio=10, refine_radius_px=11)),
    (32, StereoConfig(block_size=5, uniqueness_ratio=10)),
    (64, StereoConfig(block_size=5, uniqueness_ratio=10)),
    (128, StereoConfig(block_size=5, uniqueness_ratio=10)),
    (64, StereoConfig(block_size=7, uniqueness_ratio=10)),
    (64, StereoConfig(block_size=9, uniqueness_ratio=10)),
    (64, StereoConfig(block_size=5, uniqueness_ratio=5)),
    (64, StereoConfig(block_size=9, uniqueness_ratio=5)),
    (64, StereoConfig(block_size=11, uniqueness_ratio=5)),
]


def scared(folder: Path) -> None:
    """End-point error and bad-pixel shares on the non-occluded ground-truth pixels."""
    left, right = (
        cv2.cvtColor(cv2.imread(str(folder / name)), cv2.COLOR_BGR2RGB)
        for name in ('left.png', 'right.png')
    )
    truth = cv2.imread(str(folder / 'disparity.tiff'), cv2.IMREAD_UNCHANGED)
    scored = cv2.imread(str(folder / 'occlusion.png'), cv2.IMREAD_GRAYSCALE) == 255
    print(
        f'\nSCARED {folder.name} ({left.shape[1]} x {left.shape[0]}, {scored.sum()} '
        'non-occluded ground-truth pixels)\n\n'
        '| disparities | block | uniqueness | refinement radius | valid share | EPE (px) | median '
        '(px) | > 1 px | > 3 px | ms |\n|---|---|---|---|---|---|---|---|---|---|'
    )
    for disparities, config in SCARED_CONFIGS:
        start = time.perf_counter()
        disparity = stereo_disparity(left, right, disparities, config)
        elapsed = 1000 * (time.perf_counter() - start)
        found = np.isfinite(disparity[scored])
        error = np.abs(disparity[scored] - truth[scored])[found]
        print(
            f'| {disparities} | {config.block_size} | {config.uniqueness_ratio} | '
            f'{config.refine_radius_px} | {found.mean():.3f} | {error.mean():.3f} | '
            f'{np.median(error):.3f} | {(error > 1).mean():.3f} | '
            f'{(error > 3).mean():.3f} | {elapsed:.0f} |'
        )
    print(
        '\nEPE and bad-pixel shares are over the pixels SGBM matched (valid share of the '
        'scored ones).'
    )
    depth_radius(left, right, truth, scored)


def depth_radius(
    left: np.ndarray, right: np.ndarray, truth: np.ndarray, scored: np.ndarray, samples: int = 20000
) -> None:
    """The robust local mean that `depth.radius_px` takes of the depth, here of the
    disparity (locally the same within its 5 % band), against the ground truth."""
    disparity = stereo_disparity(left, right, 64)
    rows, columns = np.nonzero(scored & np.isfinite(disparity))
    chosen = np.random.default_rng(0).choice(len(rows), min(samples, len(rows)), replace=False)
    rows, columns = rows[chosen], columns[chosen]
    print(
        f'\nRobust local mean of the disparity (depth.radius_px), {len(rows)} matched '
        'non-occluded pixels\n\n| radius (px) | EPE (px) | median (px) | > 1 px |\n'
        '|---|---|---|---|'
    )
    for radius in (0, 2, 4, 7):
        estimate = (
            disparity[rows, columns]
            if radius == 0
            else robust_local_depth(disparity, rows, columns, radius)
        )
        error = np.abs(estimate - truth[rows, columns])[np.isfinite(estimate)]
        print(
            f'| {radius} | {error.mean():.3f} | {np.median(error):.3f} | {(error > 1).mean():.3f} |'
        )


def phantom() -> None:
    config = PhantomConfig(frames=60)
    scene = PhantomScene(config)
    print(
        '| frame | valid share | median error (mm) | p95 error (mm) | ms |\n|---|---|---|---|---|'
    )
    for frame in (0, 20, 40):
        left = render(scene, frame)
        right = render(scene, frame, camera_x=config.baseline_m)
        start = time.perf_counter()
        depth = stereo_depth(
            left.rgb, right.rgb, config.intrinsics, config.baseline_m, StereoConfig()
        ).depth_m
        elapsed = 1000 * (time.perf_counter() - start)
        valid = np.isfinite(depth) & ~left.tool_mask
        error = np.abs(depth - left.depth_m)[valid] * 1000
        print(
            f'| {frame} | {valid.mean():.3f} | {np.median(error):.3f} | '
            f'{np.percentile(error, 95):.3f} | {elapsed:.0f} |'
        )


def family_references(seed: int, members: int, cache: Path) -> None:
    """Each stereo member's reference frame, matched as the nodes match it, against the exact
    surface: disparity error (px) and depth error (mm) over the matched tissue pixels."""
    print(
        f'\nThe stereo members of family {seed}, frame 0 against the exact surface\n\n'
        '| member | matched | disparity: median abs error, mean error (px) | depth: RMSE, median, '
        'p90 (mm) |\n|---|---|---|---|'
    )
    for index, (config, source) in enumerate(family(seed, members)):
        if source != 'stereo':
            continue
        sequence = EndoNerfSequence(_materialised(config, cache))
        reference = sequence.frame(0)
        assert reference.right_rgb is not None  # a phantom has right/
        tissue = ~reference.excluded
        focal_baseline = sequence.intrinsics.fx * sequence.baseline_m
        rows, columns = np.mgrid[0 : sequence.height, 0 : sequence.width]
        pixels = np.stack([columns.ravel(), rows.ravel()], 1).astype(np.float64)
        depth = reference_positions(config, pixels)[:, 2].reshape(tissue.shape)
        disparity = stereo_disparity(
            reference.rgb,
            reference.right_rgb,
            StereoConfig().num_disparities(sequence.intrinsics, sequence.baseline_m),
        )
        scored = np.isfinite(disparity) & tissue
        error_px = (disparity - focal_baseline / depth)[scored]
        error_mm = np.abs(focal_baseline / disparity - depth)[scored] * 1000
        print(
            f'| {index} | {scored.sum() / tissue.sum():.3f} | {np.median(np.abs(error_px)):.3f}, '
            f'{error_px.mean():+.3f} | {np.sqrt(np.mean(error_mm**2)):.3f}, '
            f'{np.median(error_mm):.3f}, {np.percentile(error_mm, 90):.3f} |'
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--shared',
        type=Path,
        default=Path(__file__).resolve().parents[1] / '..' / 'shared',
        help="the project's shared folder (default ../shared)",
    )
    parser.add_argument('--family', type=int, help="score bench_fit.py's family of this seed")
    parser.add_argument('--members', type=int, default=8, help='phantoms in the family')
    parser.add_argument(
        '--cache', type=Path, default=Path('/tmp/tadf-family'), help='where phantoms are kept'
    )
    args = parser.parse_args()
    if args.family is not None:
        family_references(args.family, args.members, args.cache)
        return
    phantom()
    scared(args.shared / 'real' / 'scared_d1k2')


if __name__ == '__main__':
    main()
