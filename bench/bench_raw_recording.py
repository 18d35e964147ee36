"""Raw recordings against rectified ones, through both nodes: each phantom of a family
(`bench_fit.family`, shortened to --frames) written twice as a stereo bag without depth, once
rectified and once as raw cameras with a drawn plumb_bob distortion and a drawn rotation of the
right camera see it; `tadf-demo --train-after 0` (model off, stereo depth) on each, and with
--code-path the raw bag again under other code (an older checkout, as PYTHONPATH); prints the
published positions' (`x y z`) and the displacements' RMSE against the truth.

Run: .venv/bin/python bench/bench_raw_recording.py --family SEED [--members 4] [--frames 30]
     [--code-path /tmp/old]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench_fit import family
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.data.phantom import reference_positions, write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.evaluation.paper_metrics import ground_truth_errors


def _errors_mm(config: PhantomConfig, sequence: Path, out: Path) -> tuple[str, float, float]:
    export = DeformationExport.load(out / 'deformation.npz')
    true = ground_truth_at_pixels(load_ground_truth(sequence), export.uv).deformation
    published = export.positions
    truth = reference_positions(config, export.uv)[None] + true
    positions = ground_truth_errors(published[1:], truth[1:])
    delta = ground_truth_errors(export.delta[1:], true[1:])
    published_share = json.loads((out / 'report.json').read_text())['summary']
    return (
        f'{positions["rmse_mm"]:.3f} ({positions["median_mm"]:.3f})',
        delta['rmse_mm'],
        published_share['frames_with_points'] / published_share['frames'],
    )


def _demo(bag: Path, out: Path, code_path: str | None) -> None:
    environment = dict(os.environ)
    if code_path:
        # `python -m` would put the working directory (this checkout) before PYTHONPATH
        environment.update(PYTHONPATH=code_path, PYTHONSAFEPATH='1')
    command = [
        sys.executable, '-m', 'tadf_ros.cli.demo', '--input', str(bag), '--out', str(out),
        '--train-after', '0', '--deformation-param', 'depth_source:=stereo',
        '--deformation-param', 'model.enabled:=false',
    ]  # fmt: skip
    subprocess.run(command, check=True, capture_output=True, env=environment)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--family', type=int, required=True)
    parser.add_argument('--members', type=int, default=4)
    parser.add_argument('--frames', type=int, default=30)
    parser.add_argument('--code-path', help='PYTHONPATH of the code that runs the raw bags')
    options = parser.parse_args()
    rng = np.random.default_rng(options.family + 1000)
    runs = ['rectified', 'raw'] + (['raw, other code'] if options.code_path else [])
    print(f'member | lens k1 k2, right R | positions RMSE (median), mm | Δx RMSE (mm) | '
          f'frames published; each {" / ".join(runs)}')  # fmt: skip
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        for index, (config, _) in enumerate(family(options.family, options.members)):
            config = replace(config, frames=options.frames)
            sequence = write_phantom(root / f'seq{index}', config)
            lens = [f'{rng.uniform(-0.3, -0.1):.3f}', f'{rng.uniform(0.0, 0.1):.3f}', '0', '0']
            rotation = f'{rng.choice([-1, 1]) * rng.uniform(0.3, 2.0):.2f}'
            lens_options = ['--raw-distortion', *lens, '0', '--raw-right-rotation-deg', rotation]
            results = []
            for name in runs:
                bag = root / f'{name.split(",")[0]}{index}'
                if not bag.exists():
                    subprocess.run(
                        [sys.executable, '-m', 'tadf_ros.cli.bag_from_endonerf', str(sequence),
                         str(bag), '--leave-out', 'depth',
                         *(lens_options if name != 'rectified' else [])],
                        check=True, capture_output=True,
                    )  # fmt: skip
                out = root / f'out{len(results)}_{index}'
                _demo(bag, out, options.code_path if name == 'raw, other code' else None)
                results.append(_errors_mm(config, sequence, out))
            print(
                f'{index} ({config.tool_entry}, pull {config.pull_m * 1e3:.1f}/'
                f'{config.pull_radius_m * 1e3:.1f} mm) | {lens[0]} {lens[1]}, {rotation} deg | '
                + ' | '.join(
                    ' / '.join(str(r[column]) if column == 0 else f'{r[column]:.3f}' if column == 1
                               else f'{r[column]:.2f}' for r in results)
                    for column in range(3)
                ),
                flush=True,
            )  # fmt: skip


if __name__ == '__main__':
    main()
