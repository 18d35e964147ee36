import cv2
import numpy as np
import pytest

from msg_adapters import (
    ROSBAGS,
    array_to_image,
    deserialize,
    image_to_array,
    intrinsics_to_camera_info,
    pointcloud_to_array,
    serialize,
    stamp_ns,
)
from msg_adapters.flavours import rclpy_class
from ros_helpers import SMALL_GRID, Collector, node_args, spin_until, start, stop
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.evaluation.track_metrics import track_accuracy

pytestmark = pytest.mark.ros

NODE_ARGS = node_args('tracker.yaml', *SMALL_GRID, '-p', 'heatmap.publish_rate_hz:=0.0')
OUTPUTS = {
    '/endoscope/tracking/displacement': 'sensor_msgs/msg/Image',
    '/endoscope/tracking/keypoints': 'sensor_msgs/msg/PointCloud2',
    '/endoscope/tracking/heatmap': 'sensor_msgs/msg/Image',
    '/endoscope/tracking/heatmap/compressed': 'sensor_msgs/msg/CompressedImage',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}


def _wait_for_tracker(node, executor, collector, tracker):
    probe = node.create_publisher(
        rclpy_class('sensor_msgs/msg/Image'), '/endoscope/left/image_rect', 10
    )
    ready = spin_until(
        executor,
        lambda: (
            probe.get_subscription_count() > 0
            and node.count_publishers('/endoscope/tracking/keypoints') > 0
        ),
        30,
    )
    node.destroy_publisher(probe)
    assert ready, stop(tracker)


