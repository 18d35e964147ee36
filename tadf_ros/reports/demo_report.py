"""What `tadf-demo` writes after a run: deformation.npz from the recorded points, figures and
report.md (errors against ground truth over time, the model's takeover, its offline quality)."""

from __future__ import annotations

import json
import sys
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bags.reading import topic_messages
from msg_adapters import (
    deserialize,
    image_to_array,
    image_to_rgb8,
    mesh_from_marker_cdr,
    pointcloud_to_array,
    stamp_ns,
)
from tadf_ros import contract
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.errors import BagError, TadfError
from tadf_ros.evaluation.consistency import consistency_scores, textured_points
from tadf_ros.evaluation.paper_metrics import ground_truth_errors
from tadf_ros.reports.input_bag import InputBag, InputFrames, input_intrinsics, input_stamps
from tadf_ros.reports.report_markdown import report_markdown
from tadf_ros.tracking.instruments import InstrumentDetector


def consistency(
    inputs: InputFrames, intrinsics: CameraIntrinsics, export: DeformationExport
) -> dict:
    """Photometric and depth consistency of the published estimate (no ground truth needed);
    reference points under the mask, or without one under detected instruments, are not
    scored."""
    images = inputs.images
    scored = textured_points(images[0], export.uv, inputs.excluded(0, InstrumentDetector()))
    return consistency_scores(
        images[0], images, inputs.depths, export.uv, export.x_ref, export.delta, intrinsics, scored
    ).as_dict()


def tracks_forward_backward(
    inputs: InputFrames, outputs: Path, namespace: str, stamps: np.ndarray
) -> dict:
    """Forward-backward consistency of the tracker's published key points over its first
    reference: the last frame's points tracked back to the reference frame (Lucas-Kanade with
    the defaults, masks or, without them, instruments found by colour, as the tracker does)."""
    from tadf_ros.evaluation.track_metrics import forward_backward
    from tadf_ros.tracking import LucasKanadeTracker
    from tadf_ros.tracking.backend import TrackState

    keypoints = {}
    for _, data, msgtype in topic_messages(
        outputs, contract.in_namespace(namespace, contract.TRACKING_KEYPOINTS)
    ):
        message = deserialize(data, msgtype)
        keypoints[stamp_ns(message)] = pointcloud_to_array(message)
    # a latched reference can be delivered to the recorder more than once
    references = sorted(
        {
            stamp_ns(deserialize(data, msgtype))
            for _, data, msgtype in topic_messages(
                outputs, contract.in_namespace(namespace, contract.TRACKING_REFERENCE)
            )
        }
    )
    index_of = {int(stamp): index for index, stamp in enumerate(stamps)}
    if not references or references[0] not in index_of or references[0] not in keypoints:
        raise BagError(f"{outputs} holds no key points of the tracker's reference frame")
    first = index_of[references[0]]
    end = index_of.get(references[1], len(stamps)) if len(references) > 1 else len(stamps)
    last = max(i for i in range(first, end) if int(stamps[i]) in keypoints)
    if last == first:
        raise BagError(f'{outputs} holds key points of no frame after the reference frame')
    detector = InstrumentDetector()
    excluded = [inputs.excluded(i, detector) for i in range(first, last + 1)]
    ends = [keypoints[int(stamps[first])], keypoints[int(stamps[last])]]
    states = [
        TrackState(
            np.stack([cloud[u], cloud[v]], -1).astype(np.float32),
            cloud['visibility'] > 0.5,
            cloud['confidence'],
        )
        for cloud, (u, v) in zip(ends, [('u0', 'v0'), ('u', 'v')], strict=True)
    ]
    grid = (len(np.unique(ends[0]['v0'])), len(np.unique(ends[0]['u0'])))
    return forward_backward(
        inputs.images[first : last + 1], excluded, *states, LucasKanadeTracker(grid_shape=grid)
    ).as_dict()


def export_from_points(outputs: Path, namespace: str, stamps: np.ndarray) -> DeformationExport:
    """The causal export: each input frame's deformation/points as it was published."""
    topic = contract.in_namespace(namespace, contract.DEFORMATION_POINTS)
    clouds = {}
    for _, data, msgtype in topic_messages(outputs, topic):
        message = deserialize(data, msgtype)
        clouds[stamp_ns(message)] = pointcloud_to_array(message)
    if not clouds:
        raise BagError(f'{outputs} holds no {topic} message')
    first = clouds[min(clouds)]
    uv = np.stack([first['u0'], first['v0']], -1).astype(np.float32)
    # a point without depth gets its x_ref (from the model's surface) once the model is used
    x_ref = np.full((len(uv), 3), np.nan, np.float32)
    delta = np.full((len(stamps), len(uv), 3), np.nan, np.float32)
    sigma = np.full((len(stamps), len(uv)), np.nan, np.float32)
    position = np.full((len(stamps), len(uv), 3), np.nan, np.float32)
    for index, stamp in enumerate(stamps):
        cloud = clouds.get(int(stamp))
        if cloud is not None and len(cloud) == len(uv):
            delta[index] = np.stack([cloud['dx'], cloud['dy'], cloud['dz']], -1)
            sigma[index] = cloud['sigma']
            position[index] = np.stack([cloud['x'], cloud['y'], cloud['z']], -1)
            start = np.stack([cloud[n] - cloud['d' + n] for n in 'xyz'], -1)
            unset = ~np.isfinite(x_ref).all(axis=1)
            x_ref[unset] = start[unset]
    return DeformationExport(
        uv=uv,
        x_ref=x_ref,
        frame_index=np.arange(len(stamps)),
        stamp_ns=stamps,
        delta=delta,
        method='tadf',
        causal=True,
        sigma=sigma,
        position=position,
    )


