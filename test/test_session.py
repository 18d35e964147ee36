"""The deformation node's work without ROS: reference, takeover gate, checkpoints."""

import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from session_helpers import phantom_input_frames, small_model_config

from tadf_ros.errors import CheckpointError, InputError, TrainingError
from tadf_ros.model.training_messages import TrainingSchedule
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.pipeline.session_config import SessionConfig


@pytest.fixture(scope='module')
def frames(small_phantom):
    return phantom_input_frames(small_phantom)


def _session(
    agreement_m: float, mesh_every: int = 0, **changes
) -> tuple[DeformationSession, list[Exception]]:
    errors: list[Exception] = []
    changes.setdefault('training_process', False)
    changes.setdefault('takeover_image_agreement_px', 0.0)  # its own tests below
    changes.setdefault('model', small_model_config())
    config = SessionConfig(
        points_stride_px=16,
        mesh_stride_px=8,
        schedule=TrainingSchedule(
            takeover_iterations=2,
            snapshot_every=1,
            mesh_every=mesh_every,
            mesh_resolution=32,
            nice=0,
        ),
        takeover_agreement_m=agreement_m,
        **changes,
    )
    return DeformationSession(config, errors.append), errors


def _feed_until_model_ready(session, frames, timeout_s=120.0):
    estimates = [session.step(frames[0])]
    for frame in frames[1:4]:
        estimates.append(session.step(frame))
    deadline = time.monotonic() + timeout_s
    while session.model.background.query is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert session.model.background.query is not None, 'the model produced no snapshot'
    return estimates


def test_the_gate_keeps_direct_while_the_model_disagrees(frames):
    session, errors = _session(agreement_m=0.0)
    try:
        estimates = _feed_until_model_ready(session, frames)
        later = [session.step(frame) for frame in frames[4:8]]
    finally:
        session.stop_training()
    assert not errors
    assert estimates[0].new_reference and not any(e.new_reference for e in estimates[1:])
    assert {e.source for e in estimates + later} == {'fit'}
    difference = session.statistics().model_direct_difference_m
    assert np.isfinite(difference) and difference > 0.0


def test_the_gate_hands_over_once_the_model_agrees_and_keeps_it(frames):
    session, errors = _session(agreement_m=1.0)
    try:
        _feed_until_model_ready(session, frames)
        later = [session.step(frame) for frame in frames[4:8]]
    finally:
        session.stop_training()
    assert not errors
    assert [e.source for e in later] == ['model'] * 4
    assert all(np.isfinite(e.delta).all(axis=1).mean() > 0.5 for e in later)


def test_the_gate_hands_back_to_direct_when_the_model_stops_agreeing(frames):
    session, errors = _session(agreement_m=1.0)
    try:
        _feed_until_model_ready(session, frames)
        trusted = session.step(frames[4])
        session.config = replace(session.config, takeover_agreement_m=1e-9)
        handed_back = session.step(frames[5])
    finally:
        session.stop_training()
    assert not errors
    assert trusted.source == 'model' and handed_back.source == 'fit'
    np.testing.assert_array_equal(handed_back.x_ref, session.reference.fitter.canonical)


def test_the_model_surface_replaces_the_depth_mesh_only_once_the_model_is_trusted(frames):
    for agreement_m, source in ((0.0, 'depth'), (1.0, 'sdf')):
        session, errors = _session(agreement_m=agreement_m, mesh_every=1)
        try:
            _feed_until_model_ready(session, frames)
            deadline = time.monotonic() + 60
            while session.model.background.mesh is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert session.model.background.mesh is not None
            later = [session.step(frame) for frame in frames[4:6]]
        finally:
            session.stop_training()
        assert not errors
        assert {e.source for e in later} == {'model' if agreement_m else 'fit'}
        assert session.statistics().mesh_source == source