@pytest.mark.slow
def test_replayed_bag_gives_contract_outputs_that_follow_the_tissue(
    phantom_bag, small_phantom, ros_node
):
    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    tracker = start('tadf-tracker', *NODE_ARGS)
    try:
        _wait_for_tracker(node, executor, collector, tracker)
        player = start('tadf-play', phantom_bag, '--wait-for-subscribers', '10', '--delay', '2')
        done = spin_until(
            executor, lambda: collector.count('/endoscope/tracking/heatmap') >= 12, 60
        )
        seen = collector.count('/diagnostics')
        spin_until(executor, lambda: collector.count('/diagnostics') >= seen + 2, 5)
        assert player.wait(timeout=30) == 0
    finally:
        log = stop(tracker)
    assert done, log
    expected_stamps = [1000 * 10**9 + round(i * 1e9 / 15) for i in range(12)]
    fields = []
    for topic in (
        '/endoscope/tracking/displacement',
        '/endoscope/tracking/keypoints',
        '/endoscope/tracking/heatmap',
        '/endoscope/tracking/heatmap/compressed',
    ):
        messages = [deserialize(data, OUTPUTS[topic]) for data in collector.messages[topic]]
        assert [stamp_ns(m) for m in messages] == expected_stamps, topic
        assert {m.header.frame_id for m in messages} == {'endoscope_left_optical_frame'}
        fields.append(messages)
    displacement, keypoints, heatmap, jpeg = fields
    assert {m.encoding for m in displacement} == {'32FC2'} and displacement[0].width == 160
    assert {m.encoding for m in heatmap} == {'rgb8'} and heatmap[0].height == 128
    assert {m.format for m in jpeg} == {'jpeg'}
    decoded = cv2.imdecode(np.asarray(jpeg[5].data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    raw = np.asarray(heatmap[5].data, np.uint8).reshape(128, 160, 3)
    assert decoded.shape == raw.shape and np.abs(decoded.astype(int) - raw).mean() < 8
    clouds = [pointcloud_to_array(m) for m in keypoints]
    assert clouds[0].dtype.names == ('u0', 'v0', 'u', 'v', 'visibility', 'confidence')
    assert keypoints[0].point_step == 24 and len(clouds[0]) == 12 * 16
    assert set(np.unique(np.concatenate([c['visibility'] for c in clouds]))) <= {0.0, 1.0}
    reference = np.stack([clouds[0]['u0'], clouds[0]['v0']], -1)
    tracked = np.array([np.stack([c['u'], c['v']], -1) for c in clouds])
    visible = np.array([c['visibility'] > 0 for c in clouds])
    gt = load_ground_truth(small_phantom)
    truth = ground_truth_at_pixels(gt, reference)
    true, true_visible = truth.tracks, truth.visible
    accuracy = track_accuracy(tracked, visible, true, true_visible)
    standing = track_accuracy(np.repeat(tracked[:1], 12, 0), visible, true, true_visible)
    assert accuracy.within[1] > standing.within[1] + 0.2
    assert accuracy.median_epe_px < 0.5 * standing.median_epe_px
    field = image_to_array(displacement[8])
    column, row = np.rint(reference[:, 0]).astype(int), np.rint(reference[:, 1]).astype(int)
    seen = visible[8]
    assert seen.mean() > 0.5
    np.testing.assert_allclose(field[row, column][seen], (tracked[8] - reference)[seen], atol=0.3)
    assert np.isnan(field[row, column][~seen]).all()  # a hidden key point is no track
    diagnostics = [
        deserialize(d, OUTPUTS['/diagnostics']) for d in collector.messages['/diagnostics']
    ]
    tracker_status = [s for d in diagnostics for s in d.status if 'tadf_tracker' in s.name]
    assert tracker_status
    final = {kv.key: kv.value for kv in tracker_status[-1].values}
    assert int(final['frames_published']) == 12 and int(final['worker_dropped_frames']) == 0


def _input_messages(stamp: int, image: np.ndarray, mask: np.ndarray, encoding='rgb8'):
    intrinsics = CameraIntrinsics.pinhole(image.shape[1], image.shape[0], 140, 140, 80, 64)
    return {
        '/endoscope/left/image_rect': serialize(
            array_to_image(image, encoding, stamp_ns=stamp, frame_id='cam')
        ),
        '/endoscope/left/camera_info': serialize(
            intrinsics_to_camera_info(intrinsics, stamp_ns=stamp, frame_id='cam', flavour=ROSBAGS)
        ),
        '/endoscope/mask/image': serialize(
            array_to_image(mask, 'mono8', stamp_ns=stamp, frame_id='cam')
        ),
    }


def _input_publishers(node) -> dict:
    """Reliable publishers of the tracker's inputs, by topic."""
    from rclpy.qos import QoSProfile

    types = {
        '/endoscope/left/image_rect': 'sensor_msgs/msg/Image',
        '/endoscope/left/camera_info': 'sensor_msgs/msg/CameraInfo',
        '/endoscope/mask/image': 'sensor_msgs/msg/Image',
    }
    return {
        topic: node.create_publisher(rclpy_class(t), topic, QoSProfile(depth=50))
        for topic, t in types.items()
    }


def _final_tracker_values(collector) -> dict:
    """The tracker's diagnostics values, the latest of each key."""
    diagnostics = [
        deserialize(d, OUTPUTS['/diagnostics']) for d in collector.messages['/diagnostics']
    ]
    return {
        kv.key: kv.value
        for d in diagnostics
        for s in d.status
        if 'tadf_tracker' in s.name
        for kv in s.values
    }


def test_bad_inputs_are_counted_and_skipped_and_reset_restarts(ros_node):
    from std_srvs.srv import Trigger

    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    publishers = _input_publishers(node)
    tracker = start('tadf-tracker', *NODE_ARGS, '-p', 'diagnostics_period_s:=0.2')
    rng = np.random.default_rng(0)

    texture = cv2.GaussianBlur(rng.integers(0, 256, (128, 160, 3)).astype(np.uint8), (0, 0), 2)
    mask = np.zeros((128, 160), np.uint8)
    try:
        assert spin_until(
            executor, lambda: all(p.get_subscription_count() > 0 for p in publishers.values()), 30
        ), stop(tracker)
        executor.spin_once(timeout_sec=0.5)

        def send(stamp, messages):
            for topic, data in messages.items():
                publishers[topic].publish(data)
            spin_until(executor, lambda: False, 0.15)

        send(1, _input_messages(10**9, texture, mask))
        send(
            2,
            _input_messages(
                2 * 10**9, texture[:, :, 0].astype(np.float32) / 255, mask, encoding='32FC1'
            ),
        )
        send(3, _input_messages(3 * 10**9, texture, np.zeros((10, 10), np.uint8)))
        send(4, _input_messages(4 * 10**9, texture, np.full((128, 160), 255, np.uint8)))
        send(5, _input_messages(5 * 10**9, np.roll(texture, 2, axis=1), mask))
        client = node.create_client(Trigger, '/endoscope/tadf_tracker/reset_reference')
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10) and future.result().success
        send(6, _input_messages(6 * 10**9, np.roll(texture, 2, axis=1), mask))
        send(7, _input_messages(7 * 10**9, np.roll(texture, 2, axis=1), mask))
        spin_until(executor, lambda: collector.count('/endoscope/tracking/keypoints') >= 4, 10)
        spin_until(executor, lambda: False, 0.6)
    finally:
        log = stop(tracker)
    clouds = [
        deserialize(d, OUTPUTS['/endoscope/tracking/keypoints'])
        for d in collector.messages['/endoscope/tracking/keypoints']
    ]
    assert [stamp_ns(c) for c in clouds] == [10**9, 5 * 10**9, 6 * 10**9, 7 * 10**9], log
    moved = pointcloud_to_array(clouds[1])
    assert np.median(moved['u'] - moved['u0']) == pytest.approx(2.0, abs=0.1)
    after_reset = pointcloud_to_array(clouds[3])
    assert np.abs(after_reset['u'] - after_reset['u0']).max() < 0.1
    final = _final_tracker_values(collector)
    assert final['skipped.image_encoding'] == '1'
    assert final['skipped.size_mismatch'] == '1'
    assert final['skipped.mask_all_excluded'] == '1'
    stages = [float(final[key]) for key in ('decode_median_ms', 'publish_median_ms')]
    assert all(0 <= stage <= 1e3 for stage in stages), final
    assert 'skipped input (image_encoding' in log
    assert tracker.returncode == 0, log


def test_camera_info_is_the_latest_received_whatever_its_stamp(ros_node):
    node, executor = ros_node
    collector = Collector(node, OUTPUTS)
    publishers = _input_publishers(node)
    tracker = start(
        'tadf-tracker', *NODE_ARGS, '-p', 'diagnostics_period_s:=0.2', '-p', 'sync.queue_size:=2'
    )
    texture = np.random.default_rng(1).integers(0, 256, (128, 160, 4)).astype(np.uint8)
    mask = np.zeros((128, 160), np.uint8)
    try:
        assert spin_until(
            executor, lambda: all(p.get_subscription_count() > 0 for p in publishers.values()), 30
        ), stop(tracker)
        executor.spin_once(timeout_sec=0.5)

        def send(stamp, with_camera_info):
            for topic, data in _input_messages(stamp, texture, mask, 'bgra8').items():
                if with_camera_info or not topic.endswith('camera_info'):
                    publishers[topic].publish(data)
            spin_until(executor, lambda: False, 0.2)

        for second in (1, 2, 3):  # before any camera_info: two wait for it, the oldest is dropped
            send(second * 10**9, with_camera_info=False)
        publishers['/endoscope/left/camera_info'].publish(
            _input_messages(12345, texture, mask, 'bgra8')['/endoscope/left/camera_info']
        )
        send(4 * 10**9, with_camera_info=False)
        spin_until(executor, lambda: collector.count('/endoscope/tracking/keypoints') >= 3, 10)
        spin_until(executor, lambda: False, 0.6)
    finally:
        log = stop(tracker)
    clouds = [
        deserialize(d, OUTPUTS['/endoscope/tracking/keypoints'])
        for d in collector.messages['/endoscope/tracking/keypoints']
    ]
    assert [stamp_ns(c) for c in clouds] == [2 * 10**9, 3 * 10**9, 4 * 10**9], log
    final = _final_tracker_values(collector)
    assert final['skipped.camera_info_missing'] == '1'
