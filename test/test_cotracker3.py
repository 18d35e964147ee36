"""CoTracker3 port: conformance with the official implementation's outputs (the fixture)."""

import json

import numpy as np
import pytest
import torch

from conftest import shared_dir, shared_missing
from tadf_ros.tracking.cotracker3 import fixture_state_dict, load_model, run_protocol
from tadf_ros.tracking.cotracker3.model import CoTracker3Online

FIXTURE = shared_dir() / 'cotracker3_fixture'
needs_fixture = pytest.mark.usefixtures('fixture')


@pytest.fixture(scope='module')
def fixture():
    if not (FIXTURE / 'keys.json').exists():
        shared_missing(FIXTURE)
    keys = json.loads((FIXTURE / 'keys.json').read_text())
    return {
        'keys': keys,
        'state': fixture_state_dict(keys),
        'video': np.load(FIXTURE / 'video.npy'),
        'queries': np.load(FIXTURE / 'queries.npy'),
        'reference': dict(np.load(FIXTURE / 'reference.npz')),
    }


@needs_fixture
def test_state_dict_layout_is_the_official_one(fixture):
    ours = [(name, list(tensor.shape)) for name, tensor in CoTracker3Online().state_dict().items()]
    assert ours == [(name, list(shape)) for name, shape in fixture['keys']]


@needs_fixture
@pytest.mark.slow
def test_protocol_reproduces_the_official_outputs(fixture):
    result = run_protocol(fixture['state'], fixture['video'], fixture['queries'])
    reference = fixture['reference']
    assert result['tracks'].shape == reference['tracks'].shape == (32, 25, 2)
    assert np.abs(result['tracks'] - reference['tracks']).max() < 1e-2
    assert np.abs(result['visibility'] - reference['visibility']).max() < 1e-3
    assert np.abs(result['confidence'] - reference['confidence']).max() < 1e-3


def _own_keys():
    return [(name, list(t.shape)) for name, t in CoTracker3Online().state_dict().items()]


def test_loading_is_strict():
    state = fixture_state_dict(_own_keys())
    load_model(state)
    del state['corr_mlp.fc1.bias']
    with pytest.raises(RuntimeError, match='corr_mlp.fc1.bias'):
        load_model(state)


def test_output_shapes_and_ranges():
    rng = np.random.default_rng(0)
    video = rng.integers(0, 256, (16, 32, 48, 3), dtype=np.uint8)
    queries = np.array([[0, 10, 10], [0, 30, 20], [0, 5, 25]], np.float32)
    result = run_protocol(fixture_state_dict(_own_keys(), seed=1), video, queries)
    assert result['tracks'].shape == (16, 3, 2) and result['tracks'].dtype == np.float32
    for name in ('visibility', 'confidence'):
        assert result[name].shape == (16, 3)
        assert (result[name] >= 0).all() and (result[name] <= 1).all()
    assert np.isfinite(result['tracks']).all()


def test_chunks_must_fit_the_window():
    model = load_model(fixture_state_dict(_own_keys()))
    with pytest.raises(ValueError, match='at most 16'):
        model.forward_online(torch.zeros(1, 17, 3, 32, 32), torch.zeros(1, 1, 3))
    with pytest.raises(ValueError, match='multiple of 4'):
        model.forward_online(torch.zeros(1, 16, 3, 30, 32), torch.zeros(1, 1, 3))


@needs_fixture
@pytest.mark.slow
def test_online_driver_fed_frame_by_frame_gives_the_fixture_tracks(fixture):
    from tadf_ros.tracking.cotracker3.backend import CoTracker3Backend

    backend = CoTracker3Backend(load_model(fixture['state']), resolution=(96, 128))
    video, queries = fixture['video'], fixture['queries']
    mask = np.zeros(video.shape[1:3], bool)
    ready = backend.start(video[0], queries[:, 1:], mask)
    lag = {}
    for index in range(1, len(video)):
        new = backend.track(video[index], mask)
        lag.update({frame: index - frame for frame, _ in new})
        ready += new
    assert len(lag) == 24 and max(lag.values()) == backend.latency_frames == 15
    ready += backend.flush()
    assert [frame for frame, _ in ready] == list(range(32))
    tracks = np.stack([state.points for _, state in ready])
    assert np.abs(tracks - fixture['reference']['tracks']).max() < 1e-2
    inside = ((tracks >= 0) & (tracks <= [127, 95])).all(axis=-1)
    visible = np.stack([state.visible for _, state in ready])
    np.testing.assert_array_equal(visible, (fixture['reference']['visibility'] > 0.5) & inside)


@pytest.mark.ros
def test_tracker_node_explains_the_missing_checkpoint():
    from ros_helpers import run

    result = run('tadf-tracker', '--ros-args', '-p', 'backend:=cotracker3')
    assert result.returncode != 0
    assert 'cotracker3.checkpoint' in result.stderr and 'CC-BY-NC' in result.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_tracker_node_tracks_with_cotracker3_from_a_checkpoint(tmp_path, ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from bags.from_endonerf import convert
    from msg_adapters import deserialize, pointcloud_to_array, stamp_ns
    from ros_helpers import Collector, node_args, spin_until, start, stop
    from tadf_ros.data.phantom import write_phantom
    from tadf_ros.data.phantom_scene import PhantomConfig

    checkpoint = tmp_path / 'weights.pth'
    torch.save({'model': fixture_state_dict(_own_keys(), seed=3)}, checkpoint)
    sequence = write_phantom(
        tmp_path / 'seq', PhantomConfig(frames=18, width=64, height=48, seed=2)
    )
    convert(sequence, tmp_path / 'bag')
    node = rclpy.create_node('cotracker_test', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    topic = '/endoscope/tracking/keypoints'
    collector = Collector(node, {topic: 'sensor_msgs/msg/PointCloud2'})
    tracker = start(
        'tadf-tracker',
        *node_args(
            'tracker.yaml',
            '-p',
            'backend:=cotracker3',
            '-p',
            f'cotracker3.checkpoint:={checkpoint}',
            '-p',
            'cotracker3.height:=48',
            '-p',
            'cotracker3.width:=64',
            '-p',
            'grid.rows:=3',
            '-p',
            'grid.cols:=4',
        ),
    )
    try:
        player = start(
            'tadf-play',
            tmp_path / 'bag',
            '--rate',
            '0.5',
            '--wait-for-subscribers',
            '30',
            '--delay',
            '2',
        )
        spin_until(executor, lambda: collector.count(topic) >= 8, 120)
        spin_until(executor, lambda: False, 2)
        assert player.wait(timeout=60) == 0
    finally:
        log = stop(tracker)
        node.destroy_node()
    clouds = [deserialize(d, 'sensor_msgs/msg/PointCloud2') for d in collector.messages[topic]]
    assert [stamp_ns(c) for c in clouds] == [
        1000 * 10**9 + round(i * 1e9 / 15) for i in range(8)
    ], log
    points = pointcloud_to_array(clouds[-1])
    assert len(points) == 12 and np.isfinite(points['u']).all()
    assert 'skipped' not in log
