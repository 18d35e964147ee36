import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from bags.from_endonerf import convert
from msg_adapters import (
    compressed_depth_to_depth_m,
    compressed_image_to_mask,
    compressed_image_to_rgb8,
    deserialize,
    image_to_array,
    image_to_depth_m,
    image_to_mask,
    image_to_rgb8,
    stamp_ns,
)
from msg_adapters.flavours import TYPESTORE, rclpy_class
from ros_helpers import run, spin_until, start
from tadf_ros.data.endonerf import EndoNerfSequence

pytestmark = pytest.mark.ros

TOPICS = [
    '/endoscope/left/image_rect',
    '/endoscope/left/camera_info',
    '/endoscope/depth/image',
    '/endoscope/mask/image',
    '/endoscope/right/image_rect',
    '/endoscope/right/camera_info',
]


def _same_payloads(received: list[bytes], expected: list[bytes]) -> bool:
    """CDR payloads equal up to the encapsulation options and the final alignment padding."""
    return len(received) == len(expected) and all(
        a[4 : len(b)] == b[4:] and 0 <= len(a) - len(b) < 4 and set(a[len(b) :]) <= {0}
        for a, b in zip(received, expected, strict=True)
    )


def _bag_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    messages: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(bag) as reader:
        for connection, timestamp, data in reader.messages():
            messages.setdefault(connection.topic, []).append((timestamp, bytes(data)))
    return messages


def test_converted_bag_holds_the_contract_topics(phantom_bag, small_phantom):
    sequence = EndoNerfSequence(small_phantom)
    with AnyReader([phantom_bag], default_typestore=TYPESTORE) as reader:
        assert sorted(c.topic for c in reader.connections) == sorted(TOPICS)
        assert all(c.msgcount == 12 for c in reader.connections)
        for connection in reader.connections:
            assert connection.ext.offered_qos_profiles, connection.topic
        seen = 0
        for connection, timestamp, data in reader.messages():
            message = reader.deserialize(data, connection.msgtype)
            index = round((timestamp - 1000 * 10**9) * 15 / 1e9)
            assert stamp_ns(message) == timestamp == 1000 * 10**9 + round(index * 1e9 / 15)
            frame = sequence.frame(index)
            if connection.topic.endswith('left/image_rect'):
                assert message.header.frame_id == 'endoscope_left_optical_frame'
                np.testing.assert_array_equal(image_to_rgb8(message), frame.rgb)
            elif connection.topic.endswith('depth/image'):
                assert message.encoding == '32FC1'
                np.testing.assert_array_equal(image_to_depth_m(message), frame.depth_m)
            elif connection.topic.endswith('mask/image'):
                np.testing.assert_array_equal(image_to_mask(message), frame.excluded)
            elif connection.topic.endswith('right/camera_info'):
                assert message.p[3] == pytest.approx(-message.k[0] * 0.005)
                assert message.header.frame_id == 'endoscope_right_optical_frame'
            seen += 1
    assert seen == 72
    mcap_files = list(phantom_bag.glob('*.mcap'))
    with mcap_files[0].open('rb') as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == 72


