"""Where the surgeon works: a narrow, steep grasp and an instrument over an image corner, on
phantoms (the tracker and the fit as the deformation node runs them). The fit follows the
tented tissue where `direct` is the reference; key points the instrument uncovers are tracked
again; a key point the tracker does not see is not published as a track."""

import numpy as np
import pytest

from tadf_ros.data.ground_truth import ground_truth_at_pixels
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.geometry.direct import direct_deformation, reference_points
from tadf_ros.geometry.frame_fit import FrameFitter
from tadf_ros.geometry.pinhole import nearest_pixel, regular_query_grid, sample_bilinear
from tadf_ros.tracking import GridSpec

# 7 mm within a radius of 3 mm (the pull falls to 1/e within 4.2 mm), grasped left of the
# centre by a thin instrument from the lower left corner: the grasp issue's scene, no preset
STEEP_GRASP = PhantomConfig(
    frames=40,
    width=320,
    height=256,
    seed=11,
    pull_m=0.007,
    pull_radius_m=0.003,
    tool_entry='bottom-left',
    grasp_at=(-0.2, 0.1),
    tool_radius_m=0.0015,
)


@pytest.fixture(scope='module')
def steep_grasp(tmp_path_factory):
    root = write_phantom(tmp_path_factory.mktemp('steep') / 'seq', STEEP_GRASP)
    return SequenceData.load(root, GridSpec())


def _estimates(data: SequenceData):
    frames, intrinsics = data.frames, data.sequence.intrinsics
    width, height = data.sequence.width, data.sequence.height
    uv = regular_query_grid(width, height, 8)
    x_ref = reference_points(uv, frames[0].depth_m, intrinsics, depth_radius_px=4)
    column, row = nearest_pixel(uv, width, height)
    fitter = FrameFitter(uv, x_ref, frames[0].excluded[row, column], intrinsics)
    fit, direct = [], []
    for field, frame in zip(data.fields, frames, strict=True):
        fit.append(fitter.fit(sample_bilinear(field, uv), frame.depth_m, frame.excluded).delta)
        direct.append(
            direct_deformation(
                uv, x_ref, sample_bilinear(field, uv), frame.depth_m, intrinsics, frame.excluded
            )
        )
    return uv, np.stack(fit), np.stack(direct)


@pytest.mark.slow
def test_the_fit_follows_tissue_tented_by_a_narrow_grasp(steep_grasp):
    uv, fit, direct = _estimates(steep_grasp)
    truth_at = ground_truth_at_pixels(steep_grasp.gt, uv)
    truth, visible = truth_at.deformation, truth_at.visible
    motion = np.linalg.norm(np.nan_to_num(truth), axis=-1)
    moved = visible & (motion > 0.002)
    assert moved.sum() > 50
    published = np.linalg.norm(fit, axis=-1)[moved] / motion[moved]
    fit_error = np.linalg.norm(fit - truth, axis=-1)[moved]
    direct_error = np.linalg.norm(np.nan_to_num(direct) - truth, axis=-1)[moved]
    # measured: published / true 0.92, RMSE 0.76 mm (direct, which has no track for 3 in 4 of
    # them, 2.9 mm); before the fit judged observations against their neighbours and let its
    # smoothness bend: 0.27 and 2.96 mm
    assert 0.8 < np.median(published) < 1.15
    assert np.sqrt(np.mean(fit_error**2)) < 1.2e-3
    assert np.sqrt(np.mean(fit_error**2)) < 0.8 * np.sqrt(np.mean(direct_error**2))


@pytest.mark.slow
def test_key_points_the_instrument_uncovers_are_seen_again(steep_grasp):
    width, height = steep_grasp.sequence.width, steep_grasp.sequence.height
    u, v = GridSpec().axes(width, height)
    uu, vv = np.meshgrid(u, v)
    truth = ground_truth_at_pixels(steep_grasp.gt, np.stack([uu.ravel(), vv.ravel()], 1)).visible
    seen = steep_grasp.keypoints_visible
    events = found = 0
    for t in range(1, len(truth) - 5):
        uncovered = truth[t] & ~truth[t - 1] & truth[t : t + 5].all(axis=0)
        events += uncovered.sum()
        found += (uncovered & seen[t : t + 5].any(axis=0)).sum()
    # measured: 0.9 of them
    assert events > 20
    assert found / events > 0.75
