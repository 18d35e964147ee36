"""`tadf-eval DATA_DIR --method fit|tadf|endosurf|direct ... --out DIR`: offline evaluation."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from tadf_ros.cli.common import run_command
from tadf_ros.cli.progress import ProgressBar
from tadf_ros.errors import CommandError, ConfigError
from tadf_ros.evaluation.offline import METHODS, EvalOptions, evaluate
from tadf_ros.evaluation.report import table_markdown
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.model.config import TADFConfig
from tadf_ros.nodes.deformation_parameters import PARAMETERS as DEFORMATION_NODE_PARAMETERS
from tadf_ros.nodes.deformation_parameters import parameter_values, session_config
from tadf_ros.ros.parameters import ParameterSpec, config_from, config_parameters
from tadf_ros.tracking import GridSpec, LucasKanadeConfig

# the node parameters that shape what tadf-eval runs, declared by the nodes
TRACKER_PARAMETERS = {spec.name: spec for spec in config_parameters('lk', LucasKanadeConfig)}
DEFORMATION_PARAMETERS = {
    spec.name: spec
    for spec in DEFORMATION_NODE_PARAMETERS
    if spec.name.startswith(('fit.', 'stereo.'))
    or spec.name
    in (
        'depth_source',
        'depth.radius_px',
        'depth.fill_holes_px',
        'inputs.instrument_detection',
        'model.fill_without_depth',
    )
}


def node_values(items: list[str], specs: dict[str, ParameterSpec], option: str) -> dict:
    """['NAME:=VALUE', ...] -> {NAME: value}, each value read as YAML (a number as a float
    where the parameter is one) and checked as the node checks it."""
    values = {}
    for item in items:
        name, separator, text = item.partition(':=')
        if not separator:
            raise CommandError(f'{option} needs NAME:=VALUE, got {item!r}')
        spec = specs.get(name)
        if spec is None:
            raise CommandError(f'{option} takes {", ".join(specs)}; not {name!r}')
        value = yaml.safe_load(text)
        if isinstance(spec.default, float) and isinstance(value, str):
            with contextlib.suppress(ValueError):  # YAML reads 1e-3 as a string
                value = float(value)
        try:
            values[name] = spec.check(value)
        except ConfigError as error:
            raise CommandError(f'{option}: {error}') from None
    return values


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tadf-eval',
        description='Evaluate TADF, the EndoSurf baseline and the direct '
        'method on an EndoNeRF-format sequence: PSNR/SSIM(/LPIPS) on every 8th frame held out, '
        'MSE/MaxSE against the depth point cloud, errors against gt/ when present.',
    )
    parser.add_argument('data_dir', type=Path, help='EndoNeRF-format sequence folder')
    parser.add_argument(
        '--method',
        nargs='+',
        choices=METHODS,
        default=['tadf'],
        help='one or more methods (default tadf)',
    )
    parser.add_argument(
        '--noise',
        nargs='+',
        type=float,
        default=[0.0],
        help='share(s) of inputs x_o cleared at random ("w/ noise"; default 0)',
    )
    parser.add_argument(
        '--budget-seconds',
        type=float,
        default=600.0,
        help='training time per learned method (default 600)',
    )
    parser.add_argument(
        '--iterations',
        type=int,
        default=None,
        help='train this many iterations instead of a time budget',
    )
    parser.add_argument('--config', type=Path, help='model configuration YAML')
    parser.add_argument(
        '--track-loss',
        type=float,
        default=None,
        metavar='WEIGHT',
        help='weight of the track loss on the deformation field (not in the '
        "paper; applies to tadf and endosurf; default: the configuration's, "
        '0)',
    )
    parser.add_argument(
        '--export', type=Path, help="also copy the (first run's) deformation.npz here"
    )
    parser.add_argument('--query-uv', type=Path, help='float32 (N, 2) reference pixels (.npy)')
    parser.add_argument(
        '--query-stride',
        type=int,
        default=8,
        help='stride of the default query grid in px (default 8)',
    )
    parser.add_argument(
        '--eval-scale',
        type=float,
        default=0.25,
        help='resolution of rendered test views (default 0.25)',
    )
    parser.add_argument(
        '--report-at',
        nargs='*',
        type=float,
        default=[],
        help='training times (s) at which to record the error vs ground truth',
    )
    parser.add_argument(
        '--lpips-weights',
        type=Path,
        help='LPIPS (AlexNet) weights file; LPIPS is skipped without one',
    )
    parser.add_argument(
        '--tracker-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help="a tracker parameter the tracks are made with, as the node's (repeatable): "
        + ', '.join(TRACKER_PARAMETERS),
    )
    parser.add_argument(
        '--deformation-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='a deformation node parameter the depth, the instrument detection and the live '
        "methods take, as the node's (repeatable; depth_source:=topic reads depth/): "
        + ', '.join(DEFORMATION_PARAMETERS),
    )
    parser.add_argument('--out', type=Path, required=True, help='output folder')
    return parser


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.data_dir.is_dir():
        raise CommandError(f'{args.data_dir} is not a folder')
    config = TADFConfig.from_yaml(args.config) if args.config else TADFConfig()
    if args.track_loss is not None:
        if args.track_loss < 0:
            raise CommandError(f'--track-loss must not be negative, got {args.track_loss}')
        config.loss.track = args.track_loss
    query_uv = None
    if args.query_uv is not None:
        query_uv = np.load(args.query_uv).astype(np.float32)
        if query_uv.ndim != 2 or query_uv.shape[1] != 2:
            raise CommandError(f'{args.query_uv} must hold (N, 2) pixels, holds {query_uv.shape}')
    if args.lpips_weights is not None and not args.lpips_weights.exists():
        raise CommandError(f'LPIPS weights {args.lpips_weights} do not exist')
    tracker_values = node_values(args.tracker_param, TRACKER_PARAMETERS, '--tracker-param')
    deformation_values = parameter_values(
        node_values(args.deformation_param, DEFORMATION_PARAMETERS, '--deformation-param')
    )
    try:
        tracker_config = config_from(tracker_values, 'lk', LucasKanadeConfig)
        session = session_config(deformation_values)
    except ConfigError as error:
        raise CommandError(str(error)) from None
    data = SequenceData.load(
        args.data_dir,
        GridSpec(),
        deformation_values.inputs.instrument_detection,
        depth_fill_holes_px=session.depth.fill_holes_px,
        depth_source='stereo' if session.depth.source == 'stereo' else 'files',
        stereo=session.depth.stereo,
        tracker_config=tracker_config,
    )
    results = []
    for method in args.method:
        for noise in args.noise:
            options = EvalOptions(
                method=method,
                noise=noise,
                budget_seconds=args.budget_seconds,
                iterations=args.iterations,
                config=config,
                query_uv=query_uv,
                query_stride_px=args.query_stride,
                eval_scale=args.eval_scale,
                report_at_s=tuple(args.report_at),
                lpips_weights=args.lpips_weights,
                depth_radius_px=session.depth_radius_px,
                fit=session.fit,
                fill_without_depth=session.fill_without_depth,
            )
            run_dir = args.out / f'{method}_noise{noise:g}'
            result = evaluate(data, options, run_dir, ProgressBar(f'train {method}'))
            results.append(result)
            print(
                f'{method} (noise {noise:g}): '
                + json.dumps({k: result[k] for k in ('point_cloud', 'ground_truth') if k in result})
            )
    (args.out / 'metrics.json').write_text(json.dumps(results, indent=2))
    (args.out / 'table.md').write_text(table_markdown(results))
    if args.export is not None:
        args.export.parent.mkdir(parents=True, exist_ok=True)
        source = args.out / f'{args.method[0]}_noise{args.noise[0]:g}' / 'deformation.npz'
        args.export.write_bytes(source.read_bytes())
    print(args.out / 'table.md')
    return 0


def main() -> None:
    sys.exit(run_command(_main))


if __name__ == '__main__':
    main()
