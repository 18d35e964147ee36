import re

import numpy as np
import pytest

from msg_adapters import (
    ROSBAGS,
    array_to_image,
    array_to_pointcloud,
    deserialize,
    header,
    intrinsics_to_camera_info,
    mesh_from_marker_cdr,
    pointcloud_to_array,
    serialize,
    stamp_ns,
    unpack_rgb,
)
from msg_adapters.flavours import rclpy_class
from ros_helpers import (
    DIAGNOSTICS,
    SMALL_GRID,
    SMALL_MODEL,
    Collector,
    node_args,
    spin_until,
    start,
    stop,
)
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.ground_truth import load_ground_truth
from tadf_ros.evaluation.paper_metrics import ground_truth_errors
from tadf_ros.ros.qos import latched_qos
from tadf_ros.ros.tracker_outputs import KEYPOINT_DTYPE
from tadf_ros.tracking.grid import GridSpec, grid_points

pytestmark = pytest.mark.ros

POINTS = '/endoscope/deformation/points'
MESH = '/endoscope/deformation/mesh'
OUTPUTS = {
    POINTS: 'sensor_msgs/msg/PointCloud2',
    MESH: 'visualization_msgs/msg/Marker',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}
TRACKER = node_args('tracker.yaml', *SMALL_GRID)
DEFORMATION = node_args(
    'deformation.yaml',
    *SMALL_MODEL,
    '-p',
    'model.takeover_iterations:=3',
    '-p',
    'model.takeover_agreement_m:=1.0',
    '-p',
    'model.takeover_image_agreement_px:=0.0',
    '-p',
    'mesh.refresh_iterations:=5',
    '-p',
    'mesh.sdf_resolution:=32',
    '-p',
    'mesh.publish_rate_hz:=0.0',  # every frame's mesh
    '-p',
    'diagnostics_period_s:=0.3',
)
STAMPS = [1000 * 10**9 + round(i * 1e9 / 15) for i in range(12)]


def _wait_subscribed(node, executor, topic, process, count=1):
    ready = spin_until(executor, lambda: node.count_subscribers(topic) >= count, 30)
    assert ready, stop(process)


@pytest.mark.slow
def test_replay_restart_from_checkpoint_and_contract_layouts(
    phantom_bag, small_phantom, ros_node, tmp_path
):
    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    checkpoint = tmp_path / 'deformation.pt'
    save = ['-p', f'checkpoint.save_path:={checkpoint}']
    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION, *save)
    logs = []
    try:
        _wait_subscribed(node, executor, '/endoscope/tracking/keypoints', deformation)
        _wait_subscribed(node, executor, '/endoscope/left/image_rect', tracker, count=2)
        first = start(
            'tadf-play',
            phantom_bag,
            '--rate',
            '0.5',
            '--duration',
            '0.45',
            '--wait-for-subscribers',
            '10',
            '--delay',
            '2',
        )
        assert spin_until(executor, lambda: collector.count(POINTS) >= 7, 60), stop(deformation)
        spin_until(
            executor,
            lambda: int(collector.last_status('tadf_deformation').get('model_iterations', 0)) >= 8,
            60,
        )
        assert first.wait(timeout=30) == 0
        trained = int(collector.last_status('tadf_deformation').get('model_iterations', 0))
        logs.append(stop(deformation, timeout=60))
        assert checkpoint.exists(), logs[-1]
        deformation = start(
            'tadf-deformation', *DEFORMATION, *save, '-p', f'checkpoint.resume_path:={checkpoint}'
        )
        _wait_subscribed(node, executor, '/endoscope/tracking/keypoints', deformation)
        second = start(
            'tadf-play',
            phantom_bag,
            '--rate',
            '0.5',
            '--start-offset',
            '0.45',
            '--wait-for-subscribers',
            '10',
            '--delay',
            '2',
        )
        assert spin_until(executor, lambda: collector.count(POINTS) >= 12, 60), stop(deformation)
        spin_until(executor, lambda: collector.count(MESH) >= 12, 10)
        assert second.wait(timeout=30) == 0
    finally:
        logs.append(stop(deformation, timeout=60))
        stop(tracker)
    clouds = [deserialize(d, OUTPUTS[POINTS]) for d in collector.messages[POINTS]]
    meshes = [mesh_from_marker_cdr(d) for d in collector.messages[MESH]]
    assert [stamp_ns(c) for c in clouds] == STAMPS, logs
    assert [m.stamp_ns for m in meshes] == STAMPS
    assert {c.header.frame_id for c in clouds} == {'endoscope_left_optical_frame'}
    assert [f.name for f in clouds[0].fields] == [
        'x',
        'y',
        'z',
        'dx',
        'dy',
        'dz',
        'magnitude',
        'u0',
        'v0',
        'rgb',
        'sigma',
    ]
    assert clouds[0].point_step == 44 and not clouds[0].is_dense
    points = [pointcloud_to_array(c) for c in clouds]
    for cloud in points[1:]:
        np.testing.assert_array_equal(cloud['u0'], points[0]['u0'])
        np.testing.assert_array_equal(cloud['v0'], points[0]['v0'])
    x_ref = [np.stack([p[n] - p['d' + n] for n in 'xyz'], -1) for p in points]
    # the resumed node kept the reference (a new one would start from where the tissue is
    # now, mm away) and its canonical positions as fused (fit.fusion_frames) by the checkpoint
    assert np.nanmax(np.abs(x_ref[7] - x_ref[0])) < 1e-3
    for mesh in meshes:
        assert len(mesh.points) == len(mesh.colors) > 0 and (mesh.colors[:, 3] == 1).all()
    magnitude = points[6]['magnitude']
    colours = unpack_rgb(points[6]['rgb'])
    known = np.isfinite(magnitude)
    assert (points[6]['sigma'][known] > 0).all() and np.isnan(points[6]['sigma'][~known]).all()
    assert colours[known][np.argmax(magnitude[known])].tolist() == [253, 231, 37]  # viridis top
    gt = load_ground_truth(small_phantom)
    column = np.rint(points[0]['u0']).astype(int)
    row = np.rint(points[0]['v0']).astype(int)
    true = np.asarray(gt['deformation'][:, row, column], np.float64)
    estimated = np.stack([np.stack([p['dx'], p['dy'], p['dz']], -1) for p in points])
    causal = ground_truth_errors(estimated[1:], true[1:])
    zero = ground_truth_errors(np.zeros_like(true[1:]), true[1:])
    # medians: a model forced to take over after 3 iterations throws a few points far
    # (measured: median 0.53 mm against zero motion's 1.09, max 11 mm)
    assert causal['median_mm'] < 0.8 * zero['median_mm'], (causal, zero)
    resumed = ground_truth_errors(estimated[7:], true[7:])
    assert (
        resumed['median_mm'] < ground_truth_errors(np.zeros_like(true[7:]), true[7:])['median_mm']
    )
    # the resumed model is the one trained before, and trains on (what a model of a few
    # iterations estimates is luck: its size is not asserted)
    resumed_at = re.search(r'resumed from \S+ at iteration (\d+)', logs[-1])
    assert resumed_at and int(resumed_at[1]) >= max(trained, 1), (trained, logs[-1])
    final = collector.last_status('tadf_deformation')
    assert final['estimate_source'] == 'model'
    assert int(final['model_iterations']) >= max(int(resumed_at[1]), 8), final