def _sources(outputs: Path, namespace: str) -> list[tuple[int, str, dict]]:
    """(bag time, estimate source, values) of the deformation node's diagnostics."""
    found = []
    for timestamp, data, msgtype in topic_messages(outputs, contract.DIAGNOSTICS):
        for status in deserialize(data, msgtype).status:
            if 'tadf_deformation' in status.name:
                values = {kv.key: kv.value for kv in status.values}
                found.append((timestamp, values.get('estimate_source', ''), values))
    return found


def _last_diagnostics(outputs: Path, node: str) -> dict:
    """The node's last diagnostics while it was publishing (its rates are over a window)."""
    last: dict = {}
    for _, data, msgtype in topic_messages(outputs, contract.DIAGNOSTICS):
        for status in deserialize(data, msgtype).status:
            values = {kv.key: kv.value for kv in status.values}
            if node in status.name and (not last or float(values.get('output_rate_hz', 0)) > 0):
                last = values
    return last


def _takeover_frame(outputs: Path, namespace: str, stamps: np.ndarray) -> int | None:
    """The first frame whose published estimate used the model in any part (its surface or its
    deformation): the deformation node's diagnostics name the stamp since which it does."""
    since = [
        float(values[key])
        for _, _, values in _sources(outputs, namespace)
        for key in ('model_surface_since_stamp', 'model_deformation_since_stamp')
        if values.get(key)
    ]
    if not since:
        return None
    first = round(min(since) * 1e9)
    later = np.flatnonzero(stamps >= first - 1000)  # the stamp was printed to the nanosecond
    return int(later[0]) if len(later) else None


def _offline_quality(
    checkpoint: Path, outputs: Path, namespace: str, export: DeformationExport, true: np.ndarray
) -> dict | None:
    """Errors of the run's final model, queried for every frame with the recorded P̂_t."""
    if not checkpoint.exists():
        return None
    from tadf_ros.model.trainer import Trainer

    trainer = Trainer.load(checkpoint)
    fields = {}
    topic = contract.in_namespace(namespace, contract.TRACKING_DISPLACEMENT)
    for _, data, msgtype in topic_messages(outputs, topic):
        message = deserialize(data, msgtype)
        fields[stamp_ns(message)] = np.array(image_to_array(message))
    x_ref = export.x_ref.astype(np.float64)
    estimated = np.full(export.delta.shape, np.nan)
    for index, stamp in enumerate(export.stamp_ns):
        if int(stamp) in fields:
            estimated[index] = trainer.deformation(x_ref, int(stamp), fields[int(stamp)])
    per_frame = [
        ground_truth_errors(estimated[i], true[i])['rmse_mm'] for i in range(len(estimated))
    ]
    return {
        'iterations': trainer.iteration,
        'all_frames': ground_truth_errors(estimated[1:], true[1:]),
        'per_frame_rmse_mm': per_frame,
    }


def _latest_not_after(stamped: Iterable[tuple[int, Any]], stamp: int) -> Any:
    """Of (stamp, item) pairs read one at a time, the item of the latest stamp not after
    ``stamp`` (None without one)."""
    latest, latest_stamp = None, -1
    for item_stamp, item in stamped:
        if latest_stamp < item_stamp <= stamp:
            latest, latest_stamp = item, item_stamp
    return latest