def test_compressed_bag_holds_image_transport_topics(small_phantom, tmp_path):
    from tadf_ros.cli.demo import _bag_transports
    from tadf_ros.reports.input_bag import InputBag

    out = tmp_path / 'compressed_bag'
    convert(small_phantom, out, compressed=True)
    sequence = EndoNerfSequence(small_phantom)
    with AnyReader([out], default_typestore=TYPESTORE) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {
            '/endoscope/left/image_rect/compressed': 'sensor_msgs/msg/CompressedImage',
            '/endoscope/right/image_rect/compressed': 'sensor_msgs/msg/CompressedImage',
            '/endoscope/mask/image/compressed': 'sensor_msgs/msg/CompressedImage',
            '/endoscope/depth/image/compressedDepth': 'sensor_msgs/msg/CompressedImage',
            '/endoscope/left/camera_info': 'sensor_msgs/msg/CameraInfo',
            '/endoscope/right/camera_info': 'sensor_msgs/msg/CameraInfo',
        }
        for connection, timestamp, data in reader.messages():
            message = reader.deserialize(data, connection.msgtype)
            frame = sequence.frame(round((timestamp - 1000 * 10**9) * 15 / 1e9))
            if connection.topic.endswith('left/image_rect/compressed'):
                assert message.format == 'jpeg'
                error = np.abs(compressed_image_to_rgb8(message).astype(int) - frame.rgb)
                assert error.mean() < 3
            elif connection.topic.endswith('compressedDepth'):
                assert message.format == '16UC1; compressedDepth png'
                np.testing.assert_allclose(
                    compressed_depth_to_depth_m(message), frame.depth_m, atol=1e-6
                )
            elif connection.topic.endswith('mask/image/compressed'):
                np.testing.assert_array_equal(compressed_image_to_mask(message), frame.excluded)
    assert _bag_transports(InputBag(out, '/endoscope')) == {
        'transport.image': 'compressed',
        'transport.mask': 'compressed',
        'transport.depth': 'compressedDepth',
    }


def test_sqlite3_storage_holds_the_same_payloads(small_phantom, phantom_bag, tmp_path):
    out = tmp_path / 'sqlite_bag'
    convert(small_phantom, out, storage='sqlite3')
    assert list(out.glob('*.db3'))
    assert _bag_messages(out) == _bag_messages(phantom_bag)


