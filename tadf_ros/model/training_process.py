"""Training in a process of its own, so that the node's Python work (and the GIL) does not
starve it; readers never wait for it.

Frames go in reduced to the training resolution through a bounded queue (when it is full the
frame is left out of training, and counted); progress, model snapshots and meshes come back.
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
        return Trainer.for_reference(self.config, self.intrinsics, self.depth_m, self.stamp_ns,
                                     self.excluded)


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


def _train(source, schedule: BackgroundSchedule, reference_points: np.ndarray,
           initial: tuple[dict, int] | None, frames: multiprocessing.Queue,
           commands: multiprocessing.Queue, results: multiprocessing.Queue) -> None:
    """The trainer process: build, then step while frames come in; answer commands between
    steps."""
    try:
        if schedule.torch_threads > 0:
            torch.set_num_threads(schedule.torch_threads)
        trainer = source.build()
        if initial is not None:  # a restart: the last snapshot's weights and iteration
            trainer.model.load_state_dict({k: torch.from_numpy(v) for k, v in initial[0].items()})
            trainer.iteration = initial[1]
        results.put(('ready', trainer.normalisation.center, trainer.normalisation.scale,
                     trainer.reference_stamp_ns))
        window_start, window_iterations, since_snapshot = time.monotonic(), 0, 0
        good = LastGoodState(trainer, schedule.snapshot_every)
        while True:
            for command in _drain(commands):
                if command[0] == 'stop':
                    return
                _, request, path, extras = command
                try:
                    trainer.save(path, extras=extras)
                    results.put(('saved', request, None))
                except Exception as error:  # the parent reports it
                    results.put(('saved', request, f'{type(error).__name__}: {error}'))
            arrived = _drain(frames)
            if not arrived and trainer.frame_count == 0:
                with contextlib.suppress(queue.Empty):
                    arrived = [frames.get(timeout=0.2)]
            for stamp_ns, frame in arrived:
                trainer.add_training_frame(stamp_ns, frame)
            if trainer.frame_count == 0:
                continue
            try:
                losses = trainer.step()
            except Exception as error:  # as in BackgroundTrainer: back to the last good state
                results.put(('failed', _sendable(error)))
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
                    since_snapshot >= schedule.snapshot_every
                    or iteration == schedule.takeover_iterations):
                # numpy, not tensors: torch would share tensors through file descriptors that
                # the parent cannot always reach
                snapshot = {k: v.detach().cpu().numpy().copy()
                            for k, v in trainer.model.state_dict().items()}
                since_snapshot = 0
            results.put(('progress', iteration, losses.get('total', float('nan')),
                         trainer.frame_count, rate, snapshot))
            since = iteration - schedule.takeover_iterations
            if since >= 0 and schedule.mesh_every > 0 and since % schedule.mesh_every == 0:
                vertices, faces = trainer.reference_mesh(reference_points,
                                                         schedule.mesh_resolution)
                if len(faces):
                    results.put(('mesh', vertices, faces))
    except Exception as error:  # reported by the parent, which starts a new trainer
        results.put(('error', f'{type(error).__name__}: {error}'))


class TrainingProcess:
    """BackgroundTrainer's interface, with the trainer in a child process."""

    def __init__(self, source: ReferenceSource | CheckpointSource, config: TADFConfig,
                 intrinsics: CameraIntrinsics, schedule: BackgroundSchedule,
                 reference_points_m: np.ndarray, on_error) -> None:
        self.schedule = schedule
        self._source, self._config, self._intrinsics = source, config, intrinsics
        self._small = scaled_intrinsics(intrinsics, config.trainer.train_scale)
        self._reference_points = reference_points_m
        self._on_error = on_error
        self._context = multiprocessing.get_context('spawn')
        self.query: DeformationQuery | None = None
        self.mesh: tuple[np.ndarray, np.ndarray] | None = None
        self.iterations_per_second = 0.0
        self.progress = TrainingProgress(0, float('nan'), 0, config.trainer.max_frames)
        self.frames_left_out = 0
        self._scene: tuple | None = None
        self._last_snapshot: tuple[dict, int] | None = None
        self._saves: dict[int, tuple[threading.Event, list]] = {}
        self._next_request = 0
        self._restarts = 0  # of the process
        self.restarts = 0  # from the last good state, after a failed step
        self._running = True
        self._lock = threading.Lock()
        self._new_child(None)
        # the child starts in the reader thread: handing it the reference takes until its
        # interpreter is up, and the caller (a node's worker) must not wait for that
        self._reader = threading.Thread(target=self._read, daemon=True, name='tadf-training')
        self._reader.start()

    def _new_child(self, initial: tuple[dict, int] | None) -> None:
        context = self._context
        self._frames = context.Queue(FRAME_QUEUE_SIZE)
        self._commands = context.Queue()
        self._results = context.Queue()
        for unread in (self._frames, self._commands):
            # what a stopped or dead trainer never read must not hold this process at exit
            unread.cancel_join_thread()
        self._process = context.Process(
            target=_train, name='tadf-trainer', daemon=True,
            args=(self._source, self.schedule, self._reference_points, initial,
                  self._frames, self._commands, self._results))

    # the owner's side ---------------------------------------------------------------------
    def add_frame(self, stamp_ns: int, rgb: np.ndarray, depth_m: np.ndarray,
                  excluded: np.ndarray, displacement_px: np.ndarray | None) -> None:
        """Queue a frame for training (reduced here); never waits."""
        frame = training_frame(rgb, depth_m, excluded, displacement_px, self._intrinsics,
                               self._small)
        try:
            self._frames.put_nowait((int(stamp_ns), frame))
        except queue.Full:
            self.frames_left_out += 1

    def save(self, path: Path, extras: dict, timeout: float) -> None:
        """Have the trainer write a checkpoint; raises CheckpointError on failure."""
        done, answer = threading.Event(), []
        with self._lock:
            request, self._next_request = self._next_request, self._next_request + 1
            self._saves[request] = (done, answer)
        self._commands.put(('save', request, Path(path), extras))
        if not done.wait(timeout):
            raise CheckpointError(f'the trainer did not save {path} within {timeout:g} s')
        if answer[0] is not None:
            raise CheckpointError(f'cannot write {path}: {answer[0]}')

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
        # the child inherits this thread's niceness from its first instruction on: its start
        # (an interpreter importing torch) must not take the CPU from the nodes either
        lower_thread_priority(self.schedule.nice)
        self._process.start()
        while self._running:
            try:
                message = self._results.get(timeout=0.5)
            except queue.Empty:
                if self._running and not self._process.is_alive():
                    self._child_died(f'the trainer process exited with code '
                                     f'{self._process.exitcode}')
                continue
            except Exception as error:  # an unreadable message: reported, the next one read
                self._on_error(error)
                continue
            try:
                self._handle(message)
            except Exception as error:  # a bad message must not end the reader
                self._on_error(error)

    def _handle(self, message: tuple) -> None:
        kind = message[0]
        if kind == 'ready':
            self._scene = message[1:]
        elif kind == 'progress':
            self._progress(*message[1:])
        elif kind == 'mesh':
            self.mesh = (message[1], message[2])
        elif kind == 'saved':
            done, answer = self._saves.pop(message[1])
            answer.append(message[2])
            done.set()
        elif kind == 'failed':  # a step failed; the child went back to its last good state
            self.query = None  # the direct estimate until the next snapshot
            self.restarts += 1
            self._on_error(message[1])
        elif kind == 'error':
            self._process.join(timeout=10)
            self._child_died(message[1])

    def _progress(self, iteration: int, loss: float, frame_count: int, rate: float | None,
                  snapshot: dict | None) -> None:
        self.progress = TrainingProgress(iteration, loss, frame_count,
                                         self._config.trainer.max_frames)
        if rate is not None:
            self.iterations_per_second = rate
        if snapshot is not None and self._scene is not None:
            self._last_snapshot = (snapshot, iteration)
            center, scale, reference_stamp_ns = self._scene
            model = TADFModel(self._config)
            model.load_state_dict({k: torch.from_numpy(v) for k, v in snapshot.items()})
            model.eval()
            for parameter in model.parameters():
                parameter.requires_grad_(False)
            trainer = self._config.trainer
            self.query = DeformationQuery(model, SceneNormalisation(np.asarray(center), scale),
                                          self._intrinsics, reference_stamp_ns,
                                          trainer.time_scale_s, trainer.noise_fraction,
                                          trainer.seed, torch.device('cpu'))

    def _child_died(self, reason: str) -> None:
        for done, answer in list(self._saves.values()):
            answer.append(reason)
            done.set()
        self._saves.clear()
        self._on_error(RuntimeError(reason))
        if self._restarts >= RESTARTS or not self._running:
            self._running = False
            return
        self._restarts += 1
        self._new_child(self._last_snapshot)
        self._process.start()
