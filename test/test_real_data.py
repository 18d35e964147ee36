"""Real in-vivo frames (../shared/real/hamlyn_invivo, no masks, SGBM depth with holes) through
the converter and both nodes, scored without ground truth."""

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from msg_adapters.flavours import TYPESTORE
from ros_helpers import live_demo, run
from tadf_ros.data.export import DeformationExport

pytestmark = [pytest.mark.ros, pytest.mark.slow]
FRAMES = 12


def _some_frames(clip: Path, out: Path, frames: slice) -> Path:
    """Some of the clip's frames as an EndoNeRF folder of links (the data stays in shared/)."""
    for folder in ('images', 'depth', 'right'):
        (out / folder).mkdir(parents=True)
        for path in sorted((clip / folder).iterdir())[frames]:
            (out / folder / path.name).symlink_to(path)
    (out / 'calibration.yaml').symlink_to(clip / 'calibration.yaml')
    return out


def test_real_frames_without_masks_through_both_nodes(hamlyn_invivo, tmp_path):
    clip = _some_frames(hamlyn_invivo, tmp_path / 'clip', slice(FRAMES))
    out = tmp_path / 'demo'
    assert 'no mask topic' in live_demo(clip, out)
    with AnyReader([out / 'input_bag'], default_typestore=TYPESTORE) as reader:
        assert '/endoscope/mask/image' not in {c.topic for c in reader.connections}
    export = DeformationExport.load(out / 'deformation.npz')
    assert export.delta.shape[0] == FRAMES
    # the stereo depth covers about half of the reference points; the fit places the others
    # on its fit of the reference depth (measured: 0.87 with a reference position; the rest
    # are on what the colour detector takes for instruments)
    with_reference = np.isfinite(export.x_ref).all(axis=1)
    estimated = np.isfinite(export.delta).all(axis=2)
    assert with_reference.mean() > 0.8
    assert not estimated[:, ~with_reference].any()
    assert (estimated[:, with_reference].mean(axis=1) > 0.95).all()  # measured 1.0
    assert np.isfinite(export.sigma[estimated]).all()
    summary = json.loads((out / 'report.json').read_text())['summary']
    tracks = summary['tracks_forward_backward']
    # measured: 0.50 px median, 0.89 within 3 px, 468 points visible at both ends
    assert tracks['median_px'] < 1.0 and tracks['within_3px'] > 0.75 and tracks['points'] > 300
    scores = summary['consistency']
    # measured: 0.34 against zero motion's 0.72, every textured point estimated
    assert scores['coverage'] > 0.9
    assert scores['photometric_error'] < 0.6 * scores['zero_motion_error']
    assert scores['points'] > 500


def test_tadf_eval_scores_all_three_methods_on_real_frames(hamlyn_invivo, tmp_path):
    # the last frames: with subnormals left flushed after training, scipy's KD-tree of the
    # last frame's point cloud recursed without end (a segmentation fault)
    clip = _some_frames(hamlyn_invivo, tmp_path / 'clip', slice(-FRAMES, None))
    out = tmp_path / 'eval'
    result = run(
        'tadf-eval',
        clip,
        '--method',
        'direct',
        'tadf',
        'endosurf',
        '--iterations',
        '3',
        '--out',
        out,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert [m['method'] for m in metrics] == ['direct', 'tadf', 'endosurf']
    for method in metrics:
        scores = method['consistency']
        assert np.isfinite(scores['photometric_error']) and scores['points'] > 500
        assert 0.4 < method['coverage'] < 0.9
