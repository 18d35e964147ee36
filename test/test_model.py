import cv2
import numpy as np
import pytest
import torch
from session_helpers import phantom_input_frames, small_model_config

from tadf_ros.camera import CameraIntrinsics, scaled_intrinsics
from tadf_ros.data.export import DeformationExport
from tadf_ros.errors import CheckpointError
from tadf_ros.evaluation.paper_metrics import ground_truth_errors, point_cloud_errors, psnr, ssim
from tadf_ros.geometry.pinhole import depth_to_points, regular_query_grid
from tadf_ros.geometry.track_field import DenseTrackField
from tadf_ros.model.config import TADFConfig, endosurf_config
from tadf_ros.model.frame_buffer import training_frame
from tadf_ros.model.scene import SceneNormalisation, TrackLookup
from tadf_ros.model.trainer import Trainer
from tadf_ros.torch_device import denormals_flushed


@pytest.fixture(scope='module')
def phantom_frames(small_phantom):
    return phantom_input_frames(small_phantom)


def _trainer(frames, config) -> Trainer:
    trainer = Trainer.for_reference(
        config,
        frames[0].intrinsics,
        frames[0].depth_m,
        0,
        frames[0].excluded,
        recent_ray_fraction=0.0,
    )
    for index, frame in enumerate(frames):
        trainer.add_frame(
            index * 66_666_667, frame.rgb, frame.depth_m, frame.excluded, frame.displacement
        )
    return trainer


def test_training_lowers_the_loss(phantom_frames):
    trainer = _trainer(phantom_frames, small_model_config())
    losses = [trainer.step()['total'] for _ in range(40)]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5])
    assert trainer.iteration == 40


def _subnormals_survive() -> bool:
    return float((np.array([1e-310]) * 1.0)[0]) > 0.0


def test_subnormals_are_flushed_only_while_the_model_works(phantom_frames):
    import torch

    if not torch.set_flush_denormal(False):
        pytest.skip('this CPU cannot flush subnormals')
    with denormals_flushed():
        with denormals_flushed():
            assert not _subnormals_survive()
        assert not _subnormals_survive()  # the inner block leaves the outer one's mode
    assert _subnormals_survive()
    trainer = _trainer(phantom_frames[:3], small_model_config())
    trainer.step()
    trainer.deformation(np.array([[0.0, 0.0, 0.07]]), 66_666_667, None)
    # left on, it made scipy's cKDTree build recurse without end on a real depth point cloud
    assert _subnormals_survive()


def _rigid_scene(shift_px: float, frames: int = 4):
    """A textured plane 80 mm away, translated sideways by ``shift_px`` per frame."""
    rng = np.random.default_rng(0)
    width, height = 64, 48
    intrinsics = CameraIntrinsics.pinhole(width, height, 60.0, 60.0, 31.5, 23.5)
    texture = cv2.GaussianBlur(
        rng.integers(0, 256, (height, 3 * width, 3)).astype(np.uint8), (0, 0), 1.5
    )
    depth = np.full((height, width), 0.08, np.float32)
    images, fields = [], []
    for t in range(frames):
        matrix = np.float32([[1, 0, -width + shift_px * t], [0, 1, 0]])
        images.append(cv2.warpAffine(texture, matrix, (width, height), flags=cv2.INTER_LINEAR))
        fields.append(np.full((height, width, 2), [shift_px * t, 0.0], np.float32))
    return intrinsics, depth, images, fields


@pytest.mark.slow
def test_tadf_recovers_a_known_rigid_shift_better_than_zero():
    # 1.5 px per frame stays within the reach of the photometric loss (seeds 0-3: 3-7 % of
    # the shift left over); at 3 px per frame some seeds settle in a local minimum (29 %).
    config = small_model_config(train_scale=1.0, learning_rate=3e-3)
    assert _rigid_shift_error(config, shift_px=1.5, iterations=200) < 0.25


