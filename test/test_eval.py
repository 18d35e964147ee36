import json

import cv2
import numpy as np
import pytest

from ros_helpers import run
from tadf_ros.data.export import DeformationExport

pytestmark = pytest.mark.ros


@pytest.mark.slow
def test_tadf_eval_writes_metrics_table_export_and_figures(small_phantom, tmp_path):
    uv = np.array([[40.0, 30.0], [80.0, 64.0], [120.0, 100.0]], np.float32)
    np.save(tmp_path / 'uv.npy', uv)
    out = tmp_path / 'eval'
    result = run(
        'tadf-eval',
        small_phantom,
        '--method',
        'direct',
        'tadf',
        '--iterations',
        '3',
        '--noise',
        '0',
        '0.2',
        '--query-uv',
        tmp_path / 'uv.npy',
        '--export',
        tmp_path / 'deformation.npz',
        '--out',
        out,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    results = json.loads((out / 'metrics.json').read_text())
    assert [(r['method'], r['noise']) for r in results] == [
        ('direct', 0.0),
        ('direct', 0.2),
        ('tadf', 0.0),
        ('tadf', 0.2),
    ]
    direct = results[0]
    assert (
        direct['ground_truth']['all']['rmse_mm']
        < direct['ground_truth']['zero_estimate']['rmse_mm']
    )
    assert results[1]['coverage'] < direct['coverage']
    tadf = results[2]
    assert tadf['iterations'] == 3 and tadf['vision']['psnr'] > 5
    assert np.isfinite(tadf['point_cloud']['mse_mm2'])
    table = (out / 'table.md').read_text()
    rows = [line for line in table.splitlines() if line.startswith('|')]
    assert len(rows) == 6 and '| tadf | w/ (0.2)' in table
    tracks = direct['tracks_forward_backward']
    assert tracks['within_1px'] > 0.8 and f'{tracks["within_1px"]:.3f} within 1 px' in table
    export = DeformationExport.load(tmp_path / 'deformation.npz')
    np.testing.assert_array_equal(export.uv, uv)
    assert export.method == 'direct' and export.causal and export.delta.shape == (12, 3, 3)
    for name in ('heatmap.png', 'mesh.png', 'error_per_frame.png', 'deformation.npz'):
        assert (out / 'tadf_noise0' / name).exists(), name
    assert list((out / 'tadf_noise0').glob('mesh_frame*.ply'))


def test_tadf_eval_rejects_bad_input(tmp_path):
    result = run('tadf-eval', tmp_path / 'missing', '--out', tmp_path / 'o')
    assert result.returncode != 0 and 'is not a folder' in result.stderr
    result = run('tadf-eval', tmp_path, '--method', 'nope', '--out', tmp_path / 'o')
    assert result.returncode != 0 and 'invalid choice' in result.stderr


def test_tadf_eval_takes_the_nodes_parameters_checked_as_the_nodes_check_them(
    small_phantom, tmp_path
):
    result = run(
        'tadf-eval', small_phantom, '--deformation-param', 'fit.nope:=1', '--out', tmp_path / 'o'
    )
    assert result.returncode != 0 and "not 'fit.nope'" in result.stderr
    result = run(
        'tadf-eval', small_phantom, '--tracker-param', 'lk.window_px:=2', '--out', tmp_path / 'o'
    )
    assert result.returncode != 0 and 'lk.window_px must be within' in result.stderr
    for given, refusal in (
        ('depth.radius_px:=99', 'depth.radius_px must be within'),
        ('depth_source:=files', 'depth_source must be one of topic, stereo'),
        ('inputs.instrument_detection:=often', 'must be one of never'),
    ):
        result = run(
            'tadf-eval', small_phantom, '--deformation-param', given, '--out', tmp_path / 'o'
        )
        assert result.returncode != 0 and refusal in result.stderr, result.stderr
    scores = {}
    for name, options in (
        ('default', []),
        ('stiff', ['--deformation-param', 'fit.smoothness_m:=1e-5', '--tracker-param',
                   'lk.masked_reacquisition:=false']),
    ):  # fmt: skip
        out = tmp_path / name
        result = run('tadf-eval', small_phantom, '--method', 'fit', *options, '--out', out)
        assert result.returncode == 0, result.stderr
        scores[name] = json.loads((out / 'metrics.json').read_text())[0]['ground_truth']['all']
    # a membrane 50 times as stiff cannot follow the pull (measured: 0.75 against 0.18 mm)
    assert scores['stiff']['rmse_mm'] > 1.2 * scores['default']['rmse_mm']


def test_tadf_eval_matches_stereo_depth_from_the_right_images(small_phantom, tmp_path):
    runs = {}
    for source in ('files', 'stereo'):
        out = tmp_path / source
        result = run(
            'tadf-eval',
            small_phantom,
            '--method',
            'direct',
            '--deformation-param',
            f'depth_source:={"stereo" if source == "stereo" else "topic"}',
            '--out',
            out,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr
        runs[source] = json.loads((out / 'metrics.json').read_text())[0]
    stereo, files = runs['stereo'], runs['files']
    assert (stereo['depth_source'], files['depth_source']) == ('stereo', 'files')
    assert stereo['coverage'] != files['coverage']  # another depth map, other holes
    assert np.isfinite(stereo['ground_truth']['all']['rmse_mm'])
    # each is also scored against the depth source it did not use
    assert (files['independent_depth']['source'], stereo['independent_depth']['source']) == (
        'stereo',
        'files',
    )
    assert files['independent_depth']['samples'] > 0 and stereo['independent_depth']['samples'] > 0


def test_tadf_eval_stereo_needs_right_images(small_phantom, tmp_path):
    sequence = tmp_path / 'left_only'
    sequence.mkdir()
    for name in ('images', 'depth', 'masks', 'calibration.yaml'):
        (sequence / name).symlink_to(small_phantom / name)
    result = run(
        'tadf-eval',
        sequence,
        '--method',
        'direct',
        '--deformation-param',
        'depth_source:=stereo',
        '--out',
        tmp_path / 'o',
    )
    assert result.returncode != 0 and 'needs right/ images' in result.stderr
    result = run('tadf-eval', sequence, '--method', 'direct', '--out', tmp_path / 'files')
    assert result.returncode == 0, result.stderr
    assert (
        'independent_depth' not in json.loads((tmp_path / 'files' / 'metrics.json').read_text())[0]
    )
    result = run(
        'tadf-eval',
        small_phantom,
        '--deformation-param',
        'depth_source:=stereo',
        '--deformation-param',
        'stereo.min_depth_m:=0',
        '--out',
        tmp_path / 'o',
    )
    assert result.returncode != 0 and 'stereo.min_depth_m must be within' in result.stderr


@pytest.mark.slow
def test_tadf_eval_places_points_without_reference_depth_on_the_model_surface(
    small_phantom, tmp_path
):
    sequence = tmp_path / 'holed'
    sequence.mkdir()
    for entry in small_phantom.iterdir():
        if entry.name != 'depth':
            (sequence / entry.name).symlink_to(entry)
    (sequence / 'depth').mkdir()
    for index, path in enumerate(sorted((small_phantom / 'depth').glob('*.png'))):
        depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if index == 0:
            depth[:, :40] = 0  # the reference frame without depth in its left quarter
        cv2.imwrite(str(sequence / 'depth' / path.name), depth)
    out = tmp_path / 'eval'
    result = run(
        'tadf-eval',
        sequence,
        '--method',
        'direct',
        'tadf',
        '--iterations',
        '10',
        '--out',
        out,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    direct = DeformationExport.load(out / 'direct_noise0' / 'deformation.npz')
    tadf = DeformationExport.load(out / 'tadf_noise0' / 'deformation.npz')
    hole = tadf.uv[:, 0] < 30
    assert hole.any() and np.isnan(direct.x_ref[hole]).all()
    placed = np.isfinite(tadf.x_ref[hole]).all(axis=1)
    assert placed.mean() > 0.5 and np.isfinite(tadf.delta[:, hole][:, placed]).all()
    measured = np.isfinite(direct.x_ref).all(axis=1)
    np.testing.assert_array_equal(tadf.x_ref[measured], direct.x_ref[measured])
