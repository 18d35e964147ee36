"""Where the tissue is, through both nodes: phantoms of a drawn family (bench_fit.py's
generator: nothing was tuned on a family you have not used before) replayed at 15 Hz through
`tadf-demo --train-after 0` with default parameters (stereo members with
`depth_source:=stereo`), scored from a third of the sequence on against the phantom's exact
surface (`data.phantom.reference_positions` and `gt/`):

- the canonical positions (a published position minus its Δx) at the last frame, on the
  points the reference frame measured, against the true reference surface;
- the published positions `x y z` against where the tissue is, and their RMSE over the
  displacement's (both on the points and frames where both are published);
- the displacement Δx against the truth;
- the last two again on the points the reference frame measured (the others, in stereo holes
  and where the right camera never looks, start on a surface fitted through them);
- the last published mesh (`deformation/mesh`): its vertices' depth against the true depth
  along their rays at that frame (the phantom rendered exactly), on tissue, RMS and median;
- the published sigma against the positions' error: tenths by sigma within 0.67-1.5 x, and
  the positions more than 1 mm off by more than 3 x their sigma.

Run: .venv/bin/python bench/bench_positions.py --family SEED [--members 4] [--first 0]
     [--cache DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from bags.reading import topic_messages
from bench_fit import _materialised, _phantom_config, _rmse_mm, family, sigma_scores
from bench_live import demo_summary
from msg_adapters import mesh_from_marker_cdr
from tadf_ros import contract
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.data.phantom import camera_offset, reference_positions, render
from tadf_ros.data.phantom_scene import PhantomScene
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX
from tadf_ros.geometry.direct import reference_points
from tadf_ros.geometry.pinhole import project, sample_bilinear
from tadf_ros.tracking import GridSpec


def _measured(sequence: Path, depth_source: str, uv: np.ndarray) -> np.ndarray:
    """(N,) the points whose reference depth the deformation node measured: its depth of the
    first frame (`tadf-eval`'s, the same code) valid at their pixels; the others it fills from
    a surface."""
    data = SequenceData.load(sequence, GridSpec(), depth_source=depth_source)
    x_ref = reference_points(
        uv,
        data.frames[0].depth_m,
        data.sequence.intrinsics,
        depth_radius_px=DEFAULT_DEPTH_RADIUS_PX,
    )
    return np.isfinite(x_ref).all(-1)


def mesh_depth_error_mm(sequence: Path, outputs: Path, stamps: np.ndarray) -> tuple[float, float]:
    """(RMS, median) of the last published mesh's vertex depths against the true depth along
    their rays at its frame, over the vertices that project onto tissue."""
    topic = contract.in_namespace('/endoscope', contract.DEFORMATION_MESH)
    meshes = [mesh_from_marker_cdr(data) for _, data, _ in topic_messages(outputs, topic)]
    mesh = max((m for m in meshes if len(m.points)), key=lambda m: m.stamp_ns)
    frame = int(np.flatnonzero(stamps == mesh.stamp_ns)[0])
    config = _phantom_config(sequence)
    view = render(PhantomScene(config), frame, camera_offset(config, frame))
    pixels = project(mesh.points, config.intrinsics)
    true_depth = sample_bilinear(
        np.where(view.tool_mask, np.nan, view.depth_m)[..., None].astype(np.float32), pixels
    )[:, 0]
    error = np.abs(mesh.points[:, 2] - true_depth)
    error = error[np.isfinite(error)] * 1e3
    return float(np.sqrt(np.mean(error**2))), float(np.median(error))


def score(sequence: Path, depth_source: str, export: DeformationExport) -> dict:
    config = _phantom_config(sequence)
    uv = export.uv.astype(np.float64)
    truth = ground_truth_at_pixels(load_ground_truth(sequence), uv).deformation
    frames = np.asarray(export.frame_index)
    start = len(truth) // 3
    later = frames >= start
    true_delta = truth[frames[later]].astype(np.float64)
    delta = export.delta[later].astype(np.float64)
    positions = export.positions[later]
    reference = reference_positions(config, uv)
    both = np.isfinite(delta).all(-1) & np.isfinite(true_delta).all(-1)
    delta_error = np.linalg.norm(delta - true_delta, axis=-1)
    position_error = np.linalg.norm(positions - (reference[None] + true_delta), axis=-1)
    measured = _measured(sequence, depth_source, uv) & np.isfinite(export.delta[-1]).all(-1)
    canonical = export.positions[-1] - export.delta[-1]
    on_measured = both & measured[None]
    sigma = export.sigma[later].astype(np.float64) if export.sigma is not None else None
    return {
        **(_sigma_scores(position_error, sigma, both) if sigma is not None else {}),
        'published': f'{int(later.sum())} of {len(truth) - start}',
        'reference_mm': _rmse_mm(np.linalg.norm(export.x_ref - reference, axis=-1)[measured]),
        'canonical_mm': _rmse_mm(np.linalg.norm(canonical - reference, axis=-1)[measured]),
        'positions_mm': _rmse_mm(position_error[both]),
        'measured_positions_mm': _rmse_mm(position_error[on_measured]),
        'measured_delta_mm': _rmse_mm(delta_error[on_measured]),
        'delta_mm': _rmse_mm(delta_error[both]),
    }


def _sigma_scores(error: np.ndarray, sigma: np.ndarray, both: np.ndarray) -> dict:
    """sigma against the published positions' error (bench_fit's scores): the tenths of
    point-frames by sigma whose measured RMSE is within 0.67-1.5 x their mean sigma, and the
    point-frames more than 1 mm off by more than 3 x their sigma."""
    known = both & np.isfinite(sigma)
    scores = sigma_scores(error[known], sigma[known])
    ratios = np.array(scores['sigma_ratios'])
    return {
        'sigma_tenths': int(((ratios >= 0.67) & (ratios <= 1.5)).sum()),
        'wrong': f'{scores["wrong_confident"]} of {scores["wrong_points"]}',
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--family', type=int, required=True, help='the drawn family')
    parser.add_argument('--members', type=int, default=4, help='members scored')
    parser.add_argument('--first', type=int, default=0, help='index of the first one scored')
    parser.add_argument(
        '--cache', type=Path, default=Path('/tmp/tadf-family'), help='where phantoms are kept'
    )
    args = parser.parse_args()
    print(
        '| phantom (pull / radius, tool, depth) | frames published | reference points, '
        'as measured -> canonical at the last frame (mm) | positions x y z (mm) | Δx (mm) | '
        'positions / Δx | the same on the points the reference measured | last mesh, vertex '
        'depth off the true surface: RMS / median (mm) | sigma: tenths within 0.67-1.5, '
        'positions > 1 mm off by > 3 sigma |'
    )
    print('|---|---|---|---|---|---|---|---|---|')
    for config, depth_source in family(args.family, args.first + args.members)[args.first :]:
        sequence = _materialised(config, args.cache)
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder) / 'demo'
            demo_summary(
                sequence, out, ['depth_source:=stereo'] if depth_source == 'stereo' else []
            )
            export = DeformationExport.load(out / 'deformation.npz')
            scores = score(sequence, depth_source, export)
            mesh_rms, mesh_median = mesh_depth_error_mm(
                sequence, out / 'outputs', np.asarray(export.stamp_ns)
            )
        depth = 'stereo' if depth_source == 'stereo' else 'whole mm'
        if depth_source != 'stereo' and config.depth_noise_m > 0:
            depth += f', {config.depth_noise_m * 1e3:.1f} mm noise'
        print(
            f'| {config.pull_m * 1e3:.1f} / {config.pull_radius_m * 1e3:.1f} mm, '
            f'{config.tool_entry}, {depth} | {scores["published"]} | '
            f'{scores["reference_mm"]:.3f} -> {scores["canonical_mm"]:.3f} | '
            f'{scores["positions_mm"]:.3f} | {scores["delta_mm"]:.3f} | '
            f'{scores["positions_mm"] / scores["delta_mm"]:.2f} | '
            f'{scores["measured_positions_mm"]:.3f} / {scores["measured_delta_mm"]:.3f} = '
            f'{scores["measured_positions_mm"] / scores["measured_delta_mm"]:.2f} | '
            f'{mesh_rms:.3f} / {mesh_median:.3f} | '
            f'{scores.get("sigma_tenths", "-")}, {scores.get("wrong", "-")} |',
            flush=True,
        )


if __name__ == '__main__':
    main()