def _figures(
    out: Path,
    outputs: Path,
    namespace: str,
    export: DeformationExport,
    frame: int,
    per_frame: dict[str, list[float]],
    takeover: int | None,
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot

    from tadf_ros.evaluation.figures import render_mesh_png

    stamp = int(export.stamp_ns[frame])
    # the heatmap and the mesh come at most at their publish_rate_hz: the latest not after it
    heatmaps = (
        deserialize(data, msgtype)
        for _, data, msgtype in topic_messages(
            outputs, contract.in_namespace(namespace, contract.TRACKING_HEATMAP)
        )
    )
    heatmap = _latest_not_after(((stamp_ns(m), m) for m in heatmaps), stamp)
    if heatmap is not None:
        cv2.imwrite(
            str(out / 'heatmap.png'), cv2.cvtColor(image_to_rgb8(heatmap), cv2.COLOR_RGB2BGR)
        )
    meshes = (
        mesh_from_marker_cdr(data)
        for _, data, _ in topic_messages(
            outputs, contract.in_namespace(namespace, contract.DEFORMATION_MESH)
        )
    )
    mesh = _latest_not_after(((m.stamp_ns, m) for m in meshes if len(m.points)), stamp)
    if mesh is not None:
        colours = np.clip(mesh.colors[:, :3] * 255, 0, 255).astype(np.uint8)
        faces = np.arange(len(mesh.points)).reshape(-1, 3)
        render_mesh_png(out / 'mesh.png', mesh.points, faces, colours)
    if per_frame:
        figure, axis = pyplot.subplots(figsize=(7, 3.5))
        for label, values in per_frame.items():
            axis.plot(values, label=label)
        if takeover is not None:
            axis.axvline(takeover, color='grey', linestyle='--', label='model takes over')
        axis.set_xlabel('frame')
        axis.set_ylabel('RMSE vs ground truth (mm)')
        axis.legend()
        figure.savefig(out / 'error_over_time.png', dpi=100, bbox_inches='tight')
        pyplot.close(figure)


def _figure(name: str, compute: Callable[[], dict]) -> dict:
    """A figure of the report, or why it could not be computed (the run's work is done and
    saved by then: one figure's failure must not cost the others)."""
    try:
        return compute()
    except Exception as error:  # noqa: BLE001 - reported in the report and on stderr
        print(f'tadf-demo: report: {name} not computed: {error}', file=sys.stderr)
        if not isinstance(error, TadfError):
            traceback.print_exc()
        return {'unavailable': f'{type(error).__name__}: {error}'}


def write_report(
    out: Path, input_bag: InputBag, sequence: Path | None, checkpoint: Path, rate: float = 1.0
) -> dict:
    """``rate``: how many times the recorded speed the bag was played at."""
    outputs, namespace = out / 'outputs', input_bag.namespace
    stamps = input_stamps(input_bag)
    export = export_from_points(outputs, namespace, stamps)
    export.save(out / 'deformation.npz')
    try:
        inputs: InputFrames | BagError = InputFrames.read(input_bag, stamps)
    except BagError as error:  # each score that needs them says so
        inputs = error
    published = int(np.isfinite(export.delta).any(axis=(1, 2)).sum())
    takeover = _takeover_frame(outputs, namespace, stamps)

    def from_inputs(score: Callable[[InputFrames], dict]) -> Callable[[], dict]:
        def compute() -> dict:
            if isinstance(inputs, BagError):
                raise inputs
            return score(inputs)

        return compute

    summary: dict = {
        'frames': len(stamps),
        'frames_with_points': published,
        'replay_rate': rate,
        'model_takes_over_at_frame': takeover,
        'consistency': _figure(
            'consistency',
            from_inputs(lambda frames: consistency(frames, input_intrinsics(input_bag), export)),
        ),
        'tracks_forward_backward': _figure(
            'tracks_forward_backward',
            from_inputs(lambda frames: tracks_forward_backward(frames, outputs, namespace, stamps)),
        ),
        'tracker': _last_diagnostics(outputs, 'tadf_tracker'),
        'deformation': _last_diagnostics(outputs, 'tadf_deformation'),
    }
    per_frame: dict[str, list[float]] = {}
    gt = load_ground_truth(sequence) if sequence is not None else None
    if gt is not None:
        true = ground_truth_at_pixels(gt, export.uv).deformation
        estimated = export.delta.astype(np.float64)
        summary['causal'] = ground_truth_errors(estimated[1:], true[1:])
        summary['zero_estimate'] = ground_truth_errors(np.zeros_like(estimated[1:]), true[1:])
        per_frame['published (causal)'] = [
            ground_truth_errors(estimated[i], true[i])['rmse_mm'] for i in range(len(stamps))
        ]
        per_frame['zero displacement'] = [
            ground_truth_errors(np.zeros_like(true[i]), true[i])['rmse_mm']
            for i in range(len(stamps))
        ]
        offline = _offline_quality(checkpoint, outputs, namespace, export, true)
        if offline is not None:
            summary['final_model_offline'] = {
                k: v for k, v in offline.items() if k != 'per_frame_rmse_mm'
            }
            per_frame['final model (offline)'] = offline['per_frame_rmse_mm']
    magnitude = np.linalg.norm(export.delta, axis=-1)
    peak = np.where(np.isfinite(magnitude), magnitude, -1).max(axis=1)
    frame = int(np.argmax(peak))
    _figures(out, outputs, namespace, export, frame, per_frame, takeover)
    report = {'summary': summary, 'per_frame_rmse_mm': per_frame}
    (out / 'report.json').write_text(json.dumps(report, indent=2))
    (out / 'report.md').write_text(report_markdown(summary, input_bag.path, sequence, frame))
    return report
