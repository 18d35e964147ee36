import numpy as np
import pytest

from msg_adapters import array_to_image, array_to_pointcloud, deserialize, intrinsics_to_camera_info
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.ground_truth import ground_truth_at_pixels, load_ground_truth
from tadf_ros.errors import InputError
from tadf_ros.evaluation.track_metrics import forward_backward, track_accuracy
from tadf_ros.geometry.pinhole import regular_query_grid, sample_bilinear
from tadf_ros.ros.input_decoding import decode
from tadf_ros.ros.tracker_outputs import KEYPOINT_DTYPE, keypoints_cdr
from tadf_ros.tracking import (
    GridSpec,
    GridTracker,
    LucasKanadeConfig,
    LucasKanadeTracker,
    densify,
    fill_invisible,
    grid_points,
)
from tadf_ros.tracking.backend import TrackState
from tadf_ros.tracking.masked_match import MaskedImage, MaskedMatchConfig, masked_match

POINTCLOUD = 'sensor_msgs/msg/PointCloud2'


def test_grid_is_uniform_inside_the_margin():
    points = grid_points(160, 128, GridSpec(4, 5, margin_px=8))
    assert points.shape == (20, 2)
    assert points[:, 0].min() == 8 and points[:, 0].max() == 151
    assert points[:, 1].min() == 8 and points[:, 1].max() == 119
    assert np.allclose(np.diff(np.unique(points[:, 0])), 143 / 4)
    with pytest.raises(ValueError, match='2 x 2'):
        GridSpec(1, 4)


def test_densify_reproduces_an_affine_motion_exactly_everywhere():
    spec = GridSpec(6, 7, margin_px=10)
    u, v = spec.axes(90, 70)
    uu, vv = np.meshgrid(u, v)
    a = np.array([[0.02, -0.05], [0.03, 0.01]])
    b = np.array([1.5, -2.0])
    grid_values = np.einsum('ij,rcj->rci', a, np.stack([uu, vv], -1)) + b
    dense = densify(grid_values, u, v, 90, 70)
    pv, pu = np.mgrid[0:70, 0:90]
    expected = np.einsum('ij,hwj->hwi', a, np.stack([pu, pv], -1)) + b
    assert dense.shape == (70, 90, 2) and dense.dtype == np.float32
    np.testing.assert_allclose(dense, expected, atol=1e-4)
    np.testing.assert_allclose(
        dense[np.rint(vv).astype(int), np.rint(uu).astype(int)], grid_values, atol=0.05
    )


def test_densify_matches_bilinear_sampling_between_key_points():
    u, v = np.array([0.0, 10.0]), np.array([0.0, 10.0])
    grid_values = np.array([[[0.0], [1.0]], [[2.0], [7.0]]])
    dense = densify(grid_values, u, v, 11, 11)
    assert dense[5, 5, 0] == pytest.approx((0 + 1 + 2 + 7) / 4)
    assert dense[0, 3, 0] == pytest.approx(0.3)


def test_fill_invisible_uses_visible_neighbours_and_lowers_support():
    values = np.zeros((5, 5, 2))
    values[..., 0] = 3.0
    visible = np.ones((5, 5), bool)
    visible[2, 2] = False
    values[2, 2] = 100.0
    filled, support = fill_invisible(values, visible)
    np.testing.assert_allclose(filled[2, 2], [3.0, 0.0])
    assert support[2, 2] < 1 and (support[visible] == 1).all()
    empty, none = fill_invisible(values, np.zeros((5, 5), bool))
    assert (empty == 0).all() and (none == 0).all()


def _shifted(image: np.ndarray, du: int, dv: int) -> np.ndarray:
    return np.roll(np.roll(image, dv, axis=0), du, axis=1)


