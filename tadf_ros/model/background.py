"""Training in a background thread while frames stream in; readers never wait for it.

The trainer itself is built in that thread (building one takes about a second on a CPU);
frames that arrive before it exists are kept and added first.

The thread publishes a frozen copy of the model (a DeformationQuery) every few iterations and
a marching-cubes mesh of the reference surface every ``mesh_every`` iterations after
``takeover_iterations``; readers pick up the latest of each without locking the trainer.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tadf_ros.errors import CheckpointError
from tadf_ros.model.query import DeformationQuery
from tadf_ros.model.trainer import Trainer


@dataclass(frozen=True)
class TrainingProgress:
    iteration: int
    loss: float
    frame_count: int
    max_frames: int


@dataclass(frozen=True)
class BackgroundSchedule:
    iterations_per_frame: int = 0  # 0: train continuously
    snapshot_every: int = 25
    takeover_iterations: int = 300
    mesh_every: int = 500
    mesh_resolution: int = 64
    nice: int = 10  # scheduling niceness of the training thread (Linux), so inputs go first
    # Linux SCHED_IDLE for the trainer process: it runs only on CPU time nothing else wants
    idle_policy: bool = True
    # torch CPU threads (0: torch's default); torch has one pool per process, so this is the
    # process's setting, made by the component that does its heavy work
    torch_threads: int = 0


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


# failed steps in a row after which training stops for good
MAX_RESTARTS = 3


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
        when there is none or the failures in a row exceed MAX_RESTARTS."""
        self.failures += 1
        if self._state is None or self.failures > MAX_RESTARTS:
            return False
        self._trainer.restore(self._state)
        return True


class BackgroundTrainer:
    def __init__(
        self,
        make_trainer: Callable[[], Trainer],
        schedule: BackgroundSchedule,
        reference_points_m: np.ndarray,
        on_error: Callable[[Exception], None],
    ) -> None:
        self._make_trainer = make_trainer
        self.trainer: Trainer | None = None
        self._early_frames: list[tuple] = []
        self.schedule = schedule
        self._reference_points = reference_points_m
        self._on_error = on_error
        self._wake = threading.Condition()
        self._running = True
        self._frames_added = 0
        self._between_steps: list[tuple[Callable[[], None], threading.Event, list]] = []
        self.query: DeformationQuery | None = None
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.iterations_per_second = 0.0
        self.restarts = 0  # from the last good state, after a failed step
        self._thread = threading.Thread(target=self._run, daemon=True, name='tadf-training')
        self._thread.start()

    def add_frame(self, *frame: object) -> None:
        """Trainer.add_frame arguments; never waits for a training step."""
        with self._wake:
            if self.trainer is None:
                self._early_frames.append(frame)
            else:
                self.trainer.add_frame(*frame)
            self._frames_added += 1
            self._wake.notify()

    @property
    def progress(self) -> TrainingProgress:
        trainer = self.trainer
        if trainer is None:
            return TrainingProgress(0, float('nan'), 0, 0)
        return TrainingProgress(
            trainer.iteration,
            trainer.last_losses.get('total', float('nan')),
            trainer.frame_count,
            trainer.config.trainer.max_frames,
        )

    def save(self, path: Path, extras: dict, timeout: float) -> None:
        """Write a checkpoint between two steps (waiting, within ``timeout``, for a trainer
        still being built); raises CheckpointError on failure."""
        deadline = time.monotonic() + timeout
        while self.trainer is None and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        if self.trainer is None:
            raise CheckpointError(f'the trainer was not built within {timeout:g} s')
        trainer = self.trainer
        if not self.run_between_steps(lambda: trainer.save(path, extras=extras), timeout):
            raise CheckpointError(f'the trainer did not pause to save within {timeout:g} s')

    def run_between_steps(self, task: Callable[[], None], timeout: float) -> bool:
        """Run ``task`` in the training thread between two steps; False on timeout. What the
        task raises is raised here, in the caller's thread (training goes on)."""
        done, raised = threading.Event(), []
        with self._wake:
            self._between_steps.append((task, done, raised))
            self._wake.notify()
        if not done.wait(timeout):
            return False
        if raised:
            raise raised[0]
        return True

    def _run_pending_tasks(self) -> None:
        with self._wake:
            tasks, self._between_steps = self._between_steps, []
        for task, done, raised in tasks:
            try:
                task()
            except Exception as error:  # the caller's to handle
                raised.append(error)
            finally:
                done.set()

    def _may_step(self) -> bool:
        per_frame = self.schedule.iterations_per_frame
        return (
            self.trainer is not None
            and self.trainer.frame_count > 0
            and (per_frame == 0 or self.trainer.iteration < per_frame * self._frames_added)
        )

    def _build_trainer(self) -> bool:
        try:
            trainer = self._make_trainer()
        except Exception as error:  # reported by the owner; no training
            self._on_error(error)
            return False
        with self._wake:
            for frame in self._early_frames:
                trainer.add_frame(*frame)
            self._early_frames.clear()
            self.trainer = trainer
        return True

    def _run(self) -> None:
        lower_thread_priority(self.schedule.nice)
        if self.schedule.torch_threads > 0:
            torch.set_num_threads(self.schedule.torch_threads)
        if self.trainer is None and not self._build_trainer():
            return
        window_start, window_iterations = time.monotonic(), 0
        good = LastGoodState(self.trainer, self.schedule.snapshot_every)
        while True:
            with self._wake:
                while self._running and not self._may_step() and not self._between_steps:
                    self._wake.wait(0.5)
                if not self._running:
                    return
            self._run_pending_tasks()
            if not self._may_step():
                continue
            try:
                self.trainer.step()
                window_iterations += 1
                self._after_step()
            except Exception as error:  # reported by the owner; restarted from a good state
                self._on_error(error)
                if not good.failed():
                    return
                self.query = None  # the direct estimate until the next snapshot
                self.restarts += 1
                continue
            good.stepped()
            elapsed = time.monotonic() - window_start
            if elapsed > 2.0:
                self.iterations_per_second = window_iterations / elapsed
                window_start, window_iterations = time.monotonic(), 0

    def _after_step(self) -> None:
        schedule, iteration = self.schedule, self.trainer.iteration
        if iteration < schedule.takeover_iterations:
            return
        if iteration % schedule.snapshot_every == 0 or self.query is None:
            self.query = self.trainer.query().frozen_copy()
        since = iteration - schedule.takeover_iterations
        if schedule.mesh_every > 0 and since % schedule.mesh_every == 0:
            vertices, faces = self.trainer.reference_mesh(
                self._reference_points, schedule.mesh_resolution
            )
            if len(faces):
                self.mesh = (vertices, faces)

    def stop(self) -> None:
        with self._wake:
            self._running = False
            self._wake.notify_all()
        self._thread.join()
        self._run_pending_tasks()