def test_play_delivers_every_message_intact(phantom_bag, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    node = rclpy.create_node('play_listener', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    expected = _bag_messages(phantom_bag)
    received: dict[str, list[bytes]] = {topic: [] for topic in TOPICS}
    for topic in TOPICS:
        msgtype = (
            'sensor_msgs/msg/CameraInfo' if 'camera_info' in topic else 'sensor_msgs/msg/Image'
        )
        node.create_subscription(
            rclpy_class(msgtype),
            topic,
            lambda data, t=topic: received[t].append(data),
            QoSProfile(depth=100),
            raw=True,
        )
    player = start(
        'tadf-play', phantom_bag, '--rate', '2', '--wait-for-subscribers', '10', '--delay', '2'
    )
    try:
        done = spin_until(executor, lambda: sum(map(len, received.values())) >= 72, 60)
        assert done, {t: len(v) for t, v in received.items()}
        assert player.wait(timeout=20) == 0
    finally:
        player.kill()
        node.destroy_node()
    for topic in TOPICS:
        assert _same_payloads(received[topic], [data for _, data in expected[topic]])


def test_play_options_select_topics_offset_and_remap(phantom_bag, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    node = rclpy.create_node('play_options_listener', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    stamps: list[int] = []
    clock: list[int] = []
    node.create_subscription(
        rclpy_class('sensor_msgs/msg/Image'),
        '/other/image',
        lambda data: stamps.append(stamp_ns(deserialize(data, 'sensor_msgs/msg/Image'))),
        QoSProfile(depth=100),
        raw=True,
    )
    node.create_subscription(
        rclpy_class('rosgraph_msgs/msg/Clock'),
        '/clock',
        lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=100),
    )
    player = start(
        'tadf-play',
        phantom_bag,
        '--topics',
        '/endoscope/left/image_rect',
        '--remap',
        '/endoscope/left/image_rect:=/other/image',
        '--start-offset',
        '0.2',
        '--clock',
        '50',
        '--wait-for-subscribers',
        '10',
        '--delay',
        '2',
    )
    try:
        spin_until(executor, lambda: player.poll() is not None, 30)
        spin_until(executor, lambda: len(stamps) >= 9, 2)
    finally:
        player.kill()
        node.destroy_node()
    first = 1000 * 10**9 + round(3 * 1e9 / 15)
    assert stamps == [1000 * 10**9 + round(i * 1e9 / 15) for i in range(3, 12)]
    assert clock and min(clock) >= first - 1 and clock == sorted(clock)


def test_record_keeps_every_published_image(tmp_path, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from msg_adapters import array_to_image, serialize

    node = rclpy.create_node('record_talker', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    publisher = node.create_publisher(
        rclpy_class('sensor_msgs/msg/Image'), '/rec/image', QoSProfile(depth=10)
    )
    out = tmp_path / 'recorded'
    recorder = start('tadf-record', out, '/rec/image')
    rng = np.random.default_rng(0)
    sent = []
    try:
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0, 20)
        for i in range(30):
            pixels = rng.integers(0, 256, (512, 640, 3), dtype=np.uint8)
            data = serialize(array_to_image(pixels, 'rgb8', stamp_ns=10**9 + i, frame_id='cam'))
            publisher.publish(data)
            sent.append(data)
            executor.spin_once(timeout_sec=1 / 15)
        time.sleep(0.5)
        recorder.send_signal(signal.SIGINT)
        stdout, _ = recorder.communicate(timeout=20)
    finally:
        recorder.kill()
        node.destroy_node()
    assert recorder.returncode == 0
    assert '/rec/image: 30 messages' in stdout
    recorded = _bag_messages(out)['/rec/image']
    assert _same_payloads([data for _, data in recorded], sent)
    assert image_to_array(deserialize(recorded[-1][1], 'sensor_msgs/msg/Image')).shape == (
        512,
        640,
        3,
    )


def test_a_truncated_bag_plays_what_can_be_read(phantom_bag, tmp_path):
    from bags.reading import message_count
    from bags.recovery import recover_mcap

    broken = tmp_path / 'broken'
    shutil.copytree(phantom_bag, broken)
    mcap_file = next(broken.glob('*.mcap'))
    os.truncate(mcap_file, mcap_file.stat().st_size * 6 // 10)  # a killed recorder: no footer
    recovered = recover_mcap(mcap_file)
    assert 0 < len(recovered.messages_read) < 72
    original = _bag_messages(phantom_bag)
    topics = {c.id: c.topic for c in recovered.connections}
    by_topic: dict[str, list[bytes]] = {}
    for channel, _, data in recovered.messages_read:
        by_topic.setdefault(topics[channel], []).append(data)
    for topic, payloads in by_topic.items():  # each topic's first messages, intact
        assert payloads == [data for _, data in original[topic][: len(payloads)]]
        assert message_count(broken, topic) == len(payloads)
    result = run('tadf-play', broken, '--rate', '20')
    assert result.returncode == 0, result.stderr
    assert f'published {len(recovered.messages_read)} messages' in result.stdout
    assert f'recovered {len(recovered.messages_read)} message(s)' in result.stderr
    (tmp_path / 'not_a_bag').mkdir()
    (tmp_path / 'not_a_bag' / 'x.mcap').write_bytes(b'garbage')
    result = run('tadf-play', tmp_path / 'not_a_bag')
    assert result.returncode != 0
    assert 'cannot open bag' in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    'args, reason',
    [
        (['tadf-play', '/nonexistent/bag'], 'does not exist'),
        (['tadf-play', '/nonexistent/bag', '--rate', '0'], '--rate must be positive'),
        (['tadf-bag-from-endonerf', '/nonexistent/seq', '/tmp/never_written'], 'is not a folder'),
        (['tadf-phantom', '/tmp/x', '--size', 'big'], 'size must look like'),
    ],
)
def test_commands_fail_with_one_line(args, reason):
    result = run(*args)
    assert result.returncode != 0
    assert reason in result.stderr


@pytest.mark.parametrize(
    'name',
    [
        'tadf-play',
        'tadf-record',
        'tadf-bag-from-endonerf',
        'tadf-phantom',
        'tadf-tracker',
        'tadf-deformation',
        'tadf-bringup',
        'tadf-eval',
        'tadf-demo',
    ],
)
def test_commands_answer_help(name):
    result = run(name, '--help')
    assert result.returncode == 0 and 'usage' in result.stdout
