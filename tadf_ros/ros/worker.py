"""A background worker fed through a bounded queue that drops the oldest item when full and
items that waited too long while a newer one waits behind them, and the size of the numeric
libraries' thread pools in a node."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from tadf_ros.errors import ConfigError
from tadf_ros.ros.health import RateMeter
from tadf_ros.ros.parameters import ParameterSpec

BLAS_THREADS = ParameterSpec(
    'worker.blas_threads',
    1,
    "threads of numpy's and OpenCV's BLAS (OpenBLAS) and of OpenCV's parallel loops in this "
    "node; 0 keeps the libraries' defaults (one per core; idle ones spin for a while, which "
    'takes CPU from the other processes of a pipeline)',
    0,
    256,
)

MAX_WAIT = ParameterSpec(
    'worker.max_wait_s',
    0.1,
    'a frame that waited longer than this for the worker is dropped (and counted) when a newer '
    'one waits behind it, so that an overloaded node works on its newest frames (s; 0: never)',
    0.0,
    60.0,
)

# the thread-count setters of the OpenBLAS builds numpy, scipy and OpenCV wheels bundle
OPENBLAS_SETTERS = (
    'scipy_openblas_set_num_threads64_',
    'scipy_openblas_set_num_threads',
    'openblas_set_num_threads64_',
    'openblas_set_num_threads',
)


def limit_blas_threads(threads: int) -> int:
    """Size the thread pools of every OpenBLAS loaded in this process (0: leave them as they
    are); returns how many libraries took the setting (the libraries are found in
    /proc/self/maps, so 0 off Linux)."""
    if threads <= 0:
        return 0
    import ctypes

    try:
        with open('/proc/self/maps') as maps:
            mapped = {
                line.split()[-1] for line in maps if line.rstrip().endswith('.so') or '.so.' in line
            }
        paths = {path for path in mapped if 'openblas' in path.rsplit('/', 1)[-1].lower()}
    except OSError:
        return 0
    limited = 0
    for path in sorted(paths):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for name in OPENBLAS_SETTERS:
            setter = getattr(library, name, None)
            if setter is not None:
                setter(ctypes.c_int(threads))
                limited += 1
                break
    return limited


def limit_opencv_threads(threads: int) -> None:
    """Run OpenCV's parallel loops in this process on ``threads`` threads (1: in the calling
    thread alone; 0: leave them as they are). On two threads the tracker's Lucas-Kanade took
    1.8 x the CPU time of one for 1.3 x the speed: CPU the other processes of a pipeline lack."""
    if threads > 0:
        import cv2

        cv2.setNumThreads(threads)


class LatestWorker:
    def __init__(
        self,
        process: Callable[[Any], None],
        max_queue: int,
        on_error: Callable[[Exception], None],
        max_wait_s: float = 0.0,
    ) -> None:
        if max_queue < 1:
            raise ConfigError(f'max_queue must be at least 1, got {max_queue}')
        self._process = process
        self._on_error = on_error
        self._queue: deque[tuple[Any, float]] = deque()  # (item, waiting since)
        self._max_queue = max_queue
        self._max_wait_s = max_wait_s
        self._condition = threading.Condition()
        self._running = True
        self.dropped = 0  # the oldest, dropped from a full queue
        self.dropped_stale = 0  # waited longer than max_wait_s, a newer one behind it
        self.work = RateMeter()  # seconds each item took to process (queueing apart)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def put(self, item: Any, waiting_since: float | None = None) -> None:
        """Queue ``item`` (complete since ``waiting_since``, time.monotonic(); default now);
        never blocks (drops and counts the oldest queued item when full)."""
        since = time.monotonic() if waiting_since is None else waiting_since
        with self._condition:
            if len(self._queue) >= self._max_queue:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((item, since))
            self._condition.notify()

    def _next(self) -> Any | None:
        """The next item to process (None: stopped), stale ones dropped on the way."""
        with self._condition:
            while self._running and not self._queue:
                self._condition.wait()
            now = time.monotonic()
            while len(self._queue) > 1 and 0 < self._max_wait_s < now - self._queue[0][1]:
                self._queue.popleft()
                self.dropped_stale += 1
            return self._queue.popleft()[0] if self._queue else None

    def _run(self) -> None:
        while (item := self._next()) is not None:
            started = time.monotonic()
            try:
                self._process(item)
            except Exception as error:  # the node must keep running; the owner logs it
                self._on_error(error)
            self.work.record(time.monotonic() - started)

    def stop(self, drain: bool = True) -> None:
        with self._condition:
            if not drain:
                self._queue.clear()
            self._running = False
            self._condition.notify_all()
        self._thread.join()