def test_the_image_gate_waits_for_a_full_window_of_frames_on_the_tracks(frames):
    sources = {}
    for window in (3, 100):
        session, errors = _session(
            agreement_m=1.0, takeover_image_agreement_px=1000.0, takeover_window_frames=window
        )
        try:
            _feed_until_model_ready(session, frames)
            sources[window] = [session.step(frame).source for frame in frames[4:12]]
        finally:
            session.stop_training()
        assert not errors
        assert 0 < session.statistics().model_track_difference_px < 1000
    first_model = sources[3].index('model')
    assert first_model <= 2 and set(sources[3][first_model:]) == {'model'}
    assert set(sources[100]) == {'fit'}


def test_the_image_gate_hands_back_while_the_model_leaves_the_tracks(frames):
    session, errors = _session(
        agreement_m=1.0, takeover_image_agreement_px=1000.0, takeover_window_frames=2
    )
    try:
        _feed_until_model_ready(session, frames)
        trusted = [session.step(frame).source for frame in frames[4:6]][-1]
        off_track_px = session.statistics().model_track_difference_px
        # a limit that the model's distance from the tracks exceeds many times
        session.config = replace(session.config, takeover_image_agreement_px=off_track_px / 10)
        kept_off = [session.step(frame).source for frame in frames[6:10]]
    finally:
        session.stop_training()
    assert not errors
    assert trusted == 'model' and kept_off == ['fit'] * 4


