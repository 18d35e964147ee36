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
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    export = DeformationExport.load(out / 'deformation.npz')
    assert export.causal and export.method == 'tadf' and export.delta.shape[0] == 10
    assert np.isfinite(export.delta).any(axis=(1, 2)).all()
    with AnyReader([out / 'outputs'], default_typestore=TYPESTORE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for topic in (
        'tracking/displacement',
        'tracking/keypoints',
        'tracking/heatmap',
        'deformation/points',
    ):
        assert counts[f'/endoscope/{topic}'] == 10, counts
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
