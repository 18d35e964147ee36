"""The first seconds of a stream, fed as a driver feeds 1 s after both nodes (started with
their defaults by tadf-bringup) report active: frame 0 is published and no more than one
frame in 30 is lost, with raw and with compressed inputs. Runs bench/bench_start.py."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.serial]
BENCH = Path(__file__).resolve().parents[1] / 'bench' / 'bench_start.py'


@pytest.mark.parametrize('transport', ['raw', 'compressed'])
def test_the_first_frames_of_a_stream_come_out(small_phantom, transport):
    result = subprocess.run(
        [
            sys.executable,
            str(BENCH),
            str(small_phantom),
            '--runs',
            '1',
            '--frames',
            '12',
            *(['--raw'] if transport == 'raw' else []),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    found = re.search(r'frame 0 out: (\w+); (\d+) of (\d+) out', result.stdout)
    assert found, result.stdout + result.stderr
    assert found.group(1) == 'True', result.stdout
    assert int(found.group(2)) >= int(found.group(3)) - 1, result.stdout