def _rigid_shift_error(config, shift_px: float, iterations: int, later_depth: bool = True) -> float:
    """Median error, as a share of the shift, of the deformation at the last frame; without
    ``later_depth`` only the reference frame has depth."""
    intrinsics, depth, images, fields = _rigid_scene(shift_px=shift_px)
    trainer = Trainer.for_reference(config, intrinsics, depth, 0, recent_ray_fraction=0.0)
    excluded = np.zeros(depth.shape, bool)
    no_depth = np.full_like(depth, np.nan)
    for t, (image, field) in enumerate(zip(images, fields, strict=True)):
        trainer.add_frame(
            t * 10**8,
            image,
            depth if t == 0 or later_depth else no_depth,
            excluded,
            DenseTrackField(field),
        )
    for _ in range(iterations):
        trainer.step()
    uv = regular_query_grid(64, 48, 8)
    x_ref = depth_to_points(depth, intrinsics)[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    truth = np.array([(len(images) - 1) * shift_px * 0.08 / 60.0, 0.0, 0.0])
    estimated = trainer.deformation(x_ref, (len(images) - 1) * 10**8, fields[-1])
    return float(np.median(np.linalg.norm(estimated - truth, axis=1)) / np.linalg.norm(truth))


def test_the_track_offset_puts_the_untrained_model_on_the_tracks():
    values = small_model_config(train_scale=1.0).to_dict()
    values['deformation']['track_offset'] = True
    assert _rigid_shift_error(TADFConfig.from_dict(values), shift_px=3.0, iterations=0) < 1e-3
    # EndoSurf has no P̂ to move along: the option changes nothing there
    values['deformation']['use_tracks'] = False
    assert _rigid_shift_error(TADFConfig.from_dict(values), shift_px=3.0, iterations=0) == 1.0


@pytest.mark.slow
@pytest.mark.parametrize('method', ['tadf', 'endosurf'])
def test_track_supervision_starts_the_model_where_the_tracks_are(method):
    # 3 px per frame is beyond the photometric loss's reach in 100 iterations (measured: 100 %
    # of the shift left over for TADF and EndoSurf, seeds 0 and 1); the track loss leaves
    # 0.7-2.1 %.
    values = small_model_config(train_scale=1.0, learning_rate=3e-3).to_dict()
    values['deformation']['use_tracks'] = method == 'tadf'
    values['loss']['track'] = 1.0
    assert _rigid_shift_error(TADFConfig.from_dict(values), shift_px=3.0, iterations=100) < 0.1
    if method == 'tadf':  # the control: the same training without the track loss
        values['loss']['track'] = 0.0
        assert _rigid_shift_error(TADFConfig.from_dict(values), shift_px=3.0, iterations=100) > 0.5


def test_track_pairs_take_reference_depths_where_the_reference_has_none():
    intrinsics, depth, images, fields = _rigid_scene(shift_px=1.0)
    left_unknown = depth.copy()
    left_unknown[:, :32] = np.nan
    trainer = Trainer.for_reference(small_model_config(train_scale=1.0), intrinsics, depth, 0)
    for t, (image, field) in enumerate(zip(images, fields, strict=True)):
        trainer.add_frame(
            t * 10**8,
            image,
            left_unknown if t == 0 else depth,
            np.zeros(depth.shape, bool),
            DenseTrackField(field),
        )
    buffer, generator = trainer.buffer, torch.Generator().manual_seed(0)
    pixels = buffer.reference_pixels_without_depth()
    assert len(pixels) == 32 * 48
    measured = buffer.sample_track_pairs(4096, generator)
    assert ((measured.x_ref - buffer.origin)[:, 0] > 0).all()  # the right half only
    model_depth = torch.full((64 * 48,), float('nan'))
    model_depth[pixels] = 0.5
    both = buffer.sample_track_pairs(4096, generator, model_depth)
    left = (both.x_ref - buffer.origin)[:, 0] < 0
    assert 0.3 < left.float().mean() < 0.7
    torch.testing.assert_close(
        (both.x_ref - buffer.origin)[left, 2], torch.full((int(left.sum()),), 0.5)
    )
    trainer.config.loss.track, trainer.config.loss.track_model_depth_from = 1.0, 0
    trainer.config.loss.track_model_depth_every = 1
    for _ in range(3):  # each step places those pixels on the model's surface first
        assert np.isfinite(trainer.step()['track'])


@pytest.mark.slow
def test_track_pairs_without_depth_in_the_later_frames_take_the_model_s_depth():
    # measured, seeds 0 / 1: 99.6 / 98.9 % of the shift left over without, 8.9 / 6.7 % with
    values = small_model_config(train_scale=1.0, learning_rate=3e-3).to_dict()
    values['loss']['track'] = 1.0
    values['loss']['track_model_depth'] = False
    assert (
        _rigid_shift_error(
            TADFConfig.from_dict(values), shift_px=3.0, iterations=100, later_depth=False
        )
        > 0.5
    )  # no pair has depth at both ends
    values['loss']['track_model_depth'] = True
    assert (
        _rigid_shift_error(
            TADFConfig.from_dict(values), shift_px=3.0, iterations=100, later_depth=False
        )
        < 0.25
    )


@pytest.mark.slow
def test_the_reference_surface_meets_the_measured_depth(phantom_frames):
    config = small_model_config()
    config.loss.track = 3.0
    trainer = _trainer(phantom_frames, config)
    for _ in range(50):
        trainer.step()
    reference = phantom_frames[0]
    depth = np.where(reference.excluded, np.nan, reference.depth_m)
    uv = regular_query_grid(160, 128, 8)
    x_ref = depth_to_points(depth, reference.intrinsics)[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    known = np.isfinite(x_ref).all(axis=1)
    hidden = known & (np.arange(len(uv)) % 2 == 0)
    on_instrument = hidden & (np.arange(len(uv)) % 4 == 0)
    filled = trainer.query().with_surface_points(
        uv, np.where(hidden[:, None], np.nan, x_ref), on_instrument
    )
    shown = known & ~hidden
    np.testing.assert_array_equal(filled[shown], x_ref[shown])
    assert np.isnan(filled[on_instrument]).all()
    hidden &= ~on_instrument
    error_mm = np.abs(filled[hidden, 2] - x_ref[hidden, 2]) * 1000
    # measured: every ray meets the surface, median 0.67 mm, p90 1.5 mm (after 2: 0.6 % met)
    assert np.isfinite(error_mm).mean() > 0.95
    assert np.nanmedian(error_mm) < 2.0


def test_checkpoint_restores_identical_outputs_and_training(phantom_frames, tmp_path):
    frames = phantom_frames
    trainer = _trainer(frames, small_model_config())
    for _ in range(3):
        trainer.step()
    trainer.save(tmp_path / 'model.pt', extras={'note': 'kept'})
    restored = Trainer.load(tmp_path / 'model.pt')
    assert restored.extras == {'note': 'kept'} and restored.iteration == 3
    uv = regular_query_grid(160, 128, 16)
    x_ref = depth_to_points(frames[0].depth_m, frames[0].intrinsics)[
        uv[:, 1].astype(int), uv[:, 0].astype(int)
    ]
    field = frames[5].tracks.dense
    np.testing.assert_array_equal(
        trainer.deformation(x_ref, 5 * 66_666_667, field),
        restored.deformation(x_ref, 5 * 66_666_667, field),
    )
    np.testing.assert_array_equal(trainer.render(0, None, 0.1)[0], restored.render(0, None, 0.1)[0])
    assert trainer.step() == restored.step()


def test_endosurf_is_the_same_model_without_tracks(phantom_frames):
    config = endosurf_config(small_model_config())
    assert not config.deformation.use_tracks
    trainer = _trainer(phantom_frames, config)
    losses = trainer.step()
    assert np.isfinite(losses['total'])
    tadf = _trainer(phantom_frames, small_model_config())
    assert sum(p.numel() for p in tadf.model.deformation.parameters()) > sum(
        p.numel() for p in trainer.model.deformation.parameters()
    )


def test_config_yaml_round_trip_and_errors(tmp_path):
    config = small_model_config(seed=7)
    config.to_yaml(tmp_path / 'c.yaml')
    assert TADFConfig.from_yaml(tmp_path / 'c.yaml') == config
    with pytest.raises(ValueError, match='unknown key'):
        TADFConfig.from_dict({'trainer': {'nope': 1}})
    with pytest.raises(ValueError, match='sdf.width must be an integer'):
        TADFConfig.from_dict({'sdf': {'width': 64.7}})
    assert TADFConfig.from_dict({'sdf': {'width': 48.0}}).sdf.width == 48


def test_the_frame_buffer_keeps_the_reference_and_the_newest_frames(phantom_frames):
    frames = phantom_frames
    trainer = _trainer(frames[:1], small_model_config(max_frames=4))
    for index in range(1, 12):
        frame = frames[index]
        trainer.add_frame(index, frame.rgb, frame.depth_m, frame.excluded, frame.displacement)
        assert trainer.frame_count == min(index + 1, 4)
    stamps = {trainer.buffer.stamps[slot] for slot in trainer.buffer.order}
    assert 0 in stamps and 11 in stamps


def test_export_follows_the_contract(tmp_path):
    export = DeformationExport(
        uv=np.zeros((5, 2)),
        x_ref=np.zeros((5, 3)),
        frame_index=np.arange(3),
        stamp_ns=np.arange(3) * 10,
        delta=np.full((3, 5, 3), np.nan),
        method='direct',
        causal=True,
    )
    loaded = DeformationExport.load(export.save(tmp_path / 'deformation.npz'))
    with np.load(tmp_path / 'deformation.npz') as data:
        assert data['uv'].dtype == np.float32 and data['delta'].dtype == np.float32
        assert data['frame_index'].dtype == np.int32 and data['stamp_ns'].dtype == np.int64
        assert str(data['method']) == 'direct' and bool(data['causal'])
    assert loaded.method == 'direct' and loaded.causal and loaded.delta.shape == (3, 5, 3)
    assert loaded.position is None and 'position' not in np.load(tmp_path / 'deformation.npz')
    np.testing.assert_array_equal(loaded.positions, np.full((3, 5, 3), np.nan))
    published = np.arange(45, dtype=np.float32).reshape(3, 5, 3)
    with_position = DeformationExport(**{**vars(export), 'position': published})
    again = DeformationExport.load(with_position.save(tmp_path / 'with_position.npz'))
    assert again.position.dtype == np.float32
    np.testing.assert_array_equal(again.positions, published)  # not x_ref + delta
    with pytest.raises(ValueError, match='position'):
        DeformationExport(**{**vars(export), 'position': np.zeros((3, 4, 3))})
    with pytest.raises(ValueError, match='delta'):
        DeformationExport(
            uv=np.zeros((5, 2)),
            x_ref=np.zeros((5, 3)),
            frame_index=np.arange(3),
            stamp_ns=np.arange(3),
            delta=np.zeros((3, 4, 3)),
            method='tadf',
            causal=False,
        )


def test_metrics_on_hand_made_arrays():
    image = np.random.default_rng(0).random((32, 32, 3))
    assert psnr(image, image) == float('inf')
    assert psnr(np.full((4, 4, 3), 0.5), np.full((4, 4, 3), 0.4)) == pytest.approx(20.0)
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = True
    other = np.full((4, 4, 3), 0.4)
    other[0, 0] = 0.5
    assert psnr(np.full((4, 4, 3), 0.5), other, mask) == float('inf')
    assert ssim(image, image) == pytest.approx(1.0)
    assert (
        ssim(image, np.clip(image + 0.2 * np.random.default_rng(1).normal(size=image.shape), 0, 1))
        < 0.9
    )
    cloud = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0), [0.0]), -1).reshape(-1, 3)
    cloud *= 0.01
    mse, maxse = point_cloud_errors(cloud[:20] + [0, 0, 0.001], cloud)
    assert mse == pytest.approx(1.0) and maxse == pytest.approx(1.0)
    errors = ground_truth_errors(np.array([[0.001, 0, 0], [0.003, 0, 0]]), np.zeros((2, 3)))
    assert errors['rmse_mm'] == pytest.approx(np.sqrt(5)) and errors['max_mm'] == 3.0


