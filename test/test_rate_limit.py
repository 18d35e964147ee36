"""The stamp rate limit (the tracker's heatmaps, the frames offered to training)."""

from __future__ import annotations

import pytest

from tadf_ros.pipeline.rate_limit import StampRateLimit


def _passed(fps: float, limit_hz: float, seconds: float = 10.0) -> list[int]:
    limit = StampRateLimit()
    return [i for i in range(int(fps * seconds)) if limit.passes(round(i * 1e9 / fps), limit_hz)]


@pytest.mark.parametrize(('fps', 'limit_hz', 'rate'), [(30, 10, 10), (15, 10, 10), (60, 10, 10)])
def test_a_faster_stream_is_thinned_evenly_to_the_limit(fps, limit_hz, rate):
    passed = _passed(fps, limit_hz)
    assert len(passed) == 10 * rate
    gaps = {b - a for a, b in zip(passed, passed[1:], strict=False)}
    assert max(gaps) / fps <= 1.5 / limit_hz  # no long holes: spread over the stream


def test_a_slower_stream_and_no_limit_pass_whole():
    assert len(_passed(15, 20)) == 150
    assert len(_passed(30, 0)) == 300


def test_stamps_that_go_back_start_over():
    limit = StampRateLimit()
    stamps = [0, 50_000_000, 100_000_000, 10_000_000, 20_000_000, 200_000_000]
    assert [limit.passes(stamp, 10.0) for stamp in stamps] == [True, False, True, True, False, True]
