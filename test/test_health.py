"""The loss a node reports in its diagnostics while a network loses packets."""

from __future__ import annotations

import pytest

from tadf_ros.ros.health import LossMeter


def _percents(frames_per_s: int, sets_per_s: int, seconds: int) -> list[float]:
    meter, shown = LossMeter(window_s=5.0), []
    for second in range(1, seconds + 1):
        shown.append(meter.percent(float(second), sets_per_s * second, frames_per_s * second))
    return shown


def test_the_share_of_frames_without_a_set_over_the_window():
    assert _percents(15, 15, 10)[-1] == 0.0
    assert _percents(15, 12, 10)[-1] == pytest.approx(20.0)


def test_a_loss_that_ended_leaves_the_window():
    meter = LossMeter(window_s=5.0)
    sets = frames = 0
    shown = []
    for second in range(1, 21):
        frames += 15
        sets += 3 if 5 <= second < 10 else 15  # 80 % lost for five seconds
        shown.append(meter.percent(float(second), sets, frames))
    assert shown[8] == pytest.approx(80.0)
    assert shown[-1] == 0.0


def test_nothing_received_is_no_loss_to_report():
    meter = LossMeter()
    assert meter.percent(1.0, 0, 0) == 0.0
    assert meter.percent(2.0, 0, 0) == 0.0