def test_lpips_from_a_weights_file(tmp_path):
    import torch

    from tadf_ros.evaluation.lpips import LPIPS

    torch.manual_seed(0)
    model = LPIPS()
    for index in range(5):
        torch.nn.init.uniform_(getattr(model, f'lin{index}').model[1].weight, 0, 1)
    torch.save(model.state_dict(), tmp_path / 'alex.pth')
    loaded = LPIPS.from_file(tmp_path / 'alex.pth')
    rng = np.random.default_rng(0)
    image = rng.random((64, 64, 3))
    assert loaded.distance(image, image) == pytest.approx(0.0, abs=1e-7)
    noisy = np.clip(image + 0.3 * rng.normal(size=image.shape), 0, 1)
    assert loaded.distance(noisy, image) > loaded.distance(0.9 * image + 0.1 * noisy, image) > 0
    mask = np.zeros((64, 64), bool)
    assert loaded.distance(noisy, image, mask) == pytest.approx(0.0, abs=1e-7)
    torch.save({'nope': torch.zeros(1)}, tmp_path / 'bad.pth')
    with pytest.raises(CheckpointError, match='not an LPIPS'):
        LPIPS.from_file(tmp_path / 'bad.pth')


def test_a_failed_training_step_goes_back_to_the_last_good_state(phantom_frames):
    from tadf_ros.errors import TrainingError
    from tadf_ros.model.training_worker import STEP_FAILURES_IN_A_ROW, LastGoodState

    trainer = _trainer(phantom_frames[:3], small_model_config())
    good = LastGoodState(trainer, snapshot_every=5)
    for _ in range(6):
        trainer.step()
        good.stepped()
    with torch.no_grad():  # what a diverging step leaves: weights that are NaN
        for parameter in trainer.model.parameters():
            parameter.fill_(float('nan'))
    with pytest.raises(TrainingError):
        trainer.step()
    assert good.failed()
    assert trainer.iteration == 5  # the state kept at the last multiple of snapshot_every
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())
    assert np.isfinite(trainer.step()['total'])
    good.stepped()
    for _ in range(STEP_FAILURES_IN_A_ROW):
        assert good.failed()
    assert not good.failed()  # one failure too many: the worker gives up


