"""Training beside the stream: one loop (``run_training``), run in a process of its own (the
default: the node's Python work and its interpreter lock do not starve it) or in a thread of
the caller's process, by the same code; readers never wait for it.

The owner (``BackgroundTraining``) talks to the loop through three queues of typed messages:
frames reduced to the training resolution (bounded: when it is full the frame is left out of
training, and counted), commands (a new reference, a save, stop) and results (progress, model
snapshots, meshes, failures). One worker serves the owner's whole life: a new reference is a
command that has it build a new trainer (a new process means a fresh interpreter importing
torch, seconds of CPU the nodes need). Every frame and every result carries the number of the
reference it belongs to (its generation), so nothing of an old reference reaches a new one.

A failed training step is reported and the trainer goes back to its last good state; a worker
that dies, or fails more than STEP_FAILURES_IN_A_ROW steps in a row, is reported and started
again (at most WORKER_RESTARTS times) from the last snapshot's weights, with the frames that
arrive from then on.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Protocol, cast

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics, scaled_intrinsics
from tadf_ros.errors import CheckpointError
from tadf_ros.model import trainer_process
from tadf_ros.model.config import Device, TADFConfig
from tadf_ros.model.frame_buffer import TrainingFrame, training_frame
from tadf_ros.model.model import TADFModel
from tadf_ros.model.query import DeformationQuery
from tadf_ros.model.scene import SceneNormalisation
from tadf_ros.model.trainer import Trainer

FRAME_QUEUE_SIZE = 32
STEP_FAILURES_IN_A_ROW = 3  # after which the worker gives up and is restarted
WORKER_RESTARTS = 3  # after which training stops for good


@dataclass(frozen=True)
class TrainingSchedule:
    iterations_per_frame: int = 0  # 0: train continuously
    # frames offered to training at most at this rate by their stamps (Hz; 0: every frame):
    # reducing a frame costs the live worker 5-8 ms of a 640 x 512 frame
    frame_rate_hz: float = 15.0
    snapshot_every: int = 25
    takeover_iterations: int = 100
    mesh_every: int = 500
    mesh_resolution: int = 64
    nice: int = 10  # scheduling niceness of the training worker (Linux), so inputs go first
    # Linux SCHED_IDLE for a trainer process: it runs only on CPU time nothing else wants (a
    # thread keeps its policy: holding the interpreter lock at idle priority stalls the others)
    idle_policy: bool = True
    # torch CPU threads (0: torch's default); torch has one pool per process, so this is the
    # process's setting, made by the component that does its heavy work
    torch_threads: int = 1


@dataclass(frozen=True)
class TrainingProgress:
    iteration: int
    loss: float
    frame_count: int
    max_frames: int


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


# what a trainer is built from ---------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceSource:
    """A new trainer normalised on a reference frame."""

    config: TADFConfig
    intrinsics: CameraIntrinsics
    depth_m: np.ndarray
    stamp_ns: int
    excluded: np.ndarray

    def build(self) -> Trainer:
        return Trainer.for_reference(
            self.config, self.intrinsics, self.depth_m, self.stamp_ns, self.excluded
        )


@dataclass(frozen=True)
class CheckpointSource:
    """A trainer resumed from a checkpoint file."""

    path: Path
    device: Device

    def build(self) -> Trainer:
        return Trainer.load(self.path, device=self.device)


@dataclass(frozen=True)
class Snapshot:
    """Model weights (numpy: torch would share tensors between processes through file
    descriptors the owner cannot always reach) and the iteration they are from."""

    weights: dict[str, np.ndarray]
    iteration: int


@dataclass(frozen=True)
class TrainingJob:
    """What the worker trains: one reference (its generation), the points its meshes are cut
    around, and, after a restart, the last snapshot."""

    generation: int
    source: ReferenceSource | CheckpointSource
    reference_points: np.ndarray
    initial: Snapshot | None = None


# owner -> worker -----------------------------------------------------------------------------
@dataclass(frozen=True)
class QueuedFrame:
    generation: int
    stamp_ns: int
    frame: TrainingFrame


@dataclass(frozen=True)
class NewJob:
    job: TrainingJob


@dataclass(frozen=True)
class SaveRequest:
    request: int
    path: Path
    extras: dict


@dataclass(frozen=True)
class StopRequest:
    pass


Command = NewJob | SaveRequest | StopRequest


# worker -> owner -----------------------------------------------------------------------------
@dataclass(frozen=True)
class WorkerStarted:
    """The worker runs (a process: its interpreter is up, torch imported)."""


@dataclass(frozen=True)
class JobReady:
    generation: int
    center: np.ndarray
    scale: float
    reference_stamp_ns: int


@dataclass(frozen=True)
class StepDone:
    generation: int
    iteration: int
    loss: float
    frame_count: int
    iterations_per_second: float | None  # at the end of a rate window
    snapshot: Snapshot | None


@dataclass(frozen=True)
class MeshReady:
    generation: int
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class StepFailed:
    """A step failed; the trainer went back to its last good state."""

    generation: int
    error: Exception


@dataclass(frozen=True)
class SaveDone:
    request: int
    error: str | None


@dataclass(frozen=True)
class WorkerFailed:
    reason: str


Result = WorkerStarted | JobReady | StepDone | MeshReady | StepFailed | SaveDone | WorkerFailed


class MessageQueue(Protocol):
    def put(self, item: object) -> None: ...

    def put_nowait(self, item: object) -> None: ...

    def get(self, block: bool = True, timeout: float | None = None) -> object: ...

    def get_nowait(self) -> object: ...


class Worker(Protocol):
    """What the owner calls of its worker (a multiprocessing.Process has it all)."""

    @property
    def exitcode(self) -> int | None: ...

    def start(self) -> None: ...

    def is_alive(self) -> bool: ...

    def join(self, timeout: float | None = None) -> None: ...

    def kill(self) -> None: ...


@dataclass(frozen=True)
class Channels:
    frames: MessageQueue
    commands: MessageQueue
    results: MessageQueue


# the worker -----------------------------------------------------------------------------------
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


# the owner ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Reference:
    """What the owner keeps of the reference being trained."""

    source: ReferenceSource | CheckpointSource
    config: TADFConfig
    intrinsics: CameraIntrinsics  # of the full-resolution frames
    small: CameraIntrinsics  # of the training resolution
    points_m: np.ndarray  # the points meshes are cut around


class _ThreadWorker:
    """run_training in a thread, as a Worker (a thread cannot be killed: it is a daemon, and
    ends with its process)."""

    exitcode = None

    def __init__(self, args: tuple) -> None:
        self._thread = threading.Thread(
            target=run_training, args=args, daemon=True, name='tadf-trainer'
        )

    def start(self) -> None:
        self._thread.start()

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def kill(self) -> None:
        pass


class BackgroundTraining:
    """The owner's side: frames in, the latest snapshot (``query``), mesh and progress out.

    ``in_process``: the worker is a child process (spawned) instead of a thread."""

    def __init__(
        self,
        schedule: TrainingSchedule,
        on_error: Callable[[Exception], None],
        in_process: bool = True,
    ) -> None:
        """Start the worker (it waits for ``new_reference``): a process's start is over by the
        time the first frame arrives."""
        self.schedule = schedule
        self._on_error = on_error
        self._in_process = in_process
        self._context = multiprocessing.get_context('spawn')
        if in_process:
            self._context.set_executable(trainer_process.interpreter_ignoring_sigint())
        self.frames_left_out = 0
        self._saves: dict[int, tuple[threading.Event, list[str | None], Path]] = {}
        self._next_request = 0
        self._worker_restarts = 0
        self.restarts = 0  # from the last good state, after a failed step
        self._running = True
        self._lock = threading.Lock()  # the reference's state against the reader's updates
        self._generation = -1
        self._reference: _Reference | None = None
        self._clear_reference_state(max_frames=0)
        self._new_worker(None)
        # the worker starts in the reader thread: a process takes until its interpreter is up,
        # and the caller (a node's worker) must not wait for that
        self.started = threading.Event()  # set once a worker runs
        self._reader = threading.Thread(target=self._read, daemon=True, name='tadf-training')
        self._reader.start()

    def _clear_reference_state(self, max_frames: int) -> None:
        """What the reader learns about a reference, before it has learnt anything."""
        self.query: DeformationQuery | None = None
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.iterations_per_second = 0.0
        self.progress = TrainingProgress(0, float('nan'), 0, max_frames)
        self._ready: JobReady | None = None
        self._last_snapshot: Snapshot | None = None

    def _job(self) -> TrainingJob | None:
        reference = self._reference
        if reference is None:
            return None
        return TrainingJob(
            self._generation, reference.source, reference.points_m, self._last_snapshot
        )

    def _new_worker(self, job: TrainingJob | None) -> None:
        self._worker: Worker
        if self._in_process:
            context = self._context
            frames, commands = context.Queue(FRAME_QUEUE_SIZE), context.Queue()
            for unread in (frames, commands):
                # what a stopped or dead worker never read must not hold this process at exit
                unread.cancel_join_thread()
            channels = Channels(frames, commands, context.Queue())
            # the work goes pickled: the process unpickles it once SIGINT is ignored
            work = ForkingPickler.dumps(
                partial(run_training_on_queues, job, self.schedule, self.schedule.idle_policy)
            )
            self._worker = context.Process(
                target=trainer_process.run,
                name='tadf-trainer',
                daemon=True,
                args=(bytes(work), channels.frames, channels.commands, channels.results),
            )
        else:
            channels = Channels(queue.Queue(FRAME_QUEUE_SIZE), queue.Queue(), queue.Queue())
            self._worker = _ThreadWorker((job, self.schedule, channels, False))
        self._channels = channels

    @property
    def running(self) -> bool:
        """False once the worker failed more often than it may be restarted."""
        return self._running

    def new_reference(
        self,
        source: ReferenceSource | CheckpointSource,
        config: TADFConfig,
        intrinsics: CameraIntrinsics,
        reference_points_m: np.ndarray,
    ) -> None:
        """Train a new reference from now on, in the same worker; never waits."""
        small = scaled_intrinsics(intrinsics, config.trainer.train_scale)
        with self._lock:
            self._generation += 1
            self._reference = _Reference(source, config, intrinsics, small, reference_points_m)
            self._clear_reference_state(config.trainer.max_frames)
            job = TrainingJob(self._generation, source, reference_points_m)
        self._channels.commands.put(NewJob(job))

    def add_frame(
        self,
        stamp_ns: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        excluded: np.ndarray,
        displacement_px: np.ndarray | None,
    ) -> None:
        """Queue a frame for training (reduced here); never waits."""
        reference = self._reference
        if reference is None:
            raise RuntimeError('add_frame before new_reference')
        frame = training_frame(
            rgb, depth_m, excluded, displacement_px, reference.intrinsics, reference.small
        )
        try:
            self._channels.frames.put_nowait(QueuedFrame(self._generation, int(stamp_ns), frame))
        except queue.Full:
            self.frames_left_out += 1

    def save(self, path: Path, extras: dict, timeout: float) -> None:
        """Have the worker write a checkpoint between two steps; raises CheckpointError on
        failure."""
        done, answer = threading.Event(), list[str | None]()
        with self._lock:
            request, self._next_request = self._next_request, self._next_request + 1
            self._saves[request] = (done, answer, Path(path))
        self._channels.commands.put(SaveRequest(request, Path(path), extras))
        if not done.wait(timeout):
            raise CheckpointError(f'the trainer did not save {path} within {timeout:g} s')
        if answer[0] is not None:
            raise CheckpointError(answer[0])

    def stop(self) -> None:
        self._running = False
        self._reader.join(timeout=30)
        with contextlib.suppress(Exception):
            self._channels.commands.put(StopRequest())
        if self._worker.is_alive():
            self._worker.join(timeout=10)
            if self._worker.is_alive():
                self._worker.kill()
                self._worker.join()

    # the reader thread ------------------------------------------------------------------------
    def _read(self) -> None:
        # this thread keeps the owner's priority: a thread of lower priority that holds the
        # interpreter lock while the CPU is busy would stall the owner's threads
        self._worker.start()
        while self._running:
            try:
                message = cast(Result, self._channels.results.get(timeout=0.5))
            except queue.Empty:
                if self._running and not self._worker.is_alive():
                    self._worker_died(f'the trainer exited with code {self._worker.exitcode}')
                continue
            except Exception as error:  # an unreadable message: reported, the next one read
                self._on_error(error)
                continue
            try:
                self._handle(message)
            except Exception as error:  # a bad message must not end the reader
                self._on_error(error)

    def _handle(self, message: Result) -> None:
        if isinstance(message, WorkerStarted):
            self.started.set()
        elif isinstance(message, SaveDone):
            done, answer, _ = self._saves.pop(message.request)
            answer.append(message.error)
            done.set()
        elif isinstance(message, WorkerFailed):
            self._worker.join(timeout=10)
            self._worker_died(message.reason)
        elif message.generation != self._generation:
            return  # about a reference that is gone
        elif isinstance(message, JobReady):
            self._update(message.generation, _ready=message)
        elif isinstance(message, StepDone):
            self._progress(message)
        elif isinstance(message, MeshReady):
            self._update(message.generation, mesh=(message.vertices, message.faces))
        elif isinstance(message, StepFailed):
            self._update(message.generation, query=None)  # the live estimate until a snapshot
            self.restarts += 1
            self._on_error(message.error)

    def _update(self, generation: int, **values: object) -> None:
        """Set attributes of the reference ``generation`` unless a new one began meanwhile."""
        with self._lock:
            if generation == self._generation:
                for name, value in values.items():
                    setattr(self, name, value)

    def _progress(self, step: StepDone) -> None:
        reference = self._reference
        if reference is None:
            return
        max_frames = reference.config.trainer.max_frames
        values: dict[str, object] = {
            'progress': TrainingProgress(step.iteration, step.loss, step.frame_count, max_frames)
        }
        if step.iterations_per_second is not None:
            values['iterations_per_second'] = step.iterations_per_second
        if step.snapshot is not None and self._ready is not None:
            values['_last_snapshot'] = step.snapshot
            values['query'] = self._snapshot_query(step.snapshot, self._ready, reference)
        self._update(step.generation, **values)

    def _snapshot_query(
        self, snapshot: Snapshot, ready: JobReady, reference: _Reference
    ) -> DeformationQuery:
        config = reference.config
        model = TADFModel(config)
        model.load_state_dict({k: torch.from_numpy(v) for k, v in snapshot.weights.items()})
        model.eval()
        for parameter in model.parameters():
            parameter.requires_grad_(False)
        trainer = config.trainer
        return DeformationQuery(
            model,
            SceneNormalisation(np.asarray(ready.center), ready.scale),
            reference.intrinsics,
            ready.reference_stamp_ns,
            trainer.time_scale_s,
            trainer.noise_fraction,
            trainer.seed,
            torch.device('cpu'),
        )

    def _worker_died(self, reason: str) -> None:
        for done, answer, path in list(self._saves.values()):
            answer.append(f'cannot write {path}: {reason}')
            done.set()
        self._saves.clear()
        self._on_error(RuntimeError(reason))
        if self._worker_restarts >= WORKER_RESTARTS or not self._running:
            self._running = False
            return
        self._worker_restarts += 1
        with self._lock:
            self._new_worker(self._job())
        self._worker.start()
