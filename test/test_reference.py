"""The two nodes always agree on the reference (contract): a restarted tracker, a deformation
node started late, ~/reset_reference on the deformation node and a looping bag, over DDS."""

import numpy as np
import pytest

from msg_adapters import pointcloud_to_array, stamp_ns
from msg_adapters.flavours import deserialize
from ros_helpers import (
    NODE_INPUTS,
    NODE_SUBSCRIBERS,
    SMALL_GRID,
    Collector,
    node_args,
    spin_until,
    start,
    stop,
)
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX, robust_local_depth

pytestmark = [pytest.mark.ros, pytest.mark.slow]

POINTS = '/endoscope/deformation/points'
REFERENCE = '/endoscope/tracking/reference'
DIAGNOSTICS = '/diagnostics'
TRACKER = node_args('tracker.yaml', *SMALL_GRID, '-p', 'diagnostics_period_s:=0.3')
# fusion off: each cloud's reference points are compared exactly with its reference frame's
DEFORMATION = node_args(
    'deformation.yaml',
    '-p',
    'diagnostics_period_s:=0.3',
    '-p',
    'model.enabled:=false',
    '-p',
    'fit.fusion_frames:=0',
)
FRAME_S = 1 / 15


def _reference_of(stamp, references):
    """The tracker's reference for a frame: the latest received with a stamp not after it."""
    return next(reference for reference in reversed(references) if reference <= stamp)


def _headers(data):
    return [stamp_ns(deserialize(d, 'std_msgs/msg/Header')) for d in data]


def test_deformation_follows_the_trackers_reference(phantom_bag, small_phantom, ros_node):
    from std_srvs.srv import Trigger

    node, executor = ros_node
    collector = Collector(
        node,
        {
            POINTS: 'sensor_msgs/msg/PointCloud2',
            REFERENCE: 'std_msgs/msg/Header',
            DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
        },
    )
    logs = []
    phases = []  # (references received, clouds received) after each replay

    def play(first_frame, frames):
        offset = max(first_frame - 0.5, 0) * FRAME_S
        player = start(
            'tadf-play',
            phantom_bag,
            '--rate',
            '0.5',
            '--start-offset',
            f'{offset:.4f}',
            '--duration',
            f'{(first_frame + frames - 0.5) * FRAME_S - offset:.4f}',
            '--topics',
            *NODE_INPUTS,
            '--wait-for-subscribers',
            '20',
            '--delay',
            '2',
            '--subscribers',
            *NODE_SUBSCRIBERS,
        )
        assert player.wait(timeout=60) == 0, stop(player)
        spin_until(executor, lambda: False, 1.0)
        phases.append((len(collector.messages[REFERENCE]), collector.count(POINTS)))

    def ready(count):
        assert spin_until(
            executor, lambda: node.count_subscribers('/endoscope/left/image_rect') >= count, 30
        )

    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION)
    try:
        ready(2)
        play(0, 4)  # frames 0-3, reference 0
        logs.append(stop(tracker))
        tracker = start('tadf-tracker', *TRACKER)  # a restarted tracker: reference 5
        ready(2)
        play(5, 2)
        logs.append(stop(deformation))
        deformation = start('tadf-deformation', *DEFORMATION)  # starts late: asks for one
        ready(2)
        play(7, 3)
        client = node.create_client(Trigger, '/endoscope/tadf_deformation/reset_reference')
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10) and future.result().success
        play(10, 2)  # reference 10
        play(0, 4)  # the bag again: stamps jump back
        play(0, 4)  # and again: the same reference stamp
    finally:
        logs += [stop(deformation), stop(tracker)]
    references = _headers(collector.messages[REFERENCE])
    logs.insert(0, f'references {references}, (references, clouds) after each replay {phases}')
    stamps = [1000 * 10**9 + round(i * 1e9 / 15) for i in range(12)]
    assert references[:2] == [stamps[0], stamps[5]], logs
    assert references[-3:] == [stamps[10], stamps[0], stamps[0]], logs
    assert len(references) == 6 and references[2] in stamps[6:10], logs  # asked for by the node
    # each replay of the bag is a new reference, also where its stamp is the last one's
    assert logs[-2].count(f'new reference at {stamps[0] / 1e9:.3f} s') == 2, logs
    clouds = [deserialize(d, 'sensor_msgs/msg/PointCloud2') for d in collector.messages[POINTS]]
    published = [stamp_ns(c) for c in clouds]
    by_phase = np.split(np.array(published), [clouds_seen for _, clouds_seen in phases[:-1]])
    assert by_phase[0].tolist() == stamps[:4], logs
    # the restarted tracker's first frames reach the deformation node once the two processes
    # have discovered each other (about a second); a frame lost before is asked again for
    assert set(by_phase[1].tolist()) <= set(stamps[5:7]), logs
    assert by_phase[2].tolist() and by_phase[2][0] == references[2], logs
    assert by_phase[3].tolist() == stamps[10:12] and by_phase[4].tolist() == stamps[:4], logs
    assert by_phase[5].tolist() == stamps[:4], logs
    sequence = EndoNerfSequence(small_phantom)
    p = sequence.intrinsics.p
    phase_of = np.searchsorted(
        [clouds_seen for _, clouds_seen in phases], np.arange(len(clouds)), side='right'
    )
    for stamp, cloud, phase in zip(published, clouds, phase_of, strict=True):
        reference = stamps.index(_reference_of(stamp, references[: phases[phase][0]]))
        points = pointcloud_to_array(cloud)
        x_ref = np.stack([points[n] - points['d' + n] for n in 'xyz'], -1)
        frame = sequence.frame(reference)
        depth = np.where(frame.excluded, np.nan, frame.depth_m)  # the node excludes the tool
        # the node's reference points take the robust mean of the depths around their pixel
        z = robust_local_depth(
            depth,
            np.rint(points['v0']).astype(int),
            np.rint(points['u0']).astype(int),
            DEFAULT_DEPTH_RADIUS_PX,
        )
        known = np.isfinite(x_ref).all(axis=1)
        assert known.mean() > 0.5
        np.testing.assert_allclose(x_ref[known, 2], z[known], atol=1e-6, err_msg=str(stamp))
        np.testing.assert_allclose(
            x_ref[known, 0], (points['u0'][known] - p[0, 2]) / p[0, 0] * z[known], atol=1e-6
        )
        if stamp == stamps[reference]:
            assert np.nanmax(np.abs([points['dx'], points['dy'], points['dz']])) < 1e-6
    diagnostics = [
        deserialize(d, 'diagnostic_msgs/msg/DiagnosticArray')
        for d in collector.messages[DIAGNOSTICS]
    ]
    mismatched = [
        int(kv.value)
        for d in diagnostics
        for s in d.status
        if 'tadf_deformation' in s.name
        for kv in s.values
        if kv.key == 'skipped.reference_mismatch'
    ]
    assert mismatched and max(mismatched) >= 1