def test_a_checkpoint_that_cannot_be_written_fails_the_caller_and_training_goes_on(
    phantom_frames, tmp_path
):
    import time

    from tadf_ros.model.background import BackgroundTraining
    from tadf_ros.model.training_messages import ReferenceSource, TrainingSchedule

    config, first = small_model_config(), phantom_frames[0]
    errors = []
    training = BackgroundTraining(
        TrainingSchedule(takeover_iterations=2, snapshot_every=5, mesh_every=0, nice=0),
        errors.append,
        in_process=False,
    )
    try:
        source = ReferenceSource(config, first.intrinsics, first.depth_m, 0, first.excluded)
        training.new_reference(source, config, first.intrinsics, np.zeros((1, 3)))
        for index, frame in enumerate(phantom_frames[:3]):
            training.add_frame(
                index * 66_666_667, frame.rgb, frame.depth_m, frame.excluded, frame.displacement
            )
        deadline = time.monotonic() + 60
        while training.query is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert training.query is not None and training.progress.iteration >= 2
        (tmp_path / 'a_file').write_text('')
        with pytest.raises(CheckpointError, match='cannot write'):
            training.save(tmp_path / 'a_file' / 'model.pt', {}, timeout=30)
        saved_at = training.progress.iteration
        while training.progress.iteration < saved_at + 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert training.progress.iteration >= saved_at + 2
        assert np.isfinite(training.progress.loss) and training.progress.frame_count == 3
    finally:
        training.stop()
    assert not errors and training.started.is_set()


