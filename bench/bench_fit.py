"""The live fit against `direct` on phantoms with ground truth, as the deformation node runs
them (the tracker's dense fields, default parameters), from a third of the sequence on:

- RMSE on the points both estimate and over all tissue points (an unestimated point counting
  as zero motion);
- where the tissue truly moved more than 2 mm: the median published / true motion and the RMSE;
- visible tissue within 20 px of an instrument: the RMSE and the share within 0.5 mm;
- the key points an instrument uncovers that the tracker sees again within 5 frames (all, and
  on phantoms those that stay a window's half-width clear of the instrument);
- the fit's time per frame (freed memory kept for reuse, as the nodes keep it), the fusion
  of the frame's depth into the canonical depths within it and the canonical positions as
  published after it; the calibration of sigma (points grouped
  by sigma into tenths: measured RMSE / mean sigma), and how many positions more than 1 mm off
  were more than 3 x their sigma off (confidently wrong);
- on phantoms (their phantom.yaml), the published positions (x y z) against the exact surface,
  and the reference points as measured and as fused by the last frame.

With `--masks detected` the estimates see no mask files, as from a driver that gives none:
the instruments are found by colour as the nodes find them (`inputs.instrument_detection`'s
default), while the scores still take the instrument from the sequence's masks.

Run: .venv/bin/python bench/bench_fit.py PHANTOM_DIR [PHANTOM_DIR ...] [--fit FIELD=VALUE ...]
  [--lk FIELD=VALUE ...] [--masks detected]
  or .venv/bin/python bench/bench_fit.py --family SEED [--members 8] [--cache DIR]
The family: phantoms whose parameters are drawn from wide ranges with the family's seed (pull
radius 2-10 mm, pull 2-8 mm, the tool from each side and corner, depth in whole mm with or
without noise, stereo depth, poor texture, highlights); tune on one family, report another.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import tempfile
import time
from dataclasses import asdict
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np
import yaml

from tadf_ros.allocator import keep_freed_memory
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import ground_truth_at_pixels
from tadf_ros.data.phantom import reference_positions, write_phantom
from tadf_ros.data.phantom_scene import TOOL_ENTRIES, PhantomConfig
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.geometry.direct import NeighbourhoodCheck, direct_deformation, reference_points
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.frame_fit import FrameFitter
from tadf_ros.geometry.mesh import MeshColouring, depth_mesh
from tadf_ros.geometry.pinhole import nearest_pixel, project, regular_query_grid, sample_bilinear
from tadf_ros.tracking import GridSpec, LucasKanadeConfig

MOVED_M = 0.002
NEAR_TOOL_PX = 20
WRONG_M = 0.001  # a position this far off is wrong for a robot aiming at it
REACQUIRE_FRAMES = 5
CLEAR_PX = LucasKanadeConfig().window_px // 2


class TimedFitter(FrameFitter):
    """The node's fitter, timing the fusion of each frame's depth into the canonical depths."""

    fusion_seconds: list[float]

    def _fuse(self, *args: np.ndarray) -> None:
        started = time.perf_counter()
        super()._fuse(*args)
        self.fusion_seconds.append(time.perf_counter() - started)


def _rmse_mm(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(errors**2)) * 1e3) if errors.size else float('nan')


def family(seed: int, members: int) -> list[tuple[PhantomConfig, str]]:
    """Phantom configurations (and their depth source) drawn from wide ranges."""
    rng = np.random.default_rng(seed)
    entries = list(TOOL_ENTRIES)
    rng.shuffle(entries)
    configs = []
    for index in range(members):
        config = PhantomConfig(
            frames=90,
            width=320,
            height=256,
            seed=int(rng.integers(1000, 10**6)),
            pull_m=float(rng.uniform(0.002, 0.008)),
            pull_radius_m=float(rng.uniform(0.002, 0.010)),
            tool_entry=entries[index % len(entries)],
            tool_radius_m=float(rng.uniform(0.0018, 0.004)),
            grasp_at=(float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5))),
            depth_noise_m=float(rng.choice([0.0, 0.0, 0.0005])),
            highlights=bool(rng.random() < 0.3),
            texture_poor=bool(rng.random() < 0.3),
        )
        configs.append((config, 'stereo' if rng.random() < 0.25 else 'files'))
    return configs


def _materialised(config: PhantomConfig, cache: Path) -> Path:
    key = hashlib.sha1(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:12]
    root = cache / key
    if not (root / 'phantom.yaml').exists():
        write_phantom(root, config)
    return root


def _reacquired(
    data: SequenceData, grid: GridSpec, config: PhantomConfig | None, instrument: list
) -> dict:
    """Key points uncovered by an instrument (truly visible again after frames hidden), and
    how many of those the tracker saw within REACQUIRE_FRAMES frames; on phantoms also both
    counts for the events whose point stays at least CLEAR_PX (the tracker's window) from the
    instrument over those frames: a point nearer has the instrument in its window."""
    width, height = data.sequence.width, data.sequence.height
    u, v = grid.axes(width, height)
    uu, vv = np.meshgrid(u, v)
    keypoints = np.stack([uu.ravel(), vv.ravel()], 1)
    truth = ground_truth_at_pixels(data.gt, keypoints)
    visible, seen = truth.visible, data.keypoints_visible
    clearance = None
    if config is not None:
        positions = reference_positions(config, keypoints)[None] + truth.deformation
        clearance = np.stack(
            [
                _distance_to_instrument(excluded, project(points, config.intrinsics))
                for excluded, points in zip(instrument, positions, strict=True)
            ]
        )
    counts = {'uncovered': 0, 'reacquired': 0, 'uncovered_clear': 0, 'reacquired_clear': 0}
    for t in range(1, len(visible) - REACQUIRE_FRAMES + 1):
        window = slice(t, t + REACQUIRE_FRAMES)
        events = visible[t] & ~visible[t - 1] & visible[window].all(axis=0)
        found = events & seen[window].any(axis=0)
        counts['uncovered'] += int(events.sum())
        counts['reacquired'] += int(found.sum())
        if clearance is not None:
            clear = (clearance[window] >= CLEAR_PX).all(axis=0)
            counts['uncovered_clear'] += int((events & clear).sum())
            counts['reacquired_clear'] += int((found & clear).sum())
    return counts


def _distance_to_instrument(excluded: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N,) px from each pixel to the nearest excluded one (inf without any)."""
    if not excluded.any():
        return np.full(len(pixels), np.inf)
    distance = cv2.distanceTransform((~excluded).astype(np.uint8), cv2.DIST_L2, 5)
    column, row = nearest_pixel(np.nan_to_num(pixels, nan=-1.0), *excluded.shape[::-1])
    return distance[row, column]


def score(
    root: Path,
    depth_source: str = 'files',
    fit_config: FitConfig | None = None,
    tracker_config: LucasKanadeConfig | None = None,
    masks: str = 'files',
) -> dict:
    grid = GridSpec()
    with tempfile.TemporaryDirectory() as folder:
        source = root if masks == 'files' else _without_masks(root, Path(folder))
        data = SequenceData.load(
            source, grid, depth_source=depth_source, tracker_config=tracker_config
        )
    # the instrument as the sequence's masks have it: what the scores take
    with_masks = data.frames if masks == 'files' else EndoNerfSequence(root)
    instrument = [frame.excluded for frame in with_masks]
    frames, intrinsics = data.frames, data.sequence.intrinsics
    width, height = data.sequence.width, data.sequence.height
    uv = regular_query_grid(width, height, 8)
    x_ref = reference_points(uv, frames[0].depth_m, intrinsics, depth_radius_px=4)
    column, row = nearest_pixel(uv, width, height)
    fitter = TimedFitter(
        uv,
        x_ref,
        frames[0].excluded[row, column],
        intrinsics,
        fit_config,
        frames[0].depth_error_m,
    )
    fitter.fusion_seconds = []
    check = NeighbourhoodCheck(uv, 0.003)
    truth_at = ground_truth_at_pixels(data.gt, uv)
    truth = truth_at.deformation
    direct, fit, sigma, seconds, canonical, canonical_seconds = [], [], [], [], [], []
    for index, frame in enumerate(frames):
        tracks = sample_bilinear(data.fields[index], uv)
        direct.append(
            check(
                direct_deformation(
                    uv,
                    x_ref,
                    tracks,
                    frame.depth_m,
                    intrinsics,
                    frame.excluded,
                    depth_radius_px=4,
                )
            )
        )
        started = time.perf_counter()
        result = fitter.fit(tracks, frame.depth_m, frame.excluded, frame.depth_error_m)
        seconds.append(time.perf_counter() - started)
        fit.append(result.delta)
        sigma.append(result.sigma)
        started = time.perf_counter()
        canonical.append(fitter.canonical)
        canonical_seconds.append(time.perf_counter() - started)
    start = len(frames) // 3
    truth = truth[start:]
    tissue = np.isfinite(truth).all(axis=-1)
    motion = np.linalg.norm(np.nan_to_num(truth), axis=-1)
    near = np.zeros_like(tissue)
    for t in range(start, len(frames)):
        mask = instrument[t].astype(np.uint8)
        if mask.any():
            distance = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 5)
            pixel = np.clip(np.rint(truth_at.tracks[t]).astype(int), 0, [width - 1, height - 1])
            away = distance[pixel[:, 1], pixel[:, 0]]
            near[t - start] = (away > 0) & (away <= NEAR_TOOL_PX) & truth_at.visible[t]
    moved = tissue & (motion > MOVED_M) & truth_at.visible[start:]
    estimates = {'direct': np.stack(direct)[start:], 'fit': np.stack(fit)[start:]}
    both = tissue & np.isfinite(estimates['direct']).all(-1) & np.isfinite(estimates['fit']).all(-1)
    scores: dict = {'name': root.name, 'depth': depth_source, 'moved_points': int(moved.sum())}
    for name, delta in estimates.items():
        error = np.linalg.norm(delta - truth, axis=-1)
        known = np.isfinite(error)
        everywhere = np.where(known, error, motion)
        ratio = np.linalg.norm(np.nan_to_num(delta), axis=-1)[moved] / motion[moved]
        scores[name] = {
            'rmse_both_mm': _rmse_mm(error[both]),
            'rmse_all_mm': _rmse_mm(everywhere[tissue]),
            'coverage': float(known[tissue].mean()),
            'moved_ratio': float(np.median(ratio)) if ratio.size else float('nan'),
            'moved_rmse_mm': _rmse_mm(everywhere[moved]),
            'near_tool_rmse_mm': _rmse_mm(everywhere[near & tissue]),
            'near_tool_within_0_5mm': float((everywhere[near & tissue] <= 0.5e-3).mean())
            if (near & tissue).any()
            else float('nan'),
        }
    # positions (x y z as published) against the phantom's exact surface, where it is known;
    # sigma is the expected error of that position (the contract), else of Δx
    config = _phantom_config(root)
    sigma_error = np.linalg.norm(estimates['fit'] - truth, axis=-1)
    if config is not None:
        reference = reference_positions(config, uv)
        published = {
            'direct': x_ref[None] + estimates['direct'],
            'fit': np.stack(canonical)[start:] + estimates['fit'],
        }
        for name, position in published.items():
            error = np.linalg.norm(position - (reference[None] + truth), axis=-1)
            scores[name]['positions_rmse_mm'] = _rmse_mm(error[np.isfinite(error) & tissue])
            scores[name]['positions_both_rmse_mm'] = _rmse_mm(error[both & np.isfinite(error)])
        sigma_error = np.linalg.norm(published['fit'] - (reference[None] + truth), axis=-1)
        # on the points the reference frame measured (the others start on a fitted surface)
        measured = np.isfinite(x_ref).all(-1) & np.isfinite(truth).all(-1).all(0)
        for name, start_of in (('reference', x_ref), ('canonical', canonical[-1])):
            error = np.linalg.norm(start_of - reference, axis=-1)
            scores[f'{name}_rmse_mm'] = _rmse_mm(error[measured])
        # the reference mesh (the nodes' depth-map mesh) as built and on the fused surface
        depth = np.where(frames[0].excluded, np.nan, frames[0].depth_m)
        mesh = MeshColouring(*depth_mesh(depth, intrinsics, 4), x_ref)
        vertex_pixels = project(mesh.built_vertices, intrinsics)
        surface = reference_positions(config, vertex_pixels)[:, 2]
        built = np.abs(mesh.built_vertices[:, 2] - surface)
        mesh.follow_surface(canonical[-1])
        followed = np.abs(mesh.vertices[:, 2] - surface)
        inner = np.isfinite(built) & np.isfinite(followed)
        scores['mesh_rmse_mm'] = (_rmse_mm(built[inner]), _rmse_mm(followed[inner]))
    times = np.array(seconds[1:]) * 1e3
    scores['fit_ms'] = (float(np.median(times)), float(np.percentile(times, 95)))
    scores['fusion_ms'] = (
        float(np.median(fitter.fusion_seconds[1:]) * 1e3),
        float(np.median(canonical_seconds[1:]) * 1e3),
    )
    scores['sigma_against'] = 'position' if config is not None else 'displacement'
    # sigma of the points estimated (a point excluded in the reference frame has none)
    stated = np.stack(sigma)[start:]
    estimated = tissue & np.isfinite(stated) & np.isfinite(sigma_error)
    scores.update(sigma_scores(sigma_error[estimated], stated[estimated]))
    scores.update(_reacquired(data, grid, config, instrument))
    return scores


