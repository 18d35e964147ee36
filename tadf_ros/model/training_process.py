"""Training in a process of its own, so that the node's Python work (and the GIL) does not
starve it; readers never wait for it.

Frames go in reduced to the training resolution through a bounded queue (when it is full the
frame is left out of training, and counted); progress, model snapshots and meshes come back.
One process serves the node's whole life: a new reference is a command that has it build a
new trainer (starting a process means a fresh interpreter importing torch, seconds of CPU the
nodes need). Every frame and every answer carries the number of the reference it belongs to
(its generation), so nothing of an old reference reaches a new one.
A failed training step is reported through ``on_error`` and the trainer goes back to its last
good state, as in BackgroundTrainer; a trainer process that dies (or fails more than
MAX_RESTARTS steps in a row) is reported and started again from the last snapshot's weights,
with the frames that arrive from then on.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import pickle
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tadf_ros.camera import CameraIntrinsics, scaled_intrinsics
from tadf_ros.errors import CheckpointError
from tadf_ros.model.background import (
    BackgroundSchedule,
    LastGoodState,
    TrainingProgress,
    lower_thread_priority,
)
from tadf_ros.model.config import TADFConfig
from tadf_ros.model.frame_buffer import training_frame
from tadf_ros.model.model import TADFModel
from tadf_ros.model.query import DeformationQuery
from tadf_ros.model.scene import SceneNormalisation
from tadf_ros.model.trainer import Trainer

FRAME_QUEUE_SIZE = 32
RESTARTS = 3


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
    device: str

    def build(self) -> Trainer:
        return Trainer.load(self.path, device=self.device)


def _drain(source: multiprocessing.Queue) -> list:
    items = []
    with contextlib.suppress(queue.Empty):
        while True:
            items.append(source.get_nowait())
    return items


def _sendable(error: Exception) -> Exception:
    """``error`` if it survives the trip to the parent (pickled by the queue), else its text."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:  # noqa: BLE001 - any exception type may fail to pickle
        return RuntimeError(f'{type(error).__name__}: {error}')
    return error


@dataclass(frozen=True)
class TrainingJob:
    """What the trainer process trains: one reference (its generation), the points its meshes
    are cut around, and, after a restart, the last snapshot's weights and iteration."""

    generation: int
    source: ReferenceSource | CheckpointSource
    reference_points: np.ndarray
    initial: tuple[dict, int] | None = None


def _train(
    job: TrainingJob | None,
    schedule: BackgroundSchedule,
    frames: multiprocessing.Queue,
    commands: multiprocessing.Queue,
    results: multiprocessing.Queue,
) -> None:
    """The trainer process: waits for a first job (None: none yet), then trains one job after
    another, until told to stop."""
    generation = job.generation if job is not None else -1
    results.put((generation, 'started'))  # its interpreter is up: torch is imported
    lower_thread_priority(schedule.nice, schedule.idle_policy)
    try:
        if schedule.torch_threads > 0:
            torch.set_num_threads(schedule.torch_threads)
        if job is None:
            job = _first_job(commands, results)
        ahead: list[tuple] = []  # frames of a reference whose command has not arrived yet
        while job is not None:
            generation = job.generation
            job = _train_job(job, schedule, frames, commands, results, ahead)
    except Exception as error:  # reported by the parent, which starts a new trainer
        results.put((generation, 'error', f'{type(error).__name__}: {error}'))


def _orphaned() -> bool:
    """Whether the node that started this process is gone (killed: it could not say stop)."""
    parent = multiprocessing.parent_process()
    return parent is not None and not parent.is_alive()


def _first_job(
    commands: multiprocessing.Queue, results: multiprocessing.Queue
) -> TrainingJob | None:
    """Wait for the first reference (None: told to stop first, or orphaned)."""
    while not _orphaned():
        try:
            command = commands.get(timeout=1.0)
        except queue.Empty:
            continue
        if command[0] == 'stop':
            return None
        if command[0] == 'reference':
            return command[1]
        results.put((-1, 'saved', command[1], 'there is no reference to save yet'))
    return None