def test_the_track_lookup_reads_p_hat_at_the_reference_pixel_of_the_point():
    intrinsics = CameraIntrinsics.pinhole(64, 48, 60.0, 60.0, 31.5, 23.5)
    normalisation = SceneNormalisation(np.zeros(3), 0.1)
    columns = np.arange(64, dtype=np.float32)
    field = np.zeros((1, 48, 64, 2), np.float32)
    field[0, :, :, 0] = 0.2 * columns  # the tissue at column r is at 1.2 r in frame t
    lookup = TrackLookup(torch.as_tensor(field), intrinsics, normalisation)
    reference = np.array([10.0, 20.0, 40.0])
    now = 1.2 * reference
    depth = 0.08
    x_o = (
        np.stack(
            [(now - intrinsics.cx) / intrinsics.fx * depth, np.zeros(3), np.full(3, depth)], -1
        )
        / normalisation.scale
    )
    p_hat = lookup(
        torch.as_tensor(x_o, dtype=torch.float32)[:, None], torch.zeros(3, dtype=torch.long)
    )
    np.testing.assert_allclose(p_hat[:, 0, 0].numpy(), 0.2 * reference, atol=0.02)


def test_a_training_frame_averages_each_small_pixel_and_keeps_no_depth_across_an_edge():
    full = CameraIntrinsics.pinhole(64, 48, 60.0, 60.0, 31.5, 23.5)
    small = scaled_intrinsics(full, 0.25)
    columns = np.arange(64)
    depth = np.tile(np.floor(0.05 * 1000 + columns / 8.0) / 1000, (48, 1)).astype(np.float32)
    depth[:, 40:] = 0.09  # the background from column 40 on
    depth[:, 42:44] = 0.05  # a thin closer strip: the small pixel of columns 40-43 mixes both
    depth[:4, 12:16] = np.nan  # a hole: the small pixel (0, 3) has no depth at all
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, ::2] = 200  # stripes one pixel wide: a picked pixel would see only one of them
    excluded = np.zeros((48, 64), bool)
    excluded[:, :8] = True  # a tool over the first two small columns
    frame = training_frame(rgb, depth, excluded, None, full, small)
    depth_small = frame.depth_m.reshape(12, 16)
    colours = frame.colors.reshape(12, 16, 3)
    tissue = frame.tissue.reshape(12, 16)
    assert not tissue[:, :2].any() and tissue[:, 2:].all()
    np.testing.assert_allclose(colours[:, 2:], 100 / 255, atol=1e-3)
    # the terraces of whole millimetres average out to the mean of each 4-pixel block
    expected = depth[4:, 8:40].reshape(11, 4, 8, 4).mean(axis=(1, 3))
    np.testing.assert_allclose(depth_small[1:, 2:10], expected, atol=1e-6)
    assert np.isnan(depth_small[:, 10]).all()  # 0.09 and 0.05 in one small pixel
    assert np.isnan(depth_small[0, 3]) and np.isfinite(depth_small[0, 4])
    assert np.isnan(depth_small[:, :2]).all()  # under the tool
