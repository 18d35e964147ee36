"""A background worker fed through a bounded queue that drops the oldest item when full, and
the size of the numeric libraries' thread pools in a node."""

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
    "threads of numpy's and OpenCV's BLAS (OpenBLAS) in this node; 0 "
    'keeps the library default (one per core; idle ones spin for a while, which takes CPU from '
    'the other processes of a pipeline)',
    0,
    256,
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


class LatestWorker:
    def __init__(
        self, process: Callable[[Any], None], max_queue: int, on_error: Callable[[Exception], None]
    ) -> None:
        if max_queue < 1:
            raise ConfigError(f'max_queue must be at least 1, got {max_queue}')
        self._process = process
        self._on_error = on_error
        self._queue: deque[Any] = deque()
        self._max_queue = max_queue
        self._condition = threading.Condition()
        self._running = True
        self.dropped = 0
        self.work = RateMeter()  # seconds each item took to process (queueing apart)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def put(self, item: Any) -> None:
        """Queue ``item``; never blocks (drops and counts the oldest queued item when full)."""
        with self._condition:
            if len(self._queue) >= self._max_queue:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self._condition.notify()

    def _run(self) -> None:
        while True:
            with self._condition:
                while self._running and not self._queue:
                    self._condition.wait()
                if not self._queue:
                    return
                item = self._queue.popleft()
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
