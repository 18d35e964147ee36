import threading
import time

import pytest

from tadf_ros.ros.worker import LatestWorker, limit_blas_threads, limit_opencv_threads


def test_worker_drops_the_oldest_when_full_and_survives_a_failing_item():
    started, gate, seen, errors = threading.Event(), threading.Event(), [], []

    def process(item):
        started.set()
        gate.wait(5)
        if item == 'bad':
            raise ValueError('bad item')
        seen.append(item)

    worker = LatestWorker(process, 2, errors.append)
    worker.put('first')
    assert started.wait(5)  # 'first' is being processed; the queue is empty
    for item in ('a', 'b', 'c'):
        worker.put(item)
    gate.set()
    worker.stop()
    assert worker.dropped == 1 and seen == ['first', 'b', 'c']  # 'a' was pushed out by 'c'
    assert not errors
    failing = LatestWorker(process, 2, errors.append)
    failing.put('bad')
    failing.put('d')
    failing.stop()
    assert [str(error) for error in errors] == ['bad item'] and seen[-1] == 'd'


def test_an_overloaded_worker_goes_on_with_its_newest_items():
    started, gate, seen = threading.Event(), threading.Event(), []

    def process(item):
        started.set()
        gate.wait(5)
        seen.append(item)

    worker = LatestWorker(process, 8, lambda error: None, max_wait_s=0.05)
    worker.put('busy')
    assert started.wait(5)
    waited = time.monotonic() - 1.0  # complete a second ago: stale
    worker.put('old', waited)
    worker.put('older too', waited)
    worker.put('stale but the newest', waited)
    gate.set()
    worker.stop()
    assert seen == ['busy', 'stale but the newest']  # the newest goes on, however old
    assert worker.dropped_stale == 2 and worker.dropped == 0
    patient = LatestWorker(process, 8, lambda error: None)  # max_wait_s 0: nothing is stale
    for item in ('a', 'b'):
        patient.put(item, waited)
    patient.stop()
    assert seen[-2:] == ['a', 'b'] and patient.dropped_stale == 0


def test_blas_pools_take_the_configured_size_and_zero_leaves_them():
    threadpoolctl = pytest.importorskip('threadpoolctl')  # an independent reading of the pools
    threadpool_info = threadpoolctl.threadpool_info
    with threadpoolctl.threadpool_limits(None):  # restored afterwards
        before = [pool['num_threads'] for pool in threadpool_info() if pool['user_api'] == 'blas']
        limit_blas_threads(0)
        assert [
            pool['num_threads'] for pool in threadpool_info() if pool['user_api'] == 'blas'
        ] == before
        assert limit_blas_threads(1) >= 1
        assert {
            pool['num_threads'] for pool in threadpool_info() if pool['user_api'] == 'blas'
        } == {1}


def test_opencv_runs_on_the_configured_threads_and_zero_leaves_them():
    import cv2

    before = cv2.getNumThreads()
    try:
        limit_opencv_threads(0)
        assert cv2.getNumThreads() == before
        limit_opencv_threads(1)
        assert cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)