def _keypoints(displacement, width, height, stamp):
    """The tracker's key points (4 x 4) of a uniform ``displacement`` (du, dv) px."""
    reference = grid_points(width, height, GridSpec(4, 4))
    points = np.zeros(len(reference), KEYPOINT_DTYPE)
    points['u0'], points['v0'] = reference[:, 0], reference[:, 1]
    points['u'], points['v'] = reference[:, 0] + displacement[0], reference[:, 1] + displacement[1]
    points['visibility'] = points['confidence'] = 1.0
    return array_to_pointcloud(points, stamp_ns=stamp, frame_id='cam', flavour=ROSBAGS)


def _frame(stamp, rgb, depth, mask, displacement):
    """The deformation node's inputs, the tracker's uniform (du, dv) px ``displacement`` among
    them unless None."""
    height, width = rgb.shape[:2]
    intrinsics = CameraIntrinsics.pinhole(
        width, height, 140.0, 140.0, (width - 1) / 2, (height - 1) / 2
    )
    messages = {
        '/endoscope/left/image_rect': array_to_image(rgb, 'rgb8', stamp_ns=stamp, frame_id='cam'),
        '/endoscope/left/camera_info': intrinsics_to_camera_info(
            intrinsics, stamp_ns=stamp, frame_id='cam', flavour=ROSBAGS
        ),
        '/endoscope/depth/image': array_to_image(depth, '32FC1', stamp_ns=stamp, frame_id='cam'),
        '/endoscope/mask/image': array_to_image(mask, 'mono8', stamp_ns=stamp, frame_id='cam'),
    }
    if displacement is not None:
        messages['/endoscope/tracking/keypoints'] = _keypoints(displacement, width, height, stamp)
    return {topic: serialize(message) for topic, message in messages.items()}


def _input_publishers(node):
    """Reliable publishers of the deformation node's inputs by topic, and a latched
    tracking/reference that announces 1 s as the tracker's reference."""
    from rclpy.qos import QoSProfile

    types = {
        '/endoscope/left/image_rect': 'sensor_msgs/msg/Image',
        '/endoscope/left/camera_info': 'sensor_msgs/msg/CameraInfo',
        '/endoscope/depth/image': 'sensor_msgs/msg/Image',
        '/endoscope/mask/image': 'sensor_msgs/msg/Image',
        '/endoscope/tracking/keypoints': 'sensor_msgs/msg/PointCloud2',
    }
    publishers = {
        topic: node.create_publisher(rclpy_class(t), topic, QoSProfile(depth=50))
        for topic, t in types.items()
    }
    reference = node.create_publisher(
        rclpy_class('std_msgs/msg/Header'), '/endoscope/tracking/reference', latched_qos()
    )
    reference.publish(serialize(header(ROSBAGS, 10**9, 'cam')))
    return publishers, reference