def _without_masks(root: Path, folder: Path) -> Path:
    """A view of the sequence ``root`` without its masks/ (links to everything else)."""
    view = folder / root.name
    view.mkdir()
    for entry in root.iterdir():
        if entry.name != 'masks':
            (view / entry.name).symlink_to(entry.resolve())
    return view


def sigma_scores(error: np.ndarray, predicted: np.ndarray) -> dict:
    """sigma against the errors it predicts (both (M,) m): the measured RMSE / mean sigma of
    each tenth of the points by sigma, the points more than WRONG_M off and those of them more
    than 3 x their sigma off (confidently wrong)."""
    order = np.argsort(predicted)
    wrong = error > WRONG_M
    return {
        'sigma_ratios': [
            _rmse_mm(error[part]) / float(predicted[part].mean() * 1e3)
            for part in np.array_split(order, 10)
        ],
        'wrong_points': int(wrong.sum()),
        'wrong_confident': int((wrong & (error > 3 * predicted)).sum()),
    }


def _phantom_config(root: Path) -> PhantomConfig | None:
    """The configuration a phantom was written with (its phantom.yaml), None for another
    sequence."""
    path = root / 'phantom.yaml'
    if not path.exists():
        return None
    values = yaml.safe_load(path.read_text())
    return PhantomConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _print(scores: dict) -> None:
    print(
        f'\n{scores["name"]} ({scores["depth"]} depth): {scores["moved_points"]} point-frames '
        f'moved > {MOVED_M * 1e3:.0f} mm'
    )
    print(
        '| estimate | RMSE both (mm) | RMSE all (mm) | coverage | moved > 2 mm: median '
        'published/true, RMSE (mm) | within 20 px of the instrument: RMSE (mm), share within '
        '0.5 mm |'
    )
    print('|---|---|---|---|---|---|')
    for name in ('direct', 'fit'):
        s = scores[name]
        print(
            f'| {name} | {s["rmse_both_mm"]:.3f} | {s["rmse_all_mm"]:.3f} | {s["coverage"]:.3f} '
            f'| {s["moved_ratio"]:.2f}, {s["moved_rmse_mm"]:.3f} | {s["near_tool_rmse_mm"]:.3f}'
            f', {s["near_tool_within_0_5mm"]:.3f} |'
        )
    if 'canonical_rmse_mm' in scores:
        print(
            'positions (x y z) RMSE on the points both estimate: direct '
            f'{scores["direct"]["positions_both_rmse_mm"]:.3f}, fit '
            f'{scores["fit"]["positions_both_rmse_mm"]:.3f} mm; on all each estimates: direct '
            f'{scores["direct"]["positions_rmse_mm"]:.3f}, fit '
            f'{scores["fit"]["positions_rmse_mm"]:.3f} mm; reference points off the surface: '
            f'{scores["reference_rmse_mm"]:.3f} mm as measured, {scores["canonical_rmse_mm"]:.3f}'
            ' mm fused at the last frame'
        )
    median, p95 = scores['fit_ms']
    print(
        f'fit: {median:.1f} ms median, {p95:.1f} ms p95 per frame; the fusion within it '
        f'{scores["fusion_ms"][0]:.2f} ms, the published canonical positions after it '
        f'{scores["fusion_ms"][1]:.2f} ms (medians)'
    )
    print(
        f'sigma tenths, measured RMSE of the {scores["sigma_against"]} / mean sigma: '
        + ' '.join(f'{ratio:.2f}' for ratio in scores['sigma_ratios'])
    )
    print(
        f'point-frames off by more than {WRONG_M * 1e3:.0f} mm: {scores["wrong_points"]}, of '
        f'which more than 3 x their sigma: {scores["wrong_confident"]}'
    )
    if scores['uncovered']:
        print(
            f'key points uncovered: {scores["uncovered"]}, seen again within '
            f'{REACQUIRE_FRAMES} frames: {scores["reacquired"] / scores["uncovered"]:.2f}'
            + _clear_text(scores['uncovered_clear'], scores['reacquired_clear'])
        )


