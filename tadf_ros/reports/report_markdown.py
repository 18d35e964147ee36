"""report.md of a `tadf-demo` run, from its summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tadf_ros.evaluation.track_metrics import forward_backward_text


def report_markdown(summary: dict, input_bag: Path, sequence: Path | None, frame: int) -> str:
    lines = [
        '# tadf-demo report',
        '',
        f'- input bag: `{input_bag}`' + (f' (from `{sequence}`)' if sequence else ''),
        f'- frames: {summary["frames"]}, with published deformation: '
        f'{summary["frames_with_points"]} (played at {summary["replay_rate"]:g} x the '
        'recorded speed)',
        '- the model first used in the published estimate (its surface or its deformation) '
        f'at frame: {summary["model_takes_over_at_frame"]}',
        '',
    ]
    if 'causal' in summary:
        causal, zero = summary['causal'], summary['zero_estimate']
        lines += [
            '| estimate | RMSE (mm) | median (mm) | p95 (mm) | max (mm) |',
            '|---|---|---|---|---|',
            f'| published, causal | {causal["rmse_mm"]:.3f} | {causal["median_mm"]:.3f} | '
            f'{causal["p95_mm"]:.3f} | {causal["max_mm"]:.3f} |',
            f'| zero displacement | {zero["rmse_mm"]:.3f} | {zero["median_mm"]:.3f} | '
            f'{zero["p95_mm"]:.3f} | {zero["max_mm"]:.3f} |',
        ]
        offline = summary.get('final_model_offline')
        if offline:
            errors = offline['all_frames']
            lines.append(
                f'| final model, offline ({offline["iterations"]} iterations) | '
                f'{errors["rmse_mm"]:.3f} | {errors["median_mm"]:.3f} | '
                f'{errors["p95_mm"]:.3f} | {errors["max_mm"]:.3f} |'
            )
        lines += ['', '![error over time](error_over_time.png)', '']
    scores = summary['consistency']
    if 'unavailable' in scores:
        lines += [f'- consistency not computed: {scores["unavailable"]}', '']
    else:
        lines += _consistency_lines(scores)
    tracks = summary['tracks_forward_backward']
    lines += [
        f'- tracks forward-backward not computed: {tracks["unavailable"]}'
        if 'unavailable' in tracks
        else f'- {forward_backward_text(tracks)}',
        '',
    ]
    for node in ('tracker', 'deformation'):
        values = summary[node]
        if values:
            keys = (
                'output_rate_hz',
                'latency_median_ms',
                'latency_p95_ms',
                'worker_dropped_frames',
                'worker_dropped_stale',
                'skipped_inputs',
                'model_iterations',
                'training_iterations_per_s',
                'estimate_source',
            )
            lines.append(
                f'- {node} node (last diagnostics): '
                + ', '.join(f'{k} {values[k]}' for k in keys if k in values)
            )
    lines += [
        '',
        f'Frame {frame} (largest displacement):',
        '',
        '![heatmap](heatmap.png) ![mesh](mesh.png)',
        '',
    ]
    return '\n'.join(lines)


def _consistency_lines(scores: dict) -> list[str]:
    return [
        'Without ground truth (reference points moved by the published Δx and projected '
        'into each frame; 1 - NCC of 11 x 11 patches, a point not estimated counts 1):',
        '',
        '| estimate | 1 - NCC | 1 - NCC on estimated points | NCC > 0.8 | coverage |',
        '|---|---|---|---|---|',
        f'| published | {scores["photometric_error"]:.3f} | '
        f'{scores["photometric_error_estimated"]:.3f} | {scores["good_share"]:.3f} | '
        f'{scores["coverage"]:.3f} |',
        f'| zero displacement | {scores["zero_motion_error"]:.3f} | '
        f'{scores["zero_motion_error_estimated"]:.3f} | - | 1 |',
        '',
        f'- {scores["points"]} textured tissue reference points scored; '
        + (
            'depth consistency (median |z - measured depth|): '
            f'{scores["depth_error_median_mm"]:.3f} mm'
            if np.isfinite(scores['depth_error_median_mm'])
            else 'no depth in the bag to check the published depth against'
        ),
        '',
    ]