def test_lucas_kanade_follows_a_shift_and_hides_points_under_the_mask():
    rng = np.random.default_rng(0)
    import cv2

    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3)).astype(np.uint8), (0, 0), 2)
    tracker = GridTracker(GridSpec(6, 8, margin_px=20), LucasKanadeTracker(grid_shape=(6, 8)))
    mask = np.zeros((120, 160), bool)
    tracker.process(texture, mask)
    mask[:, :60] = True
    result = tracker.process(_shifted(texture, 3, -2), mask)
    hidden = result.reference_points[:, 0] + 3 < 60 + 6
    assert not result.visible[hidden].any() and result.visible[~hidden].all()
    np.testing.assert_allclose(
        result.points[~hidden] - result.reference_points[~hidden],
        np.tile([3.0, -2.0], ((~hidden).sum(), 1)),
        atol=0.05,
    )
    np.testing.assert_allclose(
        result.grid_displacement.reshape(-1, 2)[hidden], [[3, -2]] * int(hidden.sum()), atol=0.1
    )
    assert (result.confidence[hidden] < result.confidence[~hidden].min()).all()
    np.testing.assert_allclose(
        np.nanmedian(result.dense_displacement.reshape(-1, 2), axis=0), [3, -2], atol=0.05
    )
    # the dense field is no track where the key points around are hidden: filled values are
    # not published as observations; beside them it is interpolated from the visible ones
    dense = result.dense_displacement
    first_seen = result.reference_points[~hidden, 0].min()
    last_hidden = result.reference_points[hidden, 0].max()
    assert np.isnan(dense[:, : int(last_hidden)]).all()
    beside = dense[:, int(np.ceil(first_seen)) :].reshape(-1, 2)
    np.testing.assert_allclose(beside, np.tile([3.0, -2.0], (len(beside), 1)), atol=0.05)
    mask[:] = False
    back = tracker.process(_shifted(texture, 3, -2), mask)
    assert back.visible.all(), 'points must be re-acquired once the mask is gone'


def test_a_key_point_that_moved_less_than_settled_px_skips_its_backward_check(monkeypatch):
    import cv2

    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 160)).astype(np.float32), (0, 0), 2)
    shifts = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 3.0, 3.2, 3.4]  # a jump of 2 px into frame 6
    frames = [
        cv2.warpAffine(
            texture,
            np.float32([[1, 0, du], [0, 1, 0]]),
            (160, 120),
            borderMode=cv2.BORDER_REFLECT101,
        ).astype(np.uint8)
        for du in shifts
    ]
    flow = cv2.calcOpticalFlowPyrLK
    checked: list[int] = []

    def counting(*args, **kwargs):  # the backward checks are the calls through the pyramid
        if kwargs['maxLevel'] > 0:
            checked[-1] += len(args[2])
        return flow(*args, **kwargs)

    monkeypatch.setattr(cv2, 'calcOpticalFlowPyrLK', counting)
    results = {}
    for settled_px in (0.0, 1.0):
        config = LucasKanadeConfig(settled_px=settled_px, settled_check_frames=3)
        tracker = GridTracker(
            GridSpec(6, 8, margin_px=20), LucasKanadeTracker(config, grid_shape=(6, 8))
        )
        tracker.process(frames[0])
        checked.clear()
        tracks = []
        for frame in frames[1:]:
            checked.append(0)
            result = tracker.process(frame)
            assert result.visible.all()
            tracks.append(result.points - result.reference_points)
        results[settled_px] = np.array(tracks), list(checked)
    every, every_checked = results[0.0]
    settled, settled_checked = results[1.0]
    assert every_checked == [48] * 8
    # checked in the first frame, then every third frame, and in the frame of the jump
    assert settled_checked == [48, 0, 0, 48, 0, 48, 0, 0]
    np.testing.assert_array_equal(settled, every)
    np.testing.assert_allclose(
        settled[..., 0], np.array(shifts[1:])[:, None] + 0 * settled[..., 0], atol=0.05
    )


