"""Latency and drops of the two nodes on one host and on two (network namespaces joined by a
veth pair, DDS over UDP between them; see test/network_hosts.py), as deployed: default parameters
(sensor-data QoS inputs), the project's Fast DDS profile, a 640 x 512 phantom bag at 15 Hz.

Host a (endoscope PC): the player and the tracker. Host b (GPU box): the deformation node and a
recorder of left/image_rect and deformation/points. Latency of a frame = the recorder's arrival
time of its points minus that of its image (both on host b). Same host: all four in host a.
Needs root.

Run: .venv/bin/python bench/bench_two_hosts.py [--frames 60]
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))

from bags.from_endonerf import convert  # noqa: E402
from bags.reading import topic_messages  # noqa: E402
from msg_adapters import stamp_ns  # noqa: E402
from msg_adapters.flavours import deserialize  # noqa: E402
from network_hosts import NetworkHosts, player_arguments, unavailable_reason  # noqa: E402
from node_processes import BIN, INPUTS, NODE_ARGS  # noqa: E402
from tadf_ros.data.phantom import write_phantom  # noqa: E402
from tadf_ros.data.phantom_scene import PhantomConfig  # noqa: E402

IMAGE = '/endoscope/left/image_rect'
POINTS = '/endoscope/deformation/points'
DIAGNOSTICS = '/diagnostics'
# the counters of a node's last diagnostics that say where frames were lost
LOSS_COUNTERS = ('received.', 'sync_dropped_', 'worker_dropped_frames', 'skipped.')


def _arrivals(bag: Path, topic: str) -> dict[int, int]:
    return {
        stamp_ns(deserialize(data, msgtype)): received
        for received, data, msgtype in topic_messages(bag, topic)
    }


def _losses(bag: Path) -> str:
    """The non-zero loss counters of each node's last diagnostics."""
    last = {}
    for _, data, msgtype in topic_messages(bag, DIAGNOSTICS):
        for status in deserialize(data, msgtype).status:
            last[status.name.split(':')[0]] = {v.key: v.value for v in status.values}
    return '; '.join(
        f'{name}: '
        + ', '.join(
            f'{key} {value}'
            for key, value in values.items()
            if key.startswith(LOSS_COUNTERS) and value != '0'
        )
        for name, values in sorted(last.items())
    )


def _replay(hosts: NetworkHosts, bag: Path, out: Path, deformation_host: str) -> dict[str, float]:
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    processes = [
        hosts.start(deformation_host, [BIN / 'tadf-deformation', *NODE_ARGS], env),
        hosts.start(deformation_host, [BIN / 'tadf-record', out, IMAGE, POINTS, DIAGNOSTICS], env),
        hosts.start('a', [BIN / 'tadf-tracker', *NODE_ARGS], env),
    ]
    sent_before = hosts.bytes_sent('a')
    try:
        waiter = hosts.await_tracker(deformation_host, env)
        if waiter.wait(timeout=90) != 0:
            raise SystemExit(
                'the deformation node did not find the tracker: ' + ''.join(waiter.communicate())
            )
        player = hosts.start('a', [BIN / 'tadf-play', *player_arguments(bag, INPUTS, 3)], env)
        player.communicate(timeout=600)
        time.sleep(5)
        sent = hosts.bytes_sent('a') - sent_before
    finally:
        logs = []
        for process in reversed(processes):
            process.send_signal(signal.SIGINT)
            logs.append(''.join(process.communicate(timeout=60)))
    images, points = _arrivals(out, IMAGE), _arrivals(out, POINTS)
    if not points:
        raise SystemExit('no deformation/points reached the recorder:\n' + '\n'.join(logs))
    latency = [(points[s] - images[s]) / 1e6 for s in images if s in points]
    return {
        'images': len(images),
        'points': len(points),
        'median': np.median(latency),
        'p95': np.percentile(latency, 95),
        'sent_mb': sent / 1e6,
        'losses': _losses(out),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--frames', type=int, default=60)
    args = parser.parse_args()
    if unavailable_reason() is not None:
        raise SystemExit(unavailable_reason())
    folder = Path(tempfile.mkdtemp())
    bag = folder / 'bag'
    convert(write_phantom(folder / 'seq', PhantomConfig(frames=args.frames)), bag)
    rows = []
    with NetworkHosts(f'tadfb{os.getpid() % 10000}', subnet=1) as hosts:
        for label, host in (('one host', 'a'), ('two hosts (UDP over veth)', 'b')):
            rows.append((label, _replay(hosts, bag, folder / f'out_{host}', host)))
    print(f'{args.frames} frames of 640 x 512 at 15 Hz, default parameters\n')
    print(
        '| nodes on | images at the deformation host | points out | median latency (ms) | '
        'p95 latency (ms) | sent over veth (MB) |\n|---|---|---|---|---|---|'
    )
    for label, row in rows:
        print(
            f'| {label} | {row["images"]} | {row["points"]} | {row["median"]:.0f} | '
            f'{row["p95"]:.0f} | {row["sent_mb"]:.0f} |'
        )
    print()
    for label, row in rows:
        print(f'{label}: {row["losses"]}')


if __name__ == '__main__':
    main()
