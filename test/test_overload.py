"""Fed faster than they work (640 x 512 at 90 Hz), both nodes at their defaults publish their
newest frames, count the others and keep their latency bounded instead of queueing it up.
Runs bench/bench_rate.py."""

import pytest

from ros_helpers import bench_summary
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.serial]
RATE_HZ, FRAMES = 90, 360


def test_an_overloaded_pair_publishes_its_newest_frames_and_counts_the_rest(tmp_path):
    sequence = write_phantom(tmp_path / 'seq', PhantomConfig(frames=4, seed=5))
    summary, printed = bench_summary(
        'bench_rate.py',
        str(sequence),
        '--rate',
        str(RATE_HZ),
        '--frames',
        str(FRAMES),
        '--no-recorder',
        out=tmp_path,
    )
    published, drops = summary['published'], summary['deformation_drops']
    assert published == sorted(published) and len(published) > 10, printed
    # the newest frame goes on whatever waited before it (0.1 s of the stream)
    assert published[-1] >= FRAMES - RATE_HZ // 10, printed
    if len(published) < FRAMES:  # every frame not published is counted by its cause
        assert sum(drops.values()) > 0, printed
    # bounded by worker.max_wait_s and each node's work, not by the queues: measured here p95
    # 242 ms (before worker.max_wait_s, 541 ms, growing until the queues are full)
    latency = sorted(summary['from_depth_ms'])
    assert latency[int(0.95 * (len(latency) - 1))] < 450, printed