def _run_commands(
    commands: multiprocessing.Queue,
    results: multiprocessing.Queue,
    generation: int,
    trainer: Trainer,
) -> tuple[bool, TrainingJob | None]:
    """Saves between steps; (True, the next job or None to stop) when the job ends."""
    if _orphaned():
        return True, None
    for command in _drain(commands):
        if command[0] == 'stop':
            return True, None
        if command[0] == 'reference':
            return True, command[1]
        _, request, path, extras = command
        try:
            trainer.save(path, extras=extras)
            results.put((generation, 'saved', request, None))
        except CheckpointError as error:  # names the file; the parent reports it
            results.put((generation, 'saved', request, str(error)))
        except Exception as error:  # the parent reports it
            results.put(
                (
                    generation,
                    'saved',
                    request,
                    f'cannot write {path}: {type(error).__name__}: {error}',
                )
            )
    return False, None


def _frames_of(generation: int, arrived: list[tuple], ahead: list[tuple]) -> list[tuple]:
    """(stamp_ns, frame) of this generation; later ones wait in ``ahead``, older ones go."""
    ahead.extend(item for item in arrived if item[0] > generation)
    mine = [item[1:] for item in ahead if item[0] == generation]
    ahead[:] = [item for item in ahead if item[0] > generation]
    return mine + [item[1:] for item in arrived if item[0] == generation]


def _train_job(
    job: TrainingJob,
    schedule: BackgroundSchedule,
    frames: multiprocessing.Queue,
    commands: multiprocessing.Queue,
    results: multiprocessing.Queue,
    ahead: list[tuple],
) -> TrainingJob | None:
    """Build the job's trainer, then step while frames come in, answering commands between
    steps; returns the next job (None: stop)."""
    generation = job.generation
    trainer = job.source.build()
    if job.initial is not None:  # a restart: the last snapshot's weights and iteration
        trainer.model.load_state_dict({k: torch.from_numpy(v) for k, v in job.initial[0].items()})
        trainer.iteration = job.initial[1]
    results.put(
        (
            generation,
            'ready',
            trainer.normalisation.center,
            trainer.normalisation.scale,
            trainer.reference_stamp_ns,
        )
    )
    window_start, window_iterations, since_snapshot = time.monotonic(), 0, 0
    good = LastGoodState(trainer, schedule.snapshot_every)
    while True:
        ended, next_job = _run_commands(commands, results, generation, trainer)
        if ended:
            return next_job
        arrived = _drain(frames)
        if not arrived and trainer.frame_count == 0:
            with contextlib.suppress(queue.Empty):
                arrived = [frames.get(timeout=0.2)]
        for stamp_ns, frame in _frames_of(generation, arrived, ahead):
            trainer.add_training_frame(stamp_ns, frame)
        if trainer.frame_count == 0:
            continue
        try:
            losses = trainer.step()
        except Exception as error:  # as in BackgroundTrainer: back to the last good state
            results.put((generation, 'failed', _sendable(error)))
            if not good.failed():
                raise
            continue
        good.stepped()
        window_iterations += 1
        since_snapshot += 1
        iteration = trainer.iteration
        elapsed = time.monotonic() - window_start
        rate = None
        if elapsed > 2.0:
            rate = window_iterations / elapsed
            window_start, window_iterations = time.monotonic(), 0
        snapshot = None
        if iteration >= schedule.takeover_iterations and (
            since_snapshot >= schedule.snapshot_every or iteration == schedule.takeover_iterations
        ):
            # numpy, not tensors: torch would share tensors through file descriptors that
            # the parent cannot always reach
            snapshot = {
                k: v.detach().cpu().numpy().copy() for k, v in trainer.model.state_dict().items()
            }
            since_snapshot = 0
        results.put(
            (
                generation,
                'progress',
                iteration,
                losses.get('total', float('nan')),
                trainer.frame_count,
                rate,
                snapshot,
            )
        )
        since = iteration - schedule.takeover_iterations
        if since >= 0 and schedule.mesh_every > 0 and since % schedule.mesh_every == 0:
            vertices, faces = trainer.reference_mesh(job.reference_points, schedule.mesh_resolution)
            if len(faces):
                results.put((generation, 'mesh', vertices, faces))