@pytest.mark.slow
def test_the_trusted_model_estimates_points_without_depth_beside_direct(frames):
    hole = np.zeros(frames[0].shape, bool)
    hole[:, : frames[0].shape[1] // 4] = True
    instrument = np.zeros_like(hole)  # no depth there either: a tool in a stereo hole
    instrument[: frames[0].shape[0] // 4, : frames[0].shape[1] // 8] = True
    holed = [
        replace(
            f,
            depth_m=np.where(hole, np.nan, f.depth_m).astype(np.float32),
            excluded=f.excluded | instrument,
        )
        for f in frames
    ]
    for fill in (True, False):
        session, errors = _session(agreement_m=1.0, fill_without_depth=fill, estimator='direct')
        try:
            first = _feed_until_model_ready(session, holed)[0]
            deadline = time.monotonic() + 120
            while session.model.background.progress.iteration < 30 and time.monotonic() < deadline:
                time.sleep(0.1)  # past the initial sphere of the SDF
            later = session.step(holed[4])
        finally:
            session.stop_training()
        assert not errors and later.source == 'model'
        on_instrument = session.reference.excluded_points
        assert on_instrument.any() and not np.isfinite(later.delta[on_instrument]).any()
        without_depth = ~np.isfinite(session.reference.x_ref).all(axis=1) & ~on_instrument
        assert without_depth.mean() > 0.15
        assert not np.isfinite(first.delta[without_depth]).any()
        filled = np.isfinite(later.x_ref[without_depth]).all(axis=1)
        if not fill:
            assert not filled.any()
            continue
        assert filled.mean() > 0.8
        assert np.isfinite(later.delta[without_depth][filled]).all()
        depth = session.reference.depth_m
        z = later.x_ref[without_depth][filled][:, 2]
        assert (z >= 0.6 * np.nanmin(depth)).all() and (z <= 1.4 * np.nanmax(depth)).all()


def test_the_fit_takes_the_model_surface_only_where_it_agrees_with_the_measured_depth(frames):
    hole = np.zeros(frames[0].shape, bool)
    hole[:, : frames[0].shape[1] // 4] = True
    holed = [
        replace(f, depth_m=np.where(hole, np.nan, f.depth_m).astype(np.float32)) for f in frames
    ]
    # agreeing, not agreeing, and agreeing with model.fill_without_depth off
    for agreement_m, fill in ((1.0, True), (0.0, True), (1.0, False)):
        session, errors = _session(agreement_m=agreement_m, fill_without_depth=fill)
        try:
            _feed_until_model_ready(session, holed)
            deadline = time.monotonic() + 120
            while session.model.background.progress.iteration < 30 and time.monotonic() < deadline:
                time.sleep(0.1)  # past the initial sphere of the SDF
            grid_fill = session.reference.fitter.x_ref.copy()
            later = session.step(holed[4])
        finally:
            session.stop_training()
        assert not errors and later.source in ('fit', 'model')
        without_depth = ~np.isfinite(session.reference.x_ref).all(axis=1)
        assert without_depth.mean() > 0.15
        moved = np.abs(session.reference.fitter.x_ref - grid_fill)[without_depth].max()
        if agreement_m and fill:  # the surface agrees: its points replace the grid's fill
            assert later.model_parts[0] == 'surface' and moved > 0
            assert session.statistics().model_surface_since_ns == later.stamp_ns
        else:
            assert 'surface' not in later.model_parts and moved == 0
            assert session.statistics().model_surface_since_ns is None


@pytest.mark.slow
def test_a_training_process_hands_over_saves_and_survives_a_crash(frames, tmp_path):
    session, errors = _session(agreement_m=1.0, training_process=True)
    try:
        _feed_until_model_ready(session, frames)
        later = [session.step(frame) for frame in frames[4:6]]
        path = session.save_checkpoint(tmp_path / 'process.pt')
        crashed = session.model.background._worker
        crashed.kill()
        crashed.join()
        deadline = time.monotonic() + 60
        while (
            session.model.background._worker is crashed or not errors
        ) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert errors and 'exited' in str(errors[0])
        restarted = session.model.background._worker
        for frame in frames[6:9]:
            session.step(frame)
        iteration = session.statistics().model_iterations
        while session.statistics().model_iterations <= iteration and time.monotonic() < deadline:
            time.sleep(0.1)
        assert restarted.is_alive() and session.statistics().model_iterations > iteration
        assert session.step(frames[9]).source == 'model'
    finally:
        session.stop_training()
    assert [e.source for e in later] == ['model'] * 2
    resumed, _ = _session(agreement_m=1.0, training_process=True)
    try:
        assert resumed.resume(path) >= 2
        np.testing.assert_array_equal(resumed.reference.x_ref, session.reference.x_ref)
        assert resumed.step(frames[10]).source == 'model'
    finally:
        resumed.stop_training()


@pytest.mark.slow
def test_one_training_process_trains_one_reference_after_another(frames):
    session, errors = _session(agreement_m=1.0, training_process=True)
    try:
        _feed_until_model_ready(session, frames)
        process = session.model.background._worker
        assert session.step(frames[5], new_reference=True).source == 'fit'
        assert session.model.background.query is None  # nothing of the old reference is used
        for frame in frames[6:9]:
            session.step(frame)
        deadline = time.monotonic() + 120
        while session.model.background.query is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert session.model.background.query.reference_stamp_ns == frames[5].stamp_ns
        assert session.model.background._worker is process and process.is_alive()
        assert session.step(frames[9]).source == 'model'
        if hasattr(os, 'SCHED_IDLE'):  # Linux: the trainer runs on CPU time nothing else wants
            assert os.sched_getscheduler(process.pid) == os.SCHED_IDLE
    finally:
        session.stop_training()
    assert not errors


NODE_WITH_A_TRAINER = """
import time
from tadf_ros.model.training_messages import TrainingSchedule
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.pipeline.session_config import SessionConfig
if __name__ == '__main__':
    session = DeformationSession(SessionConfig(schedule=TrainingSchedule(nice=0)), print)
    while session.model.background._worker.pid is None:
        time.sleep(0.05)
    print(session.model.background._worker.pid, flush=True)
    time.sleep(600)
"""


def _gone(pid: int) -> bool:
    status = Path(f'/proc/{pid}/status')
    return not status.exists() or '\tZ' in status.read_text().split('State:')[1][:4]


@pytest.mark.slow
@pytest.mark.skipif(not Path('/proc').is_dir(), reason='reads /proc')
def test_the_trainer_process_ends_when_its_node_is_killed():
    node = subprocess.Popen(
        [sys.executable, '-c', NODE_WITH_A_TRAINER], stdout=subprocess.PIPE, text=True
    )
    try:
        trainer = int(node.stdout.readline())
        assert not _gone(trainer)
    finally:
        node.kill()
        node.wait()
    deadline = time.monotonic() + 60
    while not _gone(trainer) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _gone(trainer), 'the trainer process outlived its killed node'


@pytest.mark.slow
def test_failed_steps_in_a_training_process_are_reported_and_go_back_to_a_good_state(frames):
    # a learning rate that makes the second step's loss NaN, every time
    session, errors = _session(
        agreement_m=1.0, training_process=True, model=small_model_config(learning_rate=1e8)
    )
    try:
        for frame in frames[:4]:
            session.step(frame)
        deadline = time.monotonic() + 90
        while session.model.background.restarts < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert session.model.background.restarts >= 2
        assert isinstance(errors[0], TrainingError), errors  # the child's error, as raised
        assert session.step(frames[4]).source == 'fit'
    finally:
        session.stop_training()


def test_direct_only_follows_the_phantom_and_a_reset_starts_a_new_reference(frames):
    session, _ = _session(agreement_m=1.0, model_enabled=False, estimator='direct')
    estimates = [session.step(frame) for frame in frames]
    assert session.model.background is None and {e.source for e in estimates} == {'direct'}
    np.testing.assert_allclose(np.nan_to_num(estimates[0].delta), 0.0, atol=1e-9)
    assert max(e.max_displacement_m for e in estimates) > 0.001
    restarted = session.step(frames[5], new_reference=True)
    assert restarted.new_reference and session.reference.stamp_ns == frames[5].stamp_ns
    smaller = replace(frames[6], rgb=frames[6].rgb[:64, :64])
    with pytest.raises(InputError) as raised:
        session.step(smaller)
    assert raised.value.cause == 'size_mismatch'


def test_a_saved_session_resumes_with_its_reference(frames, tmp_path):
    session, _ = _session(agreement_m=1.0)
    try:
        _feed_until_model_ready(session, frames)
        iteration = session.model.background.progress.iteration  # the checkpoint's is no lower
        path = session.save_checkpoint(tmp_path / 'session.pt')
    finally:
        session.stop_training()
    resumed, errors = _session(agreement_m=1.0)
    try:
        resumed_at = resumed.resume(path)
        assert resumed_at >= iteration
        # what the diagnostics say before the trainer's first step: the checkpoint's iteration
        assert resumed.statistics().model_iterations == resumed_at
        assert resumed.reference.stamp_ns == session.reference.stamp_ns
        np.testing.assert_array_equal(resumed.reference.x_ref, session.reference.x_ref)
        # and the canonical positions as the fit had fused them
        fitter, again = session.reference.fitter, resumed.reference.fitter
        assert fitter.fused_frames.max() > 1
        np.testing.assert_array_equal(again.x_ref, fitter.x_ref)
        np.testing.assert_array_equal(again.fused_frames, fitter.fused_frames)
        estimate = resumed.step(frames[6])
        assert not estimate.new_reference and estimate.source == 'model'
    finally:
        resumed.stop_training()
    assert not errors


class _Payload:
    def __reduce__(self):
        return (print, ('this must never run',))


def test_checkpoints_that_are_corrupt_or_carry_code_are_refused(tmp_path):
    session, _ = _session(agreement_m=1.0)
    garbage = tmp_path / 'garbage.pt'
    garbage.write_bytes(b'not a checkpoint at all')
    with pytest.raises(CheckpointError, match='garbage.pt'):
        session.resume(garbage)
    pickled = tmp_path / 'code.pt'
    torch.save({'format': 'tadf_ros.trainer/1', 'payload': _Payload()}, pickled)
    with pytest.raises(CheckpointError, match='code.pt'):
        session.resume(pickled)
    with pytest.raises(CheckpointError, match='does not exist'):
        session.resume(tmp_path / 'missing.pt')
