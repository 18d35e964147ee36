"""What an offline evaluation reports: the deformation's scores against the depth, the images
and the ground truth, its figures, and the paper-style table of many runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels
from tadf_ros.evaluation.consistency import (
    consistency_scores,
    independent_depth_scores,
    textured_points,
)
from tadf_ros.evaluation.paper_metrics import ground_truth_errors, point_cloud_errors
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.evaluation.track_metrics import forward_backward_text
from tadf_ros.geometry.pinhole import depth_to_points


def deformation_metrics(data: SequenceData, export: DeformationExport) -> dict:
    intrinsics = data.sequence.intrinsics
    mse, maxse, coverage = [], [], []
    for index in range(1, len(data.frames)):
        depth = data.measured_depths[index].copy()
        depth[data.frames[index].excluded] = np.nan
        cloud = depth_to_points(depth, intrinsics).reshape(-1, 3)
        a, b = point_cloud_errors(export.x_ref + export.delta[index], cloud)
        mse.append(a)
        maxse.append(b)
        coverage.append(float(np.isfinite(export.delta[index]).all(axis=1).mean()))
    reference = data.frames[0]
    scored = textured_points(reference.rgb, export.uv, reference.excluded)
    metrics = {
        'point_cloud': {'mse_mm2': float(np.nanmean(mse)), 'maxse_mm2': float(np.nanmean(maxse))},
        'coverage': float(np.mean(coverage)),
        'consistency': consistency_scores(
            reference.rgb,
            [f.rgb for f in data.frames],
            data.measured_depths,
            export.uv,
            export.x_ref,
            export.delta,
            intrinsics,
            scored,
        ).as_dict(),
    }
    if data.independent_depths is not None:
        source = 'files' if data.depth_source == 'stereo' else 'stereo'
        metrics['independent_depth'] = independent_depth_scores(
            export.uv,
            export.x_ref,
            export.delta,
            intrinsics,
            data.independent_depths,
            scored,
            source,
        ).as_dict()
    if data.gt is not None:
        truth = ground_truth_at_pixels(data.gt, export.uv)
        true, visible = truth.deformation, truth.visible
        estimated = export.delta[1:].astype(np.float64)
        metrics['ground_truth'] = {
            'all': ground_truth_errors(estimated, true[1:]),
            'visible': ground_truth_errors(estimated, true[1:], visible[1:]),
            'zero_estimate': ground_truth_errors(np.zeros_like(estimated), true[1:]),
        }
        per_frame = []
        for index in range(len(data.frames)):
            errors = ground_truth_errors(export.delta[index].astype(np.float64), true[index])
            per_frame.append(errors['rmse_mm'])
        metrics['per_frame_rmse_mm'] = per_frame
    return metrics


def write_figures(
    data: SequenceData, export: DeformationExport, out: Path, per_frame_rmse_mm: list[float] | None
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot

    from tadf_ros.evaluation.figures import render_mesh_png
    from tadf_ros.geometry.mesh import MeshColouring, depth_mesh, export_ply

    magnitude = np.linalg.norm(export.delta, axis=-1)
    frame = int(np.nanargmax(np.nanmax(np.where(np.isfinite(magnitude), magnitude, -1), axis=1)))
    reference = data.frames[0]
    figure, axis = pyplot.subplots(figsize=(6, 4.8))
    axis.imshow(reference.rgb)
    scatter = axis.scatter(
        export.uv[:, 0], export.uv[:, 1], c=magnitude[frame] * 1000, s=4, cmap='viridis'
    )
    figure.colorbar(scatter, label='|Δx| (mm)')
    axis.set_title(f'{export.method}: displacement at frame {frame}')
    axis.axis('off')
    figure.savefig(out / 'heatmap.png', dpi=100, bbox_inches='tight')
    pyplot.close(figure)
    vertices, faces = depth_mesh(
        reference.depth_m, data.sequence.intrinsics, stride=4, excluded=reference.excluded
    )
    deformed, colours = MeshColouring(vertices, faces, export.x_ref).deformed(export.delta[frame])
    export_ply(out / f'mesh_frame{frame:04d}.ply', deformed, faces, colours)
    render_mesh_png(out / 'mesh.png', deformed, faces, colours)
    if per_frame_rmse_mm is not None:
        figure, axis = pyplot.subplots(figsize=(6, 3))
        axis.plot(per_frame_rmse_mm, label=export.method)
        axis.set_xlabel('frame')
        axis.set_ylabel('RMSE vs ground truth (mm)')
        axis.legend()
        figure.savefig(out / 'error_per_frame.png', dpi=100, bbox_inches='tight')
        pyplot.close(figure)


def table_markdown(results: list[dict]) -> str:
    """Rows shaped like the paper's Table I: method x noise x sequence."""
    lines = [
        '| sequence | method | noise | PSNR | SSIM | LPIPS | MSE (mm²) | MaxSE (mm²) | '
        'RMSE vs gt (mm) | RMSE visible (mm) | zero-motion RMSE (mm) | 1 - NCC | '
        '1 - NCC estimated | 1 - NCC zero motion | coverage | Δz vs other depth (mm) | '
        'iterations |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]

    def number(value, digits=3):
        return (
            '-'
            if value is None or (isinstance(value, float) and np.isnan(value))
            else f'{value:.{digits}f}'
        )

    for r in results:
        vision = r.get('vision') or {}
        gt = r.get('ground_truth') or {}
        consistency = r['consistency']
        independent = r.get('independent_depth') or {}
        lines.append(
            f'| {Path(r["sequence"]).name} | {r["method"]} | {"w/" if r["noise"] else "w/o"}'
            f' ({r["noise"]:g}) | {number(vision.get("psnr"), 2)} | {number(vision.get("ssim"))} '
            f'| {number(vision.get("lpips"))} | {number(r["point_cloud"]["mse_mm2"])} | '
            f'{number(r["point_cloud"]["maxse_mm2"])} | '
            f'{number(gt.get("all", {}).get("rmse_mm"))} | '
            f'{number(gt.get("visible", {}).get("rmse_mm"))} | '
            f'{number(gt.get("zero_estimate", {}).get("rmse_mm"))} | '
            f'{number(consistency["photometric_error"])} | '
            f'{number(consistency["photometric_error_estimated"])} | '
            f'{number(consistency["zero_motion_error"])} | {number(consistency["coverage"], 2)} | '
            f'{number(independent.get("depth_change_error_median_mm"))} | '
            f'{r.get("iterations", "-")} |'
        )
    for name, tracks in {
        Path(r['sequence']).name: r['tracks_forward_backward'] for r in results
    }.items():
        lines.append(f'\n{name}: {forward_backward_text(tracks)}')
    return '\n'.join(lines) + '\n'
