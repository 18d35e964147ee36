"""The training worker: one loop (``run_training``) that builds a trainer for each job and steps
it while frames come in, answering commands between steps, in a process of its own or a thread
of the owner's (``background.BackgroundTraining``), by the same code.

A failed step is reported and the trainer goes back to its last good state; more than
STEP_FAILURES_IN_A_ROW failures in a row end the worker with a ``WorkerFailed`` message (the
owner starts a new one)."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import queue
import threading
import time

import torch

from tadf_ros.errors import CheckpointError
from tadf_ros.model.trainer import Trainer
from tadf_ros.model.training_messages import (
    Channels,
    JobReady,
    MeshReady,
    MessageQueue,
    NewJob,
    QueuedFrame,
    SaveDone,
    SaveRequest,
    Snapshot,
    StepDone,
    StepFailed,
    StopRequest,
    TrainingJob,
    TrainingSchedule,
    WorkerFailed,
    WorkerStarted,
)

STEP_FAILURES_IN_A_ROW = 3  # after which the worker gives up and is restarted


def lower_thread_priority(nice: int, idle_policy: bool = False) -> None:
    """Give the calling thread (and the threads and processes it starts) niceness ``nice`` and,
    with ``idle_policy``, the SCHED_IDLE policy (Linux; elsewhere nothing changes)."""
    thread = threading.get_native_id()
    if nice > 0 and hasattr(os, 'setpriority'):
        with contextlib.suppress(OSError):  # not permitted: keep the process priority
            os.setpriority(os.PRIO_PROCESS, thread, nice)
    if idle_policy and hasattr(os, 'SCHED_IDLE'):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(thread, os.SCHED_IDLE, os.sched_param(0))


class LastGoodState:
    """What a failed training step goes back to: the trainer's state, kept after a successful
    step every ``snapshot_every`` iterations (and after the first), and the failures in a row."""

    def __init__(self, trainer: Trainer, snapshot_every: int) -> None:
        self._trainer = trainer
        self._snapshot_every = snapshot_every
        self._state: dict | None = None
        self.failures = 0

    def stepped(self) -> None:
        self.failures = 0
        if self._state is None or self._trainer.iteration % self._snapshot_every == 0:
            self._state = self._trainer.good_state()

    def failed(self) -> bool:
        """After a failed step: go back to the last good state; False (and nothing restored)
        when there is none or the failures in a row exceed STEP_FAILURES_IN_A_ROW."""
        self.failures += 1
        if self._state is None or self.failures > STEP_FAILURES_IN_A_ROW:
            return False
        self._trainer.restore(self._state)
        return True


def _drain(source: MessageQueue) -> list:
    items = []
    with contextlib.suppress(queue.Empty):
        while True:
            items.append(source.get_nowait())
    return items


def _sendable(error: Exception) -> Exception:
    """``error`` if it survives the trip to the owner (pickled by a process's queue), else its
    text."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:  # noqa: BLE001 - any exception type may fail to pickle
        return RuntimeError(f'{type(error).__name__}: {error}')
    return error


def _orphaned() -> bool:
    """Whether the process that started this one is gone (killed: it could not say stop)."""
    parent = multiprocessing.parent_process()
    return parent is not None and not parent.is_alive()


def run_training(
    job: TrainingJob | None, schedule: TrainingSchedule, channels: Channels, idle_policy: bool
) -> None:
    """The worker: waits for a first job (None: none yet), then trains one job after another,
    until told to stop."""
    channels.results.put(WorkerStarted())
    lower_thread_priority(schedule.nice, idle_policy)
    try:
        if schedule.torch_threads > 0:
            torch.set_num_threads(schedule.torch_threads)
        if job is None:
            job = _first_job(channels)
        ahead: list[QueuedFrame] = []  # frames of a reference whose job has not arrived yet
        while job is not None:
            job = JobLoop(job, schedule, channels, ahead).run()
    except Exception as error:  # reported by the owner, which starts a new worker
        channels.results.put(WorkerFailed(f'{type(error).__name__}: {error}'))


def run_training_on_queues(
    job: TrainingJob | None,
    schedule: TrainingSchedule,
    idle_policy: bool,
    frames: MessageQueue,
    commands: MessageQueue,
    results: MessageQueue,
) -> None:
    """run_training in a process of its own (trainer_process.run calls it)."""
    run_training(job, schedule, Channels(frames, commands, results), idle_policy)


def _first_job(channels: Channels) -> TrainingJob | None:
    """Wait for the first reference (None: told to stop first, or orphaned)."""
    while not _orphaned():
        try:
            command = channels.commands.get(timeout=1.0)
        except queue.Empty:
            continue
        if isinstance(command, StopRequest):
            return None
        if isinstance(command, NewJob):
            return command.job
        assert isinstance(command, SaveRequest)
        channels.results.put(SaveDone(command.request, 'there is no reference to save yet'))
    return None


class JobLoop:
    """Steps one job's trainer while frames come in, answering commands between steps."""

    def __init__(
        self,
        job: TrainingJob,
        schedule: TrainingSchedule,
        channels: Channels,
        ahead: list[QueuedFrame],
    ) -> None:
        self._job, self._schedule, self._channels, self._ahead = job, schedule, channels, ahead
        self._generation = job.generation
        self._frames_received = 0
        self._steps = 0
        self._since_snapshot: int | None = None  # None: no snapshot sent yet
        self._window_start, self._window_steps = time.monotonic(), 0

    def run(self) -> TrainingJob | None:
        """Train until a command ends the job; returns the next job (None: stop)."""
        job, results = self._job, self._channels.results
        trainer = job.source.build()
        if job.initial is not None:  # a restart: the last snapshot's weights and iteration
            trainer.model.load_state_dict(
                {name: torch.from_numpy(value) for name, value in job.initial.weights.items()}
            )
            trainer.iteration = job.initial.iteration
        normalisation = trainer.normalisation
        results.put(
            JobReady(
                self._generation,
                normalisation.center,
                normalisation.scale,
                trainer.reference_stamp_ns,
            )
        )
        good = LastGoodState(trainer, self._schedule.snapshot_every)
        while True:
            ended, next_job = self._run_commands(trainer)
            if ended:
                return next_job
            self._take_frames(trainer)
            if not self._may_step(trainer):
                continue
            try:
                losses = trainer.step()
            except Exception as error:  # back to the last good state
                results.put(StepFailed(self._generation, _sendable(error)))
                if not good.failed():
                    raise
                continue
            good.stepped()
            self._after_step(trainer, losses.get('total', float('nan')))

    def _may_step(self, trainer: Trainer) -> bool:
        per_frame = self._schedule.iterations_per_frame
        return trainer.frame_count > 0 and (
            per_frame == 0 or self._steps < per_frame * self._frames_received
        )

    def _take_frames(self, trainer: Trainer) -> None:
        """Add the frames that arrived (waiting a moment for one when there is nothing to do);
        frames of a later reference wait in ``ahead``, older ones go."""
        frames = self._channels.frames
        arrived = _drain(frames)
        if not arrived and not self._may_step(trainer):
            with contextlib.suppress(queue.Empty):
                arrived = [frames.get(timeout=0.2)]
        ahead, generation = self._ahead, self._generation
        ahead.extend(arrived)
        for item in ahead:
            if item.generation == generation:
                trainer.add_training_frame(item.stamp_ns, item.frame)
                self._frames_received += 1
        ahead[:] = [item for item in ahead if item.generation > generation]

    def _run_commands(self, trainer: Trainer) -> tuple[bool, TrainingJob | None]:
        """Saves between steps; (True, the next job or None to stop) when the job ends."""
        if _orphaned():
            return True, None
        results = self._channels.results
        for command in _drain(self._channels.commands):
            if isinstance(command, StopRequest):
                return True, None
            if isinstance(command, NewJob):
                return True, command.job
            assert isinstance(command, SaveRequest)
            try:
                trainer.save(command.path, extras=command.extras)
                results.put(SaveDone(command.request, None))
            except CheckpointError as error:  # names the file; the owner reports it
                results.put(SaveDone(command.request, str(error)))
            except Exception as error:  # the owner reports it
                reason = f'cannot write {command.path}: {type(error).__name__}: {error}'
                results.put(SaveDone(command.request, reason))
        return False, None

    def _after_step(self, trainer: Trainer, loss: float) -> None:
        schedule, results, iteration = self._schedule, self._channels.results, trainer.iteration
        self._steps += 1
        self._window_steps += 1
        elapsed = time.monotonic() - self._window_start
        rate = None
        if elapsed > 2.0:
            rate = self._window_steps / elapsed
            self._window_start, self._window_steps = time.monotonic(), 0
        snapshot = None
        if self._since_snapshot is not None:
            self._since_snapshot += 1
        if iteration >= schedule.takeover_iterations and (
            self._since_snapshot is None or self._since_snapshot >= schedule.snapshot_every
        ):
            weights = trainer.model.state_dict().items()
            snapshot = Snapshot(
                {name: value.detach().cpu().numpy().copy() for name, value in weights}, iteration
            )
            self._since_snapshot = 0
        results.put(
            StepDone(self._generation, iteration, loss, trainer.frame_count, rate, snapshot)
        )
        since = iteration - schedule.takeover_iterations
        if since >= 0 and schedule.mesh_every > 0 and since % schedule.mesh_every == 0:
            vertices, faces = trainer.reference_mesh(
                self._job.reference_points, schedule.mesh_resolution
            )
            if len(faces):
                results.put(MeshReady(self._generation, vertices, faces))
