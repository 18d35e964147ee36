"""Crashes and restarts: a deformation node killed with SIGKILL resumes from its autosave with
the same reference; an unreadable checkpoint stops the node with one line, or is skipped when
told to. Exposure: the nodes open no sockets beyond those of a DDS participant."""

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from msg_adapters import pointcloud_to_array
from msg_adapters.flavours import deserialize
from ros_helpers import (
    DIAGNOSTICS,
    NODE_INPUTS,
    NODE_SUBSCRIBERS,
    SMALL_GRID,
    SMALL_MODEL,
    Collector,
    node_args,
    run,
    spin_until,
    start,
    stop,
)

pytestmark = pytest.mark.ros

POINTS = '/endoscope/deformation/points'
TRACKER = node_args('tracker.yaml', *SMALL_GRID)
# fusion off: a resumed node's reference points are compared exactly with the first node's
DEFORMATION = node_args(
    'deformation.yaml',
    *SMALL_MODEL,
    '-p',
    'fit.fusion_frames:=0',
)


def _play(bag, *options):
    return start(
        'tadf-play',
        bag,
        '--rate',
        '0.5',
        '--topics',
        *NODE_INPUTS,
        '--wait-for-subscribers',
        '20',
        '--subscribers',
        *NODE_SUBSCRIBERS,
        '--delay',
        '2',
        *options,
    )


def _x_ref(data):
    points = pointcloud_to_array(deserialize(data, 'sensor_msgs/msg/PointCloud2'))
    return np.stack([points[n] - points['d' + n] for n in 'xyz'], -1)