def test_key_points_under_a_specular_highlight_are_hidden_not_tracked():
    import cv2

    rng = np.random.default_rng(2)
    noise = cv2.GaussianBlur(rng.uniform(0, 1, (120, 160)), (0, 0), 2)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    tissue = np.stack([0.55 + 0.35 * noise, 0.15 + 0.25 * noise, 0.15 + 0.25 * noise], -1)
    v, u = np.mgrid[0:120, 0:160]

    def lit(t: int) -> np.ndarray:  # the tissue still, a highlight sliding over it
        spot = np.exp(-((((u - 60 - 2 * t) ** 2 + (v - 60 + t) ** 2) / 10.0**2) ** 4))
        return (np.clip(tissue + 0.9 * spot[..., None], 0, 1) * 255 + 0.5).astype(np.uint8)

    for level in (0.8, 1.0):
        config = LucasKanadeConfig(highlight_level=level)
        tracker = GridTracker(
            GridSpec(6, 8, margin_px=20), LucasKanadeTracker(config, grid_shape=(6, 8))
        )
        tracker.process(lit(0))
        for t in (1, 2, 3):
            result = tracker.process(lit(t))
            distance = np.hypot(*(result.reference_points - [60 + 2 * t, 60 - t]).T)
            under, clear = distance < 12, distance > 25
            assert under.sum() >= 2
            if level < 1:
                assert not result.visible[under].any() and result.visible[clear].all()
                error = np.linalg.norm(result.points - result.reference_points, axis=1)
                assert error[result.visible].max() < 0.5
            else:
                assert result.visible[under].all(), 'no highlight below level 1'


def test_a_chain_of_sequential_matches_ends_after_sequential_max_frames():
    import cv2

    rng = np.random.default_rng(3)

    def texture() -> np.ndarray:
        noise = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 2)
        return (noise - noise.min()) / (noise.max() - noise.min()) * 255

    def shifted(image: np.ndarray, du: float) -> np.ndarray:
        return cv2.warpAffine(
            image,
            np.float32([[1, 0, du], [0, 1, 0]]),
            (160, 120),
            borderMode=cv2.BORDER_REFLECT101,
        )

    # the reference texture fades into another one: the anchored match fails, frame-to-frame
    # matches go on
    first, second = texture(), texture()
    fade = [0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9] + [1] * 7
    frames = [
        ((1 - w) * shifted(first, 0.3 * t) + w * shifted(second, 0.3 * t)).astype(np.uint8)
        for t, w in enumerate(fade)
    ]
    visible_at_end = {}
    for limit in (0, 5):
        config = LucasKanadeConfig(sequential_max_frames=limit)
        tracker = GridTracker(
            GridSpec(6, 8, margin_px=20), LucasKanadeTracker(config, grid_shape=(6, 8))
        )
        tracker.process(frames[0])
        for frame in frames[1:]:
            result = tracker.process(frame)
        visible_at_end[limit] = int(result.visible.sum())
    assert visible_at_end[0] >= 34, 'without a limit the chains go on'
    assert visible_at_end[5] <= 27


def test_key_points_beside_a_painted_instrument_are_tracked_through_the_masked_match():
    """The instrument covers part of their window (painted, as an instrument looks, not the
    texture under it): OpenCV's window holds it and fails, the masked window does not."""
    rng = np.random.default_rng(0)
    import cv2

    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3)).astype(np.uint8), (0, 0), 2)
    mask = np.zeros((120, 160), bool)
    mask[:, :60] = True
    frame = _shifted(texture, 3, -2)
    frame[mask] = 250
    results = {}
    for masked in (True, False):
        config = LucasKanadeConfig(masked_reacquisition=masked)
        tracker = GridTracker(GridSpec(6, 8, margin_px=20), LucasKanadeTracker(config, (6, 8)))
        tracker.process(texture, np.zeros_like(mask))
        results[masked] = tracker.process(frame, mask)
    result = results[True]
    column = result.reference_points[:, 0] + 3
    beside = (column > 60 + 5) & (column < 60 + 5 + 10)  # outside the dilation, window on it
    assert beside.sum() == 6
    assert not results[False].visible[beside].any()
    assert result.visible[beside].all()
    np.testing.assert_allclose(
        result.points[beside] - result.reference_points[beside], [[3.0, -2.0]] * 6, atol=0.05
    )
    clear = (column >= 60 + 5 + 10) & result.visible
    assert (result.confidence[beside] < result.confidence[clear].min()).all()


