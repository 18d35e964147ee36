"""Training beside the stream, the owner's side: the loop (``training_worker.run_training``)
runs in a process of its own (the default: the node's Python work and its interpreter lock do
not starve it) or in a thread of the caller's process; readers never wait for it.

The owner talks to the loop through three queues of typed messages (``training_messages``):
frames reduced to the training resolution (bounded: when it is full the frame is left out of
training, and counted), commands and results. One worker serves the owner's whole life (a new
process means seconds of CPU importing torch, which the nodes need); every frame and result
carries its reference's number (its generation), so nothing of an old reference reaches a new
one. A worker that dies or gives up is reported and started again (at most WORKER_RESTARTS
times) from the last snapshot's weights, with the frames that arrive from then on.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import cast

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics, scaled_intrinsics
from tadf_ros.errors import CheckpointError
from tadf_ros.geometry.track_field import TrackField
from tadf_ros.model import trainer_process
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.frame_buffer import training_frame
from tadf_ros.model.model import TADFModel
from tadf_ros.model.query import DeformationQuery
from tadf_ros.model.scene import SceneNormalisation
from tadf_ros.model.training_messages import (
    Channels,
    CheckpointSource,
    JobReady,
    MeshReady,
    NewJob,
    QueuedFrame,
    ReferenceSource,
    Result,
    SaveDone,
    SaveRequest,
    Snapshot,
    StepDone,
    StepFailed,
    StopRequest,
    TrainingJob,
    TrainingSchedule,
    Worker,
    WorkerFailed,
    WorkerStarted,
)
from tadf_ros.model.training_worker import run_training, run_training_on_queues

FRAME_QUEUE_SIZE = 32
WORKER_RESTARTS = 3  # after which training stops for good


@dataclass(frozen=True)
class TrainingProgress:
    iteration: int
    loss: float
    frame_count: int
    max_frames: int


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

    def _clear_reference_state(self, max_frames: int, start_iteration: int = 0) -> None:
        """What the reader learns about a reference, before it has learnt anything."""
        self.query: DeformationQuery | None = None
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.iterations_per_second = 0.0
        self.progress = TrainingProgress(start_iteration, float('nan'), 0, max_frames)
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
            self._clear_reference_state(config.trainer.max_frames, source.start_iteration)
            job = TrainingJob(self._generation, source, reference_points_m)
        self._channels.commands.put(NewJob(job))

    def add_frame(
        self,
        stamp_ns: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        excluded: np.ndarray,
        tracks: TrackField | None,
    ) -> None:
        """Queue a frame for training (reduced here); never waits."""
        reference = self._reference
        if reference is None:
            raise RuntimeError('add_frame before new_reference')
        frame = training_frame(
            rgb, depth_m, excluded, tracks, reference.intrinsics, reference.small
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