def _clear_text(uncovered: int, found: int) -> str:
    if not uncovered:
        return ''
    return (
        f'; of those staying {CLEAR_PX} px clear of the instrument: {found} of {uncovered} '
        f'({found / uncovered:.2f})'
    )


def _family_member(
    job: tuple[PhantomConfig, str, Path, FitConfig, LucasKanadeConfig, str],
) -> dict:
    config, depth_source, cache, fit_config, tracker_config, masks = job
    scores = score(_materialised(config, cache), depth_source, fit_config, tracker_config, masks)
    scores['config'] = (
        f'pull {config.pull_m * 1e3:.1f} mm radius {config.pull_radius_m * 1e3:.1f} mm, tool '
        f'{config.tool_entry} r {config.tool_radius_m * 1e3:.1f} mm, noise '
        f'{config.depth_noise_m * 1e3:.1f} mm, highlights {config.highlights}, poor texture '
        f'{config.texture_poor}'
    )
    return scores


def _summary(all_scores: list[dict]) -> None:
    print('\nfamily (median over members; ratios fit / direct):')
    for key in ('rmse_both_mm', 'rmse_all_mm', 'moved_rmse_mm', 'near_tool_rmse_mm'):
        ratios = [s['fit'][key] / s['direct'][key] for s in all_scores]
        print(
            f'  {key}: fit {np.nanmedian([s["fit"][key] for s in all_scores]):.3f}, direct '
            f'{np.nanmedian([s["direct"][key] for s in all_scores]):.3f}, fit/direct median '
            f'{np.nanmedian(ratios):.2f} worst {np.nanmax(ratios):.2f}'
        )
    print(
        '  moved ratio: fit '
        + ' '.join(f'{s["fit"]["moved_ratio"]:.2f}' for s in all_scores)
        + '; direct '
        + ' '.join(f'{s["direct"]["moved_ratio"]:.2f}' for s in all_scores)
    )
    if all('canonical_rmse_mm' in s for s in all_scores):
        for key in ('reference_rmse_mm', 'canonical_rmse_mm'):
            print(f'  {key}: ' + ' '.join(f'{s[key]:.3f}' for s in all_scores))
        print(
            '  mesh depth RMSE (mm), built / on the fused surface: '
            + ' '.join(f'{s["mesh_rmse_mm"][0]:.3f}/{s["mesh_rmse_mm"][1]:.3f}' for s in all_scores)
        )
        for key in ('positions_both_rmse_mm', 'positions_rmse_mm'):
            print(
                f'  {key}: fit '
                + ' '.join(f'{s["fit"][key]:.3f}' for s in all_scores)
                + '; direct '
                + ' '.join(f'{s["direct"][key]:.3f}' for s in all_scores)
            )
    ratios = np.array([s['sigma_ratios'] for s in all_scores])
    print(
        f'  sigma tenths within 0.67-1.5: {int(((ratios >= 0.67) & (ratios <= 1.5)).sum())} of '
        f'{ratios.size}; highest tenth ' + ' '.join(f'{r:.2f}' for r in ratios[:, -1])
    )
    print(
        f'  point-frames off by more than {WRONG_M * 1e3:.0f} mm, more than 3 x their sigma: '
        + ' '.join(f'{s["wrong_confident"]}/{s["wrong_points"]}' for s in all_scores)
    )
    uncovered = sum(s['uncovered'] for s in all_scores)
    found = sum(s['reacquired'] for s in all_scores)
    if uncovered:
        print(
            f'  uncovered key points seen again within {REACQUIRE_FRAMES} frames: '
            f'{found} of {uncovered} ({found / uncovered:.2f})'
            + _clear_text(
                sum(s['uncovered_clear'] for s in all_scores),
                sum(s['reacquired_clear'] for s in all_scores),
            )
        )


