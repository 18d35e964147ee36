import shutil

import cv2
import numpy as np
import pytest

from tadf_ros.data.endonerf import EndoNerfSequence, SequenceError


def test_reads_frames_in_numeric_order_with_metres_and_masks(small_phantom):
    sequence = EndoNerfSequence(small_phantom)
    assert len(sequence) == 12 and sequence.has_right
    frame = sequence.frame(5)
    assert frame.rgb.shape == (128, 160, 3) and frame.rgb.dtype == np.uint8
    assert frame.excluded.dtype == bool
    valid = np.isfinite(frame.depth_m)
    assert np.nanmin(frame.depth_m) > 0.04 and np.nanmax(frame.depth_m) < 0.12
    raw = cv2.imread(str(small_phantom / 'depth' / 'frame-000005.depth.png'), cv2.IMREAD_UNCHANGED)
    # the depth as the file holds it (0 invalid), under the tool too: as the nodes get it
    np.testing.assert_array_equal(valid, raw > 0)
    np.testing.assert_allclose(frame.depth_m[valid], raw[valid] / 1000.0, rtol=1e-6)
    assert sequence.intrinsics.fx == pytest.approx(569.47 / 4)
    assert sequence.baseline_m == pytest.approx(0.005)


def test_plain_numbered_names_and_intrinsics_from_poses_bounds(small_phantom, tmp_path):
    copy = tmp_path / 'plain'
    for folder in ('images', 'depth', 'masks'):
        (copy / folder).mkdir(parents=True)
        for path in sorted((small_phantom / folder).iterdir()):
            index = int(path.name.split('-')[1].split('.')[0])
            shutil.copy(path, copy / folder / f'{index}.png')
    shutil.copy(small_phantom / 'poses_bounds.npy', copy)
    sequence = EndoNerfSequence(copy)
    assert sequence.keys == list(range(12)) and not sequence.has_right
    assert sequence.intrinsics.cx == pytest.approx((160 - 1) / 2)
    np.testing.assert_array_equal(
        sequence.frame(10).rgb, EndoNerfSequence(small_phantom).frame(10).rgb
    )


def test_a_sequence_without_masks_excludes_nothing(small_phantom, tmp_path):
    copy = tmp_path / 'nomasks'
    shutil.copytree(small_phantom, copy, ignore=shutil.ignore_patterns('gt', 'masks'))
    sequence = EndoNerfSequence(copy)
    assert not sequence.has_masks and EndoNerfSequence(small_phantom).has_masks
    frame = sequence.frame(3)
    assert frame.excluded.shape == (128, 160) and not frame.excluded.any()
    assert np.isfinite(frame.depth_m).mean() > 0.9


def test_real_clip_without_masks_loads(hamlyn_invivo):
    sequence = EndoNerfSequence(hamlyn_invivo)
    assert len(sequence) == 60 and sequence.has_right and not sequence.has_masks
    frame = sequence.frame(0)
    assert (sequence.width, sequence.height) == (360, 288)
    assert sequence.intrinsics.fx == pytest.approx(579.06)
    assert 0.4 < np.isfinite(frame.depth_m).mean() < 0.7
    assert not np.isfinite(frame.depth_m[:, :100]).any()


def test_missing_depth_file_is_named(small_phantom, tmp_path):
    copy = tmp_path / 'broken'
    shutil.copytree(small_phantom, copy, ignore=shutil.ignore_patterns('gt'))
    (copy / 'depth' / 'frame-000004.depth.png').unlink()
    with pytest.raises(SequenceError, match='frame 4.*frame-000004.color.png'):
        EndoNerfSequence(copy)


def test_mask_of_the_wrong_size_is_named(small_phantom, tmp_path):
    copy = tmp_path / 'broken'
    shutil.copytree(small_phantom, copy, ignore=shutil.ignore_patterns('gt'))
    cv2.imwrite(str(copy / 'masks' / 'frame-000002.mask.png'), np.zeros((10, 10), np.uint8))
    sequence = EndoNerfSequence(copy)
    with pytest.raises(SequenceError, match='frame-000002.mask.png is 10 x 10'):
        sequence.frame(2)


def test_missing_folder_and_intrinsics_are_reported(small_phantom, tmp_path):
    with pytest.raises(SequenceError, match='is not a folder'):
        EndoNerfSequence(tmp_path / 'nothing')
    copy = tmp_path / 'nointrinsics'
    shutil.copytree(
        small_phantom,
        copy,
        ignore=shutil.ignore_patterns('gt', 'poses_bounds.npy', 'calibration.yaml'),
    )
    with pytest.raises(SequenceError, match='poses_bounds.npy'):
        EndoNerfSequence(copy)