@pytest.mark.slow
def test_a_killed_node_resumes_from_its_autosave(phantom_bag, ros_node, tmp_path):
    node, executor = ros_node
    collector = Collector(
        node,
        {POINTS: 'sensor_msgs/msg/PointCloud2', DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'},
    )
    checkpoint = tmp_path / 'autosave.pt'
    autosave = [
        '-p',
        f'checkpoint.save_path:={checkpoint}',
        '-p',
        'checkpoint.autosave_period_s:=1.0',
    ]
    tracker = start('tadf-tracker', *TRACKER)
    deformation = start('tadf-deformation', *DEFORMATION, *autosave)
    logs = []
    try:
        # a frame published before the node matched the tracker's publisher would be lost
        assert spin_until(executor, collector.deformation_sees_tracker, 30), stop(deformation)
        first = _play(phantom_bag, '--duration', '0.37')  # frames 0-5
        assert spin_until(executor, lambda: collector.count(POINTS) >= 6, 60), stop(deformation)
        assert spin_until(executor, checkpoint.exists, 30), stop(deformation)
        assert first.wait(timeout=30) == 0
        deformation.kill()
        deformation.wait(timeout=10)
        started = time.monotonic()
        deformation = start(
            'tadf-deformation',
            *DEFORMATION,
            *autosave,
            '-p',
            f'checkpoint.resume_path:={checkpoint}',
        )

        def resumed_node_sees_tracker():  # the killed node's last reports had published frames
            return (
                collector.last_status('tadf_deformation').get('frames_published') == '0'
                and collector.deformation_sees_tracker()
            )

        assert spin_until(executor, resumed_node_sees_tracker, 30), stop(deformation)
        ready = time.monotonic() - started
        second = _play(phantom_bag, '--start-offset', '0.37')  # frames 6-11
        assert spin_until(executor, lambda: collector.count(POINTS) >= 7, 60), stop(deformation)
        print(
            f'the resumed node reported the tracker matched {ready:.1f} s after its start and '
            f'published {time.monotonic() - started:.1f} s after it (the player waits 2 s '
            'before it plays)'
        )
        assert spin_until(executor, lambda: collector.count(POINTS) >= 12, 30)
        assert second.wait(timeout=30) == 0
    finally:
        logs += [stop(deformation, timeout=60), stop(tracker)]
    assert 'resumed from' in logs[0], logs
    x_ref = [_x_ref(data) for data in collector.messages[POINTS]]
    # the same reference: x - dx is known where the frame's displacement is (a trusted model
    # also fills points without depth), so compare the points known in both frames
    for resumed in (x_ref[6], x_ref[11]):
        known = np.isfinite(x_ref[0]).all(axis=1) & np.isfinite(resumed).all(axis=1)
        assert known.mean() > 0.5
        np.testing.assert_allclose(resumed[known], x_ref[0][known], atol=1e-6)


def test_an_unreadable_checkpoint_stops_the_node_unless_told_to_start_fresh(tmp_path, ros_node):
    node, executor = ros_node
    broken = tmp_path / 'broken.pt'
    broken.write_bytes(b'PK\x03\x04 a truncated zip, not a checkpoint')
    result = run(
        'tadf-deformation', *DEFORMATION, '-p', f'checkpoint.resume_path:={broken}', timeout=60
    )
    assert result.returncode == 2
    # multiprocessing's resource tracker may add a warning about a semaphore of the trainer's
    # queues it found removed already, at the process's end (seen once in many runs)
    message = [
        line for line in result.stderr.strip().splitlines() if 'resource_tracker' not in line
    ]
    assert len(message) == 1 and str(broken) in message[0], result.stderr
    fresh = start(
        'tadf-deformation',
        *DEFORMATION,
        '-p',
        f'checkpoint.resume_path:={broken}',
        '-p',
        'checkpoint.start_fresh_if_unreadable:=true',
    )
    try:
        assert spin_until(
            executor, lambda: node.count_subscribers('/endoscope/tracking/keypoints') >= 1, 30
        ), stop(fresh)
    finally:
        log = stop(fresh)
    assert 'starting fresh' in log and str(broken) in log


def _inet_sockets(pid: int) -> list[tuple[str, int]]:
    """(protocol, local port) of each TCP/UDP socket process ``pid`` holds."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith('socket:['):
                inodes.add(target[len('socket:[') : -1])
    found = []
    for protocol in ('tcp', 'tcp6', 'udp', 'udp6'):
        table = Path(f'/proc/{pid}/net/{protocol}')
        for line in table.read_text().splitlines()[1:] if table.exists() else []:
            fields = line.split()
            if fields[9] in inodes:
                found.append((protocol, int(fields[1].rsplit(':', 1)[1], 16)))
    return found


PARTICIPANT = (
    'import rclpy, sys, time; rclpy.init(); node = rclpy.create_node("plain"); '
    'print("up", flush=True); time.sleep(60)'
)


def test_the_nodes_open_no_sockets_beyond_those_of_a_dds_participant(ros_node):
    node, executor = ros_node
    plain = subprocess.Popen([sys.executable, '-c', PARTICIPANT], stdout=subprocess.PIPE, text=True)
    nodes = {
        'tadf-tracker': start('tadf-tracker', *TRACKER),
        'tadf-deformation': start('tadf-deformation', *DEFORMATION),
    }
    try:
        assert plain.stdout.readline().strip() == 'up'
        assert spin_until(
            executor,
            lambda: (
                node.count_publishers(POINTS) >= 1
                and node.count_publishers('/endoscope/tracking/displacement') >= 1
            ),
            60,
        )
        time.sleep(2)  # the participants' discovery is under way: all sockets are open
        participant = _inet_sockets(plain.pid)
        opened = {name: _inet_sockets(process.pid) for name, process in nodes.items()}
    finally:
        plain.kill()
        for process in nodes.values():
            stop(process, timeout=60)
    assert participant and all(protocol.startswith('udp') for protocol, _ in participant)
    for name, sockets in opened.items():
        assert not [s for s in sockets if s[0].startswith('tcp')], (name, sockets)
        assert len(sockets) == len(participant), (name, sockets, participant)
