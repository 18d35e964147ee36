import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from msg_adapters.flavours import TYPESTORE
from ros_helpers import run
from tadf_ros.data.export import DeformationExport

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_demo_runs_the_main_job_end_to_end(tmp_path):
    out = tmp_path / 'demo'
    result = run(
        'tadf-demo',
        '--out',
        out,
        '--frames',
        '10',
        '--size',
        '160x128',
        '--train-after',
        '3',
        '--deformation-param',
        'model.width:=32',
        '--deformation-param',
        'model.rays_per_batch:=256',
        '--tracker-param',
        'heatmap.publish_rate_hz:=5.0',
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    export = DeformationExport.load(out / 'deformation.npz')
    assert export.causal and export.method == 'tadf' and export.delta.shape[0] == 10
    assert np.isfinite(export.delta).any(axis=(1, 2)).all()
    # the published x y z, as recorded (the contract's optional position)
    assert export.position is not None
    assert np.isfinite(export.position).any(axis=(1, 2)).all()
    with AnyReader([out / 'outputs'], default_typestore=TYPESTORE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for topic in ('tracking/displacement', 'tracking/keypoints', 'deformation/points'):
        assert counts[f'/endoscope/{topic}'] == 10, counts
    # at most heatmap.publish_rate_hz (5, given to the tracker) by the stamps of a 15 Hz stream
    assert 3 <= counts['/endoscope/tracking/heatmap'] <= 5, counts
    assert 1 <= counts['/endoscope/deformation/mesh'] <= 10  # at most mesh.publish_rate_hz
    assert counts['/diagnostics'] > 0 and counts['/endoscope/tracking/reference'] == 1
    report = json.loads((out / 'report.json').read_text())['summary']
    assert report['frames_with_points'] == 10
    assert report['causal']['rmse_mm'] < report['zero_estimate']['rmse_mm']
    assert 'final_model_offline' in report
    tracks = report['tracks_forward_backward']
    assert tracks['frames'] == 10 and tracks['points'] > 100 and tracks['within_1px'] > 0.8
    text = (out / 'report.md').read_text()
    assert 'published, causal' in text
    for name in ('heatmap.png', 'mesh.png', 'error_over_time.png', 'checkpoint.pt'):
        assert (out / name).exists(), name


def test_demo_rejects_a_missing_input(tmp_path):
    result = run('tadf-demo', '--input', tmp_path / 'nothing', '--out', tmp_path / 'o')
    assert result.returncode != 0 and 'neither an EndoNeRF folder nor a bag' in result.stderr


def test_demo_replays_a_recording_under_its_own_names(small_phantom, tmp_path):
    """A bag as a recorded surgery holds it: compressed, its own topic names, no mask; mapped
    onto the nodes' inputs with --remap, it replays and its report is complete."""
    bag = tmp_path / 'recording'
    result = run(
        'tadf-bag-from-endonerf',
        small_phantom,
        bag,
        '--compressed',
        '--topic',
        'image:=/dvrk/left/image_raw',
        'camera_info:=/dvrk/left/camera_info',
        'depth:=/dvrk/depth',
        '--leave-out',
        'mask',
        'right_image',
        'right_camera_info',
    )
    assert result.returncode == 0, result.stderr
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        topics = {c.topic for c in reader.connections}
    assert topics == {
        '/dvrk/left/image_raw/compressed',
        '/dvrk/left/camera_info',
        '/dvrk/depth/compressedDepth',
    }
    out = tmp_path / 'demo'
    result = run(
        'tadf-demo',
        '--input',
        bag,
        '--out',
        out,
        '--train-after',
        '0',
        '--remap',
        '/dvrk/left/image_raw/compressed:=left/image_rect/compressed',
        '/dvrk/left/camera_info:=left/camera_info',
        '/dvrk/depth/compressedDepth:=/endoscope/depth/image/compressedDepth',
        '--deformation-param',
        'model.enabled:=false',
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / 'report.json').read_text())['summary']
    frames = DeformationExport.load(out / 'deformation.npz').delta.shape[0]
    assert summary['frames'] == frames and summary['frames_with_points'] == frames
    assert 'unavailable' not in summary['consistency'], summary['consistency']
    assert summary['consistency']['photometric_error'] < summary['consistency']['zero_motion_error']
    assert summary['tracks_forward_backward']['within_1px'] > 0.8
    assert 'not computed' not in (out / 'report.md').read_text()


def test_demo_refuses_a_remap_of_a_topic_the_bag_lacks(phantom_bag, tmp_path):
    result = run(
        'tadf-demo',
        '--input',
        phantom_bag,
        '--out',
        tmp_path / 'o',
        '--remap',
        '/dvrk/left/image_raw:=left/image_rect',
    )
    assert result.returncode != 0 and 'has no topic /dvrk/left/image_raw' in result.stderr
