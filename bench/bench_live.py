"""The model on the live topics: a phantom bag replayed at 15 Hz through both nodes
(`tadf-demo`), once with the model and once direct only, scored against ground truth.

Prints the frame and time at which the model took over, the live training rate (the
deformation node's diagnostics) next to the offline rate of the same configuration, the causal
RMSE before and after the takeover for both runs, latency and drops.

Run: .venv/bin/python bench/bench_live.py [--frames 150] [--size 320x256] [--out DIR]
     [--deformation-param NAME:=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tadf_ros.cli.common import parse_size
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.evaluation.paper_metrics import ground_truth_errors

FPS = 15.0


def demo_summary(sequence: Path, out: Path, parameters: list[str]) -> dict:
    """`tadf-demo --train-after 0` on ``sequence`` into ``out`` with these deformation node
    parameters (NAME:=VALUE); its report's summary."""
    command = [
        sys.executable,
        '-m',
        'tadf_ros.cli.demo',
        '--input',
        str(sequence),
        '--out',
        str(out),
        '--train-after',
        '0',
    ]
    for parameter in parameters:
        command += ['--deformation-param', parameter]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / 'report.json').read_text())['summary']


def _rmse(
    export: DeformationExport, true: np.ndarray, frames: slice, points: np.ndarray | None = None
) -> float:
    """RMSE (mm) over ``frames``, on the (frames, points) where ``points`` is True if given."""
    estimated = export.delta[frames].astype(np.float64)
    if points is not None:
        estimated = np.where(points[frames][..., None], estimated, np.nan)
    return (
        ground_truth_errors(estimated, true[frames])['rmse_mm'] if len(estimated) else float('nan')
    )


def _known(export: DeformationExport) -> np.ndarray:
    return np.isfinite(export.delta).all(axis=-1)


def _offline_rate(sequence: Path, parameters: list[str], seconds: float = 20.0) -> float:
    """Iterations/s of the node's model configuration trained alone on the sequence."""
    from tadf_ros.data.endonerf import EndoNerfSequence
    from tadf_ros.model.trainer import Trainer
    from tadf_ros.nodes.deformation_parameters import PARAMETERS, parameter_values, session_config

    defaults = {spec.name: spec.default for spec in PARAMETERS}
    given = {}
    for parameter in parameters:
        name, value = parameter.split(':=', 1)
        default = defaults[name]
        given[name] = value == 'true' if isinstance(default, bool) else type(default)(value)
    config = session_config(parameter_values(given)).model
    frames = list(EndoNerfSequence(sequence))
    trainer = Trainer.for_reference(
        config, EndoNerfSequence(sequence).intrinsics, frames[0].depth_m, 0, frames[0].excluded
    )
    for index, frame in enumerate(frames):
        trainer.add_frame(round(index * 1e9 / FPS), frame.rgb, frame.depth_m, frame.excluded, None)
    trainer.step()
    start, iterations = time.monotonic(), 0
    while time.monotonic() - start < seconds:
        trainer.step()
        iterations += 1
    return iterations / (time.monotonic() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=150)
    parser.add_argument('--size', type=parse_size, default=(320, 256))
    parser.add_argument('--out', type=Path)
    parser.add_argument('--deformation-param', action='append', default=[])
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_live_'))
    sequence = out / 'sequence'
    if not (sequence / 'gt').is_dir():
        write_phantom(
            sequence, PhantomConfig(frames=args.frames, width=args.size[0], height=args.size[1])
        )
    runs = {
        'model': demo_summary(sequence, out / 'model', args.deformation_param),
        'direct only': demo_summary(
            sequence, out / 'direct', [*args.deformation_param, 'model.enabled:=false']
        ),
    }
    exports = {
        name: DeformationExport.load(out / folder / 'deformation.npz')
        for name, folder in (('model', 'model'), ('direct only', 'direct'))
    }
    true = ground_truth_at_pixels(load_ground_truth(sequence), exports['model'].uv).deformation
    takeover = runs['model']['model_takes_over_at_frame']
    split = takeover if takeover is not None else len(true)
    print(
        f'{args.frames} frames {args.size[0]} x {args.size[1]} at {FPS:g} Hz; parameters: '
        f'{" ".join(args.deformation_param) or "defaults"}'
    )
    print(
        f'model takes over at frame {takeover}'
        + (f' ({takeover / FPS:.1f} s after the first frame)' if takeover is not None else '')
    )
    live = runs['model']['deformation'].get('training_iterations_per_s', 'nan')
    print(
        f'training: live {live} it/s (last diagnostics), offline '
        f'{_offline_rate(sequence, args.deformation_param):.2f} it/s'
    )
    # after the takeover the model also estimates points without depth, which direct leaves
    # NaN: errors are compared on the points both runs estimate, those points apart
    both = _known(exports['model']) & _known(exports['direct only'])
    model_only = _known(exports['model']) & ~_known(exports['direct only'])
    print(
        '\n| run | RMSE before takeover (mm) | RMSE after, points both estimate (mm) | RMSE all '
        '(mm) | latency median (ms) | latency p95 (ms) | dropped frames | published |\n'
        '|---|---|---|---|---|---|---|---|'
    )
    for name, summary in runs.items():
        export, node = exports[name], summary['deformation']
        drops = int(node.get('worker_dropped_frames', 0)) + int(node.get('skipped_inputs', 0))
        print(
            f'| {name} | {_rmse(export, true, slice(1, split)):.3f} | '
            f'{_rmse(export, true, slice(split, None), both):.3f} | '
            f'{_rmse(export, true, slice(1, None)):.3f} | {node.get("latency_median_ms")} | '
            f'{node.get("latency_p95_ms")} | {drops} | {summary["frames_with_points"]}/'
            f'{summary["frames"]} |'
        )
    print(
        f'\nafter the takeover the model also estimated {int(model_only[split:].sum())} point '
        f'values without measured depth: RMSE '
        f'{_rmse(exports["model"], true, slice(split, None), model_only):.3f} mm'
    )
    print(f'\noutputs in {out}')


if __name__ == '__main__':
    main()
