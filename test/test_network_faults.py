"""The link between the two hosts loses packets, then parts, then heals: the nodes get stuck
nowhere, their diagnostics show the loss while it lasts, the points come again within 2 s of
the heal, and no published stamp goes backwards. Runs bench/bench_network_faults.py."""

import pytest

from network_hosts import unavailable_reason
from ros_helpers import bench_summary

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.serial]
UNAVAILABLE = unavailable_reason(faults=True)


@pytest.mark.skipif(UNAVAILABLE is not None, reason=str(UNAVAILABLE))
def test_a_failing_link_is_shown_and_the_points_come_again_after_it(small_phantom, tmp_path):
    summary, report = bench_summary(
        'bench_network_faults.py',
        str(small_phantom),
        '--phases',
        '5',
        '6',
        '4',
        '5',
        '--loss',
        '20',
        out=tmp_path,
    )
    phases = summary['phases']
    assert phases['clean']['published'] >= 0.8 * phases['clean']['fed'], report
    assert phases['loss']['diagnostics']['input_loss_percent'][1] > 0, report
    assert phases['partition']['published'] <= 0.2 * phases['partition']['fed'], report
    assert phases['partition']['diagnostics']['since_last_set_s'][1] >= 2, report
    assert summary['resumed_after_s'] is not None and summary['resumed_after_s'] <= 2.0, report
    assert phases['healed']['published'] >= 0.6 * phases['healed']['fed'], report
    assert summary['stamps_backwards'] == 0, report
