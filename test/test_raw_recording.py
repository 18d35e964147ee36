"""A raw, distorted stereo recording (the phantom as its raw cameras see it, no depth: stereo
depth from the raw pair) replays through both nodes as well as the rectified one does."""

import json

import numpy as np
import pytest

from ros_helpers import run
from tadf_ros.data.export import DeformationExport
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.data.phantom import reference_positions, write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.evaluation.paper_metrics import ground_truth_errors

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _errors_mm(config: PhantomConfig, sequence_dir, out) -> tuple[float, float]:
    """RMSE of the published positions (`x y z`) and of Δx against the phantom's truth."""
    export = DeformationExport.load(out / 'deformation.npz')
    true = ground_truth_at_pixels(load_ground_truth(sequence_dir), export.uv).deformation
    reference = reference_positions(config, export.uv)
    published = export.positions
    positions = ground_truth_errors(published[1:], reference[None] + true[1:])
    assert positions['points'] > 0.95 * np.isfinite(true[1:]).all(axis=-1).sum()
    return positions['rmse_mm'], ground_truth_errors(export.delta[1:], true[1:])['rmse_mm']


def test_a_raw_distorted_stereo_recording_is_rectified_before_tracking_and_stereo(tmp_path):
    config = PhantomConfig(frames=20, width=320, height=256, seed=5)
    sequence = write_phantom(tmp_path / 'seq', config)
    errors = {}
    for name, lens in (
        ('rectified', []),
        (
            'raw',
            ['--raw-distortion', '-0.25', '0.08', '0', '0', '0', '--raw-right-rotation-deg', '1'],
        ),
    ):
        bag = tmp_path / f'{name}_bag'
        converted = run('tadf-bag-from-endonerf', sequence, bag, '--leave-out', 'depth', *lens)
        assert converted.returncode == 0, converted.stderr
        out = tmp_path / name
        result = run(
            'tadf-demo',
            '--input',
            bag,
            '--out',
            out,
            '--train-after',
            '0',
            '--deformation-param',
            'depth_source:=stereo',
            '--deformation-param',
            'model.enabled:=false',
            timeout=600,
        )
        assert result.returncode == 0, result.stdout + result.stderr
        summary = json.loads((out / 'report.json').read_text())['summary']
        assert summary['frames_with_points'] == summary['frames'] == 20
        errors[name] = _errors_mm(config, sequence, out)
    (rectified_position, rectified_delta), (raw_position, raw_delta) = (
        errors['rectified'],
        errors['raw'],
    )
    assert raw_position <= 1.2 * rectified_position, errors
    assert raw_delta <= 1.2 * rectified_delta, errors