def test_the_masked_match_refuses_another_texture_and_a_flat_window():
    import cv2

    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (80, 80)).astype(np.uint8), (0, 0), 2)
    other = cv2.GaussianBlur(rng.integers(0, 256, (80, 80)).astype(np.uint8), (0, 0), 2)
    flat = np.full((80, 80), 128, np.uint8)
    clear = np.zeros((80, 80), bool)
    reference = MaskedImage.build(texture, clear, gradients=True)
    point = np.array([[40.0, 40.0]], np.float32)
    config = MaskedMatchConfig()
    _, same, _ = masked_match(reference, MaskedImage.build(texture, clear), point, point, config)
    _, moved, correlation = masked_match(
        reference, MaskedImage.build(other, clear), point, point, config
    )
    flat_reference = MaskedImage.build(flat, clear, gradients=True)
    _, textureless, _ = masked_match(
        flat_reference, MaskedImage.build(flat, clear), point, point, config
    )
    assert same.all() and not moved.any() and not textureless.any()
    assert correlation[0] < config.min_correlation


def test_lucas_kanade_rejects_bad_configuration():
    with pytest.raises(ValueError, match='odd'):
        LucasKanadeConfig(window_px=20)


def test_tracking_on_the_phantom_beats_standing_still(small_phantom):
    sequence = EndoNerfSequence(small_phantom)
    gt = load_ground_truth(small_phantom)
    tracker = GridTracker(GridSpec(12, 16, margin_px=6), LucasKanadeTracker(grid_shape=(12, 16)))
    points, visible = [], []
    for frame in sequence:
        result = tracker.process(frame.rgb, frame.excluded)
        points.append(result.points)
        visible.append(result.visible)
        assert result.dense_displacement.shape == (128, 160, 2)
    points, visible = np.array(points), np.array(visible)
    truth = ground_truth_at_pixels(gt, points[0])
    true, true_visible = truth.tracks, truth.visible
    tracked = track_accuracy(points, visible, true, true_visible)
    still = track_accuracy(np.repeat(points[:1], len(points), 0), visible, true, true_visible)
    # the small phantom moves only a few pixels: compare the finest threshold and the error
    assert tracked.delta_avg > 0.95 > still.delta_avg
    assert tracked.within[1] > still.within[1] + 0.2
    assert tracked.median_epe_px < 0.5 * still.median_epe_px
    assert tracked.occlusion_accuracy > 0.9


def test_frames_of_another_size_are_rejected():
    tracker = GridTracker(GridSpec(4, 4), LucasKanadeTracker(grid_shape=(4, 4)))
    tracker.process(np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match='reference is 64 x 64'):
        tracker.process(np.zeros((32, 64, 3), np.uint8))
    with pytest.raises(ValueError, match='mask is'):
        tracker.process(np.zeros((64, 64, 3), np.uint8), np.zeros((3, 3), bool))


def test_forward_backward_round_trip_is_small_for_the_tracks_and_shows_a_wrong_end(small_phantom):
    frames = list(EndoNerfSequence(small_phantom))
    tracker = GridTracker(GridSpec(12, 16, margin_px=6), LucasKanadeTracker(grid_shape=(12, 16)))
    results = [tracker.process(frame.rgb, frame.excluded) for frame in frames]
    first, last = (TrackState(r.points, r.visible, r.confidence) for r in (results[0], results[-1]))
    images, masks = [f.rgb for f in frames], [f.excluded for f in frames]
    consistent = forward_backward(
        images, masks, first, last, LucasKanadeTracker(grid_shape=(12, 16))
    )
    assert consistent.points > 0.5 * len(first.points) and consistent.frames == len(frames)
    assert consistent.median_px < 0.5 and consistent.within_1px > 0.8
    # the last frame's points 4 px off: tracked back, they land about that far from the start
    shifted = TrackState(last.points + np.float32([4.0, 0.0]), last.visible, last.confidence)
    wrong = forward_backward(images, masks, first, shifted, LucasKanadeTracker(grid_shape=(12, 16)))
    assert wrong.median_px > 2.5 and wrong.within_1px < 0.2


