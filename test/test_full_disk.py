"""A full disk under the recorder, the checkpoint and the PLY export: one line saying so, the
nodes keep publishing, nothing half-written is left behind, what was recorded can be read.
The full disk is a small tmpfs (mounting needs root)."""

import contextlib
import io
import os
import subprocess

import pytest
import trimesh

from bags.reading import open_bag, recovery_note
from ros_helpers import (
    DIAGNOSTICS,
    NODE_INPUTS,
    NODE_SUBSCRIBERS,
    SMALL_GRID,
    SMALL_MODEL,
    Collector,
    node_args,
    spin_until,
    start,
    stop,
)

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(os.geteuid() != 0, reason='mounting a small tmpfs needs root'),
]

POINTS = '/endoscope/deformation/points'


@contextlib.contextmanager
def full_disk(path, size: str):
    """A tmpfs of ``size`` at ``path``, unmounted afterwards."""
    path.mkdir()
    subprocess.run(
        ['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', str(path)],
        check=True,
        capture_output=True,
    )
    try:
        yield path
    finally:
        subprocess.run(['umount', str(path)], capture_output=True)


def _play(bag, *subscribers):
    return start(
        'tadf-play',
        bag,
        '--topics',
        *NODE_INPUTS,
        '--wait-for-subscribers',
        '30',
        '--subscribers',
        *subscribers,
        '--delay',
        '1',
    )


def test_the_recorder_stops_with_one_line_on_a_full_disk(phantom_bag, tmp_path):
    with full_disk(tmp_path / 'disk', '512k') as disk:
        recorder = start('tadf-record', disk / 'bag', *NODE_INPUTS)
        player = _play(phantom_bag, *(f'{topic}:=1' for topic in NODE_INPUTS))
        try:
            assert player.wait(timeout=60) == 0
            recorder.wait(timeout=30)
        finally:
            output = stop(recorder) + stop(player)
        assert recorder.returncode == 2, output
        errors = [line for line in output.splitlines() if line.startswith('tadf-record:')]
        assert len(errors) == 1 and 'No space left on device' in errors[0], output
        bag = open_bag(disk / 'bag')
        try:
            recovered = sum(1 for _ in bag.messages())
            note = recovery_note(bag)
        finally:
            bag.close()
    assert recovered > 0 and note is not None
    print(errors[0], note, sep='\n')


def _failures(collector) -> tuple[int, int]:
    values = collector.last_status('tadf_deformation')
    return int(values.get('ply_export_failures', 0)), int(values.get('autosave_failures', 0))


@pytest.mark.slow
def test_the_node_keeps_publishing_when_checkpoint_and_ply_do_not_fit(
    phantom_bag, tmp_path, ros_node
):
    node, executor = ros_node
    collector = Collector(
        node,
        {POINTS: 'sensor_msgs/msg/PointCloud2', DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'},
    )
    with full_disk(tmp_path / 'disk', '64k') as disk:
        tracker = start('tadf-tracker', *node_args('tracker.yaml', *SMALL_GRID))
        deformation = start(
            'tadf-deformation',
            *node_args(
                'deformation.yaml',
                *SMALL_MODEL,
                '-p',
                f'checkpoint.save_path:={disk / "model.pt"}',
                '-p',
                'checkpoint.autosave_period_s:=1.0',
                '-p',
                f'export.ply_dir:={disk}',
                '-p',
                'mesh.publish_rate_hz:=0.0',
                '-p',
                'diagnostics_period_s:=0.3',
            ),
        )
        try:
            # a frame published before the node matched the tracker's publisher would be lost
            assert spin_until(executor, collector.deformation_sees_tracker, 30), stop(deformation)
            player = _play(phantom_bag, *NODE_SUBSCRIBERS)
            assert spin_until(executor, lambda: collector.count(POINTS) >= 12, 90), stop(
                deformation
            )
            assert player.wait(timeout=30) == 0
            # the autosave has something to write once the trainer process has trained: on a
            # loaded machine that can be well after the last frame
            spin_until(executor, lambda: min(_failures(collector)) >= 1, 60)
        finally:
            logs = stop(deformation, timeout=60) + stop(tracker)
        disk_copy = {p.name: io.BytesIO(p.read_bytes()) for p in disk.iterdir()}
        left = sorted(disk_copy)
    values = collector.last_status('tadf_deformation')
    assert int(values['ply_export_failures']) >= 1, values
    assert int(values['autosave_failures']) >= 1, (values, logs)
    assert 'autosave failed: cannot write checkpoint' in logs and 'No space left' in logs, logs
    assert not [name for name in left if name.endswith('.tmp')], left
    for mesh in left:  # the meshes that fit are whole; the one that did not is gone
        assert len(trimesh.load(disk_copy[mesh], file_type='ply').vertices) > 0