def test_bad_inputs_are_counted_and_the_node_keeps_publishing(ros_node, tmp_path):
    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    publishers, reference = _input_publishers(node)
    deformation = start(
        'tadf-deformation',
        *DEFORMATION,
        '-p',
        'model.enabled:=false',
        '-p',
        f'export.ply_dir:={tmp_path / "ply"}',
    )
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = np.full((48, 64), 0.08, np.float32)
    mask = np.zeros((48, 64), np.uint8)
    still = np.zeros(2, np.float32)
    try:
        assert spin_until(
            executor,
            lambda: all(p.get_subscription_count() > 0 for p in [*publishers.values(), reference]),
            30,
        ), stop(deformation)
        executor.spin_once(timeout_sec=0.5)
        frames = [
            _frame(1 * 10**9, rgb, depth, mask, still),
            _frame(2 * 10**9, rgb, np.full_like(depth, np.nan), mask, still),
            _frame(3 * 10**9, rgb, depth, mask, None),
            _frame(4 * 10**9, rgb[:40], depth[:40], mask[:40], still),
            _frame(5 * 10**9, rgb, depth, mask, still + np.float32([1.0, 0.0])),
        ]
        for messages in frames:
            for topic, data in messages.items():
                publishers[topic].publish(data)
            spin_until(executor, lambda: False, 0.2)
        spin_until(executor, lambda: collector.count(POINTS) >= 2, 10)
        spin_until(executor, lambda: False, 1.0)
    finally:
        log = stop(deformation)
    clouds = [deserialize(d, OUTPUTS[POINTS]) for d in collector.messages[POINTS]]
    # frame 2 has no valid depth: estimated from its tracks and counted
    assert [stamp_ns(c) for c in clouds] == [10**9, 2 * 10**9, 5 * 10**9], log
    moved = pointcloud_to_array(clouds[2])
    assert np.nanmedian(moved['dx']) == pytest.approx(0.08 / 140.0, rel=0.05)
    final = collector.last_status('tadf_deformation')
    assert final['frames_without_depth'] == '1'
    assert final['skipped.size_mismatch'] == '1'
    assert int(final['sync_dropped_unmatched']) >= 1
    assert final['estimate_source'] == 'fit' and final['model_parts'] == 'none'
    assert deformation.returncode == 0, log
    import trimesh

    plies = sorted((tmp_path / 'ply').glob('*.ply'))
    assert [p.name for p in plies] == [f'mesh_{s * 10**9}.ply' for s in (1, 2, 5)]
    mesh = trimesh.load(plies[1], process=False)
    assert len(mesh.faces) > 0 and mesh.visual.vertex_colors.dtype == np.uint8


def test_an_unwritable_export_folder_is_reported_and_the_topics_go_on(ros_node, tmp_path):
    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    publishers, reference = _input_publishers(node)
    blocked = tmp_path / 'a_file'
    blocked.write_text('not a folder')
    deformation = start(
        'tadf-deformation',
        *DEFORMATION,
        '-p',
        'model.enabled:=false',
        '-p',
        f'export.ply_dir:={blocked / "ply"}',
    )
    rgb = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = np.full((48, 64), 0.08, np.float32)
    mask = np.zeros((48, 64), np.uint8)
    try:
        assert spin_until(
            executor,
            lambda: all(p.get_subscription_count() > 0 for p in [*publishers.values(), reference]),
            30,
        )
        executor.spin_once(timeout_sec=0.5)
        for second in (1, 2, 3):
            shift = np.full(2, 0.5 * (second - 1), np.float32)
            for topic, data in _frame(second * 10**9, rgb, depth, mask, shift).items():
                publishers[topic].publish(data)
            spin_until(executor, lambda: False, 0.2)
        spin_until(executor, lambda: collector.count(POINTS) >= 3, 10)
        spin_until(
            executor,
            lambda: (
                int(collector.last_status('tadf_deformation').get('ply_export_failures', 0)) >= 3
            ),
            5,
        )
    finally:
        log = stop(deformation)
    assert [stamp_ns(deserialize(d, OUTPUTS[POINTS])) for d in collector.messages[POINTS]] == [
        10**9,
        2 * 10**9,
        3 * 10**9,
    ], log
    assert int(collector.last_status('tadf_deformation')['ply_export_failures']) == 3
    assert log.count('cannot write') == 1 and str(blocked) in log
    assert deformation.returncode == 0, log