def _changed(config_type: type, items: list[str]):
    """The dataclass ``config_type`` with the FIELD=VALUE changes of ``items``."""
    fields = {field.name: field.type for field in dataclasses.fields(config_type)}
    changes = {}
    for item in items:
        name, _, value = item.partition('=')
        changes[name] = int(value) if fields[name] in (int, 'int') else float(value)
    return config_type(**changes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('sequences', type=Path, nargs='*')
    parser.add_argument('--family', type=int, help='score a drawn family of this seed')
    parser.add_argument('--members', type=int, default=8, help='phantoms in the family')
    parser.add_argument(
        '--cache', type=Path, default=Path('/tmp/tadf-family'), help='where phantoms are kept'
    )
    parser.add_argument('--jobs', type=int, default=2, help='phantoms scored at once')
    parser.add_argument(
        '--fit', nargs='+', default=[], metavar='FIELD=VALUE', help='FitConfig fields to change'
    )
    parser.add_argument(
        '--lk',
        nargs='+',
        default=[],
        metavar='FIELD=VALUE',
        help='LucasKanadeConfig fields to change',
    )
    parser.add_argument(
        '--masks',
        choices=('files', 'detected'),
        default='files',
        help="the estimates' instruments: the mask files, or found by colour without them",
    )
    args = parser.parse_args()
    keep_freed_memory()
    fit_config = _changed(FitConfig, args.fit)
    tracker_config = _changed(LucasKanadeConfig, args.lk)
    for root in args.sequences:
        _print(score(root, fit_config=fit_config, tracker_config=tracker_config, masks=args.masks))
    if args.family is not None:
        jobs = [
            (config, depth, args.cache, fit_config, tracker_config, args.masks)
            for config, depth in family(args.family, args.members)
        ]
        with Pool(args.jobs) as pool:
            all_scores = pool.map(_family_member, jobs)
        for scores in all_scores:
            print(f'\n{scores["config"]}', end='')
            _print(scores)
        _summary(all_scores)


if __name__ == '__main__':
    main()