def test_the_field_from_the_key_points_is_the_trackers_field(small_phantom):
    """The deformation node takes tracking/keypoints and interpolates P̂_t as the tracker does
    for tracking/displacement: the same values wherever the tracker's field is known (it is
    also NaN on the pixels its reference frame excluded), hidden key points included."""
    sequence = EndoNerfSequence(small_phantom)
    tracker = GridTracker(GridSpec(12, 16, margin_px=6), LucasKanadeTracker(grid_shape=(12, 16)))
    intrinsics = sequence.intrinsics
    hidden, reference_excluded = 0, None
    whole = regular_query_grid(intrinsics.width, intrinsics.height, 7).astype(np.float64)
    pixels = np.concatenate([whole, whole + [0.37, 0.81], [[-1.0, 3.0], [2.5, 1e9]]])
    columns, rows = np.arange(0, intrinsics.width, 5), np.arange(1, intrinsics.height, 3)
    for frame in sequence:
        result = tracker.process(frame.rgb, frame.excluded)
        if reference_excluded is None:
            reference_excluded = frame.excluded
        hidden += int((~result.visible).sum())
        messages = {
            'image': array_to_image(frame.rgb, 'rgb8', stamp_ns=1, frame_id='cam'),
            'camera_info': intrinsics_to_camera_info(intrinsics, stamp_ns=1, frame_id='cam'),
            'keypoints': deserialize(keypoints_cdr(result, 1, 'cam'), POINTCLOUD),
        }
        tracks = decode(messages).tracks
        field = tracks.dense
        known = np.isfinite(result.dense_displacement).all(axis=-1)
        np.testing.assert_array_equal(field[known], result.dense_displacement[known])
        np.testing.assert_array_equal(np.isnan(field).any(axis=-1), ~known & ~reference_excluded)
        # read where it is needed, it is the dense field sampled there (to float32 rounding)
        np.testing.assert_allclose(tracks.at(pixels), sample_bilinear(field, pixels), atol=1e-4)
        np.testing.assert_allclose(tracks.at(whole), sample_bilinear(field, whole), atol=1e-4)
        np.testing.assert_allclose(
            tracks.on_lattice(columns, rows), field[rows][:, columns], atol=1e-4
        )
    assert hidden > 0


def test_key_points_of_no_grid_or_of_another_image_size_are_refused():
    reference = grid_points(64, 48, GridSpec(4, 4))
    points = np.zeros(len(reference), KEYPOINT_DTYPE)
    points['u0'], points['v0'] = reference[:, 0], reference[:, 1]
    points['u'], points['v'], points['visibility'] = points['u0'], points['v0'], 1.0
    shuffled = points[np.random.default_rng(0).permutation(len(points))]
    intrinsics = CameraIntrinsics.pinhole(64, 48, 60.0, 60.0, 31.5, 23.5)
    uneven = points.copy()
    uneven['u0'][reference[:, 0] == reference[:, 0].max()] += 3.0  # the last column moved out
    uneven['u'] = uneven['u0']
    elsewhere = points.copy()
    elsewhere['u0'] = elsewhere['u'] = points['u0'] * 2  # a grid of an image twice as wide
    for bad, cause in (
        (shuffled, 'keypoints_layout'),
        (points[:5], 'keypoints_layout'),
        (uneven, 'keypoints_layout'),
        (elsewhere, 'size_mismatch'),
    ):
        messages = {
            'image': array_to_image(
                np.zeros((48, 64, 3), np.uint8), 'rgb8', stamp_ns=1, frame_id='c'
            ),
            'camera_info': intrinsics_to_camera_info(intrinsics, stamp_ns=1, frame_id='c'),
            'keypoints': array_to_pointcloud(bad, stamp_ns=1, frame_id='c'),
        }
        with pytest.raises(InputError) as error:
            decode(messages)
        assert error.value.cause == cause