class TrainingProcess:
    """BackgroundTrainer's interface, with the trainer in a child process that serves one
    reference after another (``new_reference``)."""

    def __init__(self, schedule: BackgroundSchedule, on_error) -> None:
        """Start the process (it waits for ``new_reference``): its start is over by the time
        the first frame arrives."""
        self.schedule = schedule
        self._on_error = on_error
        self._context = multiprocessing.get_context('spawn')
        self.frames_left_out = 0
        self._saves: dict[int, tuple[threading.Event, list, Path]] = {}
        self._next_request = 0
        self._restarts = 0  # of the process
        self.restarts = 0  # from the last good state, after a failed step
        self._running = True
        self._lock = threading.Lock()  # the reference's state against the reader's updates
        self._generation = -1
        self._source = self._config = self._intrinsics = self._small = None
        self._reference_points = np.zeros((0, 3))
        self._clear_reference_state(max_frames=0)
        self._new_child(None)
        # the child starts in the reader thread: handing it the reference takes until its
        # interpreter is up, and the caller (a node's worker) must not wait for that
        self.started = threading.Event()  # set once a child's interpreter is up
        self._reader = threading.Thread(target=self._read, daemon=True, name='tadf-training')
        self._reader.start()

    def _begin_reference(
        self,
        source: ReferenceSource | CheckpointSource,
        config: TADFConfig,
        intrinsics: CameraIntrinsics,
        reference_points_m: np.ndarray,
    ) -> None:
        with self._lock:
            self._generation += 1
            self._source, self._config, self._intrinsics = source, config, intrinsics
            self._small = scaled_intrinsics(intrinsics, config.trainer.train_scale)
            self._reference_points = reference_points_m
            self._clear_reference_state(config.trainer.max_frames)

    def _clear_reference_state(self, max_frames: int) -> None:
        """What the reader learns about a reference, before it has learnt anything."""
        self.query: DeformationQuery | None = None
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.iterations_per_second = 0.0
        self.progress = TrainingProgress(0, float('nan'), 0, max_frames)
        self._scene: tuple | None = None
        self._last_snapshot: tuple[dict, int] | None = None

    def _job(self) -> TrainingJob | None:
        if self._source is None:
            return None
        return TrainingJob(
            self._generation, self._source, self._reference_points, self._last_snapshot
        )

    def _new_child(self, job: TrainingJob | None) -> None:
        context = self._context
        self._frames = context.Queue(FRAME_QUEUE_SIZE)
        self._commands = context.Queue()
        self._results = context.Queue()
        for unread in (self._frames, self._commands):
            # what a stopped or dead trainer never read must not hold this process at exit
            unread.cancel_join_thread()
        self._process = context.Process(
            target=_train,
            name='tadf-trainer',
            daemon=True,
            args=(job, self.schedule, self._frames, self._commands, self._results),
        )

    # the owner's side ---------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """False once the trainer process failed more often than it may be restarted."""
        return self._running

    def new_reference(
        self,
        source: ReferenceSource | CheckpointSource,
        config: TADFConfig,
        intrinsics: CameraIntrinsics,
        reference_points_m: np.ndarray,
    ) -> None:
        """Train a new reference from now on, in the same process; never waits."""
        self._begin_reference(source, config, intrinsics, reference_points_m)
        self._commands.put(('reference', self._job()))

    def add_frame(
        self,
        stamp_ns: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        excluded: np.ndarray,
        displacement_px: np.ndarray | None,
    ) -> None:
        """Queue a frame for training (reduced here); never waits."""
        if self._source is None:
            raise RuntimeError('add_frame before new_reference')
        frame = training_frame(
            rgb, depth_m, excluded, displacement_px, self._intrinsics, self._small
        )
        try:
            self._frames.put_nowait((self._generation, int(stamp_ns), frame))
        except queue.Full:
            self.frames_left_out += 1

    def save(self, path: Path, extras: dict, timeout: float) -> None:
        """Have the trainer write a checkpoint; raises CheckpointError on failure."""
        done, answer = threading.Event(), []
        with self._lock:
            request, self._next_request = self._next_request, self._next_request + 1
            self._saves[request] = (done, answer, Path(path))
        self._commands.put(('save', request, Path(path), extras))
        if not done.wait(timeout):
            raise CheckpointError(f'the trainer did not save {path} within {timeout:g} s')
        if answer[0] is not None:
            raise CheckpointError(answer[0])

    def stop(self) -> None:
        self._running = False
        self._reader.join(timeout=30)
        with contextlib.suppress(Exception):
            self._commands.put(('stop',))
        if self._process.pid is not None:
            self._process.join(timeout=10)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()

    # the reader thread --------------------------------------------------------------------
    def _read(self) -> None:
        # this thread keeps the node's priority: a thread of lower priority that holds the
        # interpreter lock while the CPU is busy would stall the node's threads
        self._process.start()
        while self._running:
            try:
                message = self._results.get(timeout=0.5)
            except queue.Empty:
                if self._running and not self._process.is_alive():
                    self._child_died(
                        f'the trainer process exited with code {self._process.exitcode}'
                    )
                continue
            except Exception as error:  # an unreadable message: reported, the next one read
                self._on_error(error)
                continue
            try:
                self._handle(message)
            except Exception as error:  # a bad message must not end the reader
                self._on_error(error)

    def _handle(self, message: tuple) -> None:
        generation, kind = message[:2]
        if kind == 'started':
            self.started.set()
        elif kind == 'saved':
            done, answer, _ = self._saves.pop(message[2])
            answer.append(message[3])
            done.set()
        elif kind == 'error':
            self._process.join(timeout=10)
            self._child_died(message[2])
        elif generation != self._generation:
            return  # about a reference that is gone
        elif kind == 'ready':
            self._update(generation, _scene=message[2:])
        elif kind == 'progress':
            self._progress(generation, *message[2:])
        elif kind == 'mesh':
            self._update(generation, mesh=(message[2], message[3]))
        elif kind == 'failed':  # a step failed; the child went back to its last good state
            self._update(generation, query=None)  # the direct estimate until the next snapshot
            self.restarts += 1
            self._on_error(message[2])

    def _update(self, generation: int, **values: object) -> None:
        """Set attributes of the reference ``generation`` unless a new one began meanwhile."""
        with self._lock:
            if generation == self._generation:
                for name, value in values.items():
                    setattr(self, name, value)

    def _progress(
        self,
        generation: int,
        iteration: int,
        loss: float,
        frame_count: int,
        rate: float | None,
        snapshot: dict | None,
    ) -> None:
        values: dict[str, object] = {
            'progress': TrainingProgress(
                iteration, loss, frame_count, self._config.trainer.max_frames
            )
        }
        if rate is not None:
            values['iterations_per_second'] = rate
        if snapshot is not None and self._scene is not None:
            values['_last_snapshot'] = (snapshot, iteration)
            values['query'] = self._snapshot_query(snapshot)
        self._update(generation, **values)

    def _snapshot_query(self, snapshot: dict) -> DeformationQuery:
        center, scale, reference_stamp_ns = self._scene
        model = TADFModel(self._config)
        model.load_state_dict({k: torch.from_numpy(v) for k, v in snapshot.items()})
        model.eval()
        for parameter in model.parameters():
            parameter.requires_grad_(False)
        trainer = self._config.trainer
        return DeformationQuery(
            model,
            SceneNormalisation(np.asarray(center), scale),
            self._intrinsics,
            reference_stamp_ns,
            trainer.time_scale_s,
            trainer.noise_fraction,
            trainer.seed,
            torch.device('cpu'),
        )

    def _child_died(self, reason: str) -> None:
        for done, answer, path in list(self._saves.values()):
            answer.append(f'cannot write {path}: {reason}')
            done.set()
        self._saves.clear()
        self._on_error(RuntimeError(reason))
        if self._restarts >= RESTARTS or not self._running:
            self._running = False
            return
        self._restarts += 1
        with self._lock:
            self._new_child(self._job())
        self._process.start()
