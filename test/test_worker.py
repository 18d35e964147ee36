import threading

import pytest

from tadf_ros.ros.worker import LatestWorker, limit_blas_threads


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
