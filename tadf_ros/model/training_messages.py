"""What the owner of background training and its worker (``training_worker``) exchange: what
a trainer is built from, the job, the schedule, and the typed messages on the three queues
(frames and commands to the worker, results back). All of it crosses a process boundary
pickled, so it is plain data (numpy, not torch)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.described import described
from tadf_ros.model.config import Device, TADFConfig
from tadf_ros.model.frame_buffer import TrainingFrame
from tadf_ros.model.trainer import Trainer


@dataclass(frozen=True)
class TrainingSchedule:
    iterations_per_frame: int = described(
        0, 'training iterations allowed per received frame (0: train continuously)', 0, 100000
    )
    frame_rate_hz: float = described(
        15.0,
        'largest rate, by their stamps, of the frames offered to training (Hz; 0: every frame): '
        'reducing one costs the live worker 5-8 ms at 640 x 512',
        0.0,
        1000.0,
    )
    snapshot_every: int = 25
    takeover_iterations: int = described(
        100, 'iterations after which the model may replace the live estimate', 1, 10000000
    )
    mesh_every: int = described(
        500,
        'training iterations between SDF meshes; one replaces the depth-map mesh once the model '
        'is trusted (0: never)',
        0,
        1000000,
    )
    mesh_resolution: int = described(64, 'marching-cubes grid of the SDF mesh', 16, 256)
    nice: int = described(
        10,
        'niceness of the training thread or process (0..19), so that inputs and outputs go '
        'first on a busy CPU',
        0,
        19,
    )
    # a thread keeps its policy: holding the interpreter lock at idle priority stalls the others
    idle_policy: bool = described(
        True,
        "run the trainer process under Linux's SCHED_IDLE policy: it trains only on CPU time "
        'the nodes leave (false: by its niceness alone)',
    )
    # torch has one pool per process, so this is the process's setting, made by the component
    # that does its heavy work
    torch_threads: int = described(1, 'CPU threads for training (0: torch default)', 0, 256)


# what a trainer is built from ---------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceSource:
    """A new trainer normalised on a reference frame."""

    start_iteration: ClassVar[int] = 0  # what the trainer starts at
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
    start_iteration: int  # the checkpoint's: its progress until the worker's first step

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
