"""The two nodes on two hosts (test/network_hosts.py: network namespaces on a switch) while the
link between them fails: clean, then --loss % of the packets lost in both directions, then a
partition (nothing crosses), then healed. Needs root and nftables.

Host a (endoscope PC): a driver's feed (driver_feed.py: jpeg, compressedDepth two frames late,
latched camera_info, no mask, stamped with the wall clock) and the tracker. Host b (GPU box):
the deformation node and a recorder of deformation/points and /diagnostics. Both nodes at their
defaults (sensor-data QoS inputs, the project's Fast DDS profile); both hosts share one clock,
so a frame's latency is its points' arrival at host b minus its stamp.

Prints per phase: frames fed and published, latency median / p95, what the deformation node's
diagnostics showed while it lasted (input_loss_percent, input_delay_p95_ms, since_last_set_s:
median and largest),
resident memory of both nodes (the deformation node with its trainer); after the heal, how
long until the points came again; and whether any published stamp went backwards.

Run: .venv/bin/python bench/bench_network_faults.py [SEQUENCE_DIR] [--rate 15]
     [--phases 15 30 10 15] [--loss 5] [--json FILE] [--deformation-param NAME:=VALUE]
(without a sequence, the default 640 x 512 phantom is generated first)
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))

from driver_feed import DEFORMATION_PARAMETERS, TRACKER_PARAMETERS, feed_bag  # noqa: E402
from network_hosts import NetworkHosts, unavailable_reason  # noqa: E402
from node_processes import BIN, NODE_ARGS, bag_messages, rss_mb  # noqa: E402

POINTS = '/endoscope/deformation/points'
DIAGNOSTICS = '/diagnostics'
FEED = Path(__file__).with_name('driver_feed.py')
PHASES = ('clean', 'loss', 'partition', 'healed')
# the feed starts once the tracker and the deformation node take its images and depth
SUBSCRIBERS = ['--subscribers', 'image:=2', 'depth:=1']
SHOWN = ('input_loss_percent', 'input_delay_p95_ms', 'since_last_set_s')


def _parameters(values: list[str]) -> list[str]:
    return [argument for value in values for argument in ('-p', value)]


def _phase_of(wall_s: float, starts: list[float]) -> int | None:
    """Which phase (index) a wall-clock time falls in; None before the first."""
    index = None
    for phase, start in enumerate(starts):
        if wall_s >= start:
            index = phase
    return index


def _recorded(bag: Path) -> tuple[list[tuple[float, int]], list[tuple[float, dict[str, str]]]]:
    """(arrival s, stamp ns) of every cloud in arrival order; (arrival s, values) of every
    deformation node status."""
    from msg_adapters import deserialize, stamp_ns

    clouds, statuses = [], []
    for received, data, msgtype, topic in bag_messages(bag):
        message = deserialize(data, msgtype)
        if topic == POINTS:
            clouds.append((received / 1e9, stamp_ns(message)))
        elif topic == DIAGNOSTICS:
            for status in message.status:
                if 'tadf_deformation' in status.name:
                    statuses.append((received / 1e9, {v.key: v.value for v in status.values}))
    return clouds, statuses


def run(args: argparse.Namespace, bag: Path, out: Path) -> dict:
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    frames = round(args.rate * sum(args.phases))
    with NetworkHosts(f'tadfnf{os.getpid() % 1000}', subnet=1) as hosts:
        deformation = hosts.start(
            'b',
            [
                BIN / 'tadf-deformation',
                *NODE_ARGS,
                *_parameters(DEFORMATION_PARAMETERS + args.deformation_param),
            ],
            env,
        )
        tracker = hosts.start(
            'a', [BIN / 'tadf-tracker', *NODE_ARGS, *_parameters(TRACKER_PARAMETERS)], env
        )
        processes = [deformation, tracker]
        try:
            waiter = hosts.await_tracker('b', env)
            if waiter.wait(timeout=120) != 0:
                raise SystemExit('the deformation node did not find the tracker: ' + str(waiter))
            recorder = hosts.start('b', [BIN / 'tadf-record', out, POINTS, DIAGNOSTICS], env)
            processes.append(recorder)
            time.sleep(3.0)  # the recorder's subscriptions matched
            stamps_path = out.with_name('stamps.json')
            command = [sys.executable, FEED, bag, '--rate', f'{args.rate:g}']
            feeder = hosts.start(
                'a',
                [*command, '--frames', str(frames), '--stamps-out', stamps_path, *SUBSCRIBERS],
                env,
            )
            processes.append(feeder)
            if feeder.stdout.readline().strip() != 'feeding':
                raise SystemExit('the feed did not start: ' + ''.join(feeder.communicate()))
            starts, memory = [time.time()], []
            faults = [lambda: hosts.lose(args.loss), hosts.partition, hosts.heal]
            for duration, fault in zip(args.phases, [*faults, None], strict=True):
                until = starts[-1] + duration
                while time.time() < until:
                    memory.append((time.time(), rss_mb(tracker.pid), rss_mb(deformation.pid)))
                    time.sleep(min(1.0, max(0.0, until - time.time())))
                if fault is not None:
                    fault()
                    starts.append(time.time())
            if feeder.wait(timeout=120) != 0:
                raise SystemExit('the feed failed: ' + ''.join(feeder.communicate()))
            time.sleep(3.0)  # the last frames' points
        finally:
            hosts.heal()
            for process in reversed(processes):
                if process.poll() is None:
                    process.send_signal(signal.SIGINT)
            for process in processes:
                try:
                    process.wait(timeout=60)
                except Exception:  # noqa: BLE001 - a stuck process is killed, the run reported
                    process.kill()
    fed = json.loads(stamps_path.read_text())
    clouds, statuses = _recorded(out)
    return _summary(fed, clouds, statuses, memory, starts)


def _summary(
    fed: list[int],
    clouds: list[tuple[float, int]],
    statuses: list[tuple[float, dict[str, str]]],
    memory: list[tuple[float, float, float]],
    starts: list[float],
) -> dict:
    arrival = {stamp: received for received, stamp in clouds}
    # what the node shows once the stream runs (not the wait for its first frames)
    running = clouds[0][0] if clouds else float('inf')
    statuses = [(received, values) for received, values in statuses if received > running]
    summary: dict = {'phases': {}}
    for index, name in enumerate(PHASES):
        stamps = [s for s in fed if _phase_of(s / 1e9, starts) == index]
        out = [s for s in stamps if s in arrival]
        latency = [1e3 * (arrival[s] - s / 1e9) for s in out]
        shown = [values for received, values in statuses if _phase_of(received, starts) == index]
        rss = [sizes for t, *sizes in memory if _phase_of(t, starts) == index]
        summary['phases'][name] = {
            'fed': len(stamps),
            'published': len(out),
            'latency_ms': [float(np.median(latency)), float(np.percentile(latency, 95))]
            if latency
            else None,
            'diagnostics': {
                key: [float(np.median(seen)), max(seen)] if seen else None
                for key in SHOWN
                for seen in [[float(values[key]) for values in shown if key in values]]
            },
            'rss_mb': np.mean(rss, axis=0).tolist() if rss else None,
        }
    heal = starts[-1]
    after = [received for received, _ in clouds if received >= heal]
    summary['resumed_after_s'] = (after[0] - heal) if after else None
    ordered = [stamp for _, stamp in clouds]
    summary['stamps_backwards'] = sum(b <= a for a, b in zip(ordered, ordered[1:], strict=False))
    return summary


def _print(args: argparse.Namespace, summary: dict) -> None:
    print(
        f'{args.rate:g} Hz; phases {" / ".join(f"{d:g}" for d in args.phases)} s '
        f'(clean / {args.loss} % loss both ways / partition / healed)'
    )
    for name, phase in summary['phases'].items():
        latency = phase['latency_ms']
        shown = ', '.join(
            f'{key} {value[0]:g} ({value[1]:g})'
            for key, value in phase['diagnostics'].items()
            if value is not None
        )
        rss = phase['rss_mb']
        print(
            f'  {name}: {phase["published"]} of {phase["fed"]} published; latency '
            + (f'median {latency[0]:.0f} ms, p95 {latency[1]:.0f} ms' if latency else '-')
            + f'; diagnostics median (max): {shown}; '
            + (f'memory tracker {rss[0]:.0f} MB, deformation {rss[1]:.0f} MB' if rss else '')
        )
    resumed = summary['resumed_after_s']
    print(
        '  points again '
        + (f'{resumed:.2f} s after the heal' if resumed is not None else 'never after the heal')
        + f'; stamps that went backwards: {summary["stamps_backwards"]}'
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('sequence', type=Path, nargs='?')
    parser.add_argument('--rate', type=float, default=15.0, help='frames per second fed')
    parser.add_argument(
        '--phases',
        type=float,
        nargs=4,
        default=[15.0, 30.0, 10.0, 15.0],
        metavar=('CLEAN', 'LOSS', 'PARTITION', 'HEALED'),
        help='seconds of each phase',
    )
    parser.add_argument('--loss', type=int, default=5, help='packets lost in the loss phase, %%')
    parser.add_argument('--json', type=Path, help='also write the summary here')
    parser.add_argument('--deformation-param', action='append', default=[], metavar='NAME:=VALUE')
    args = parser.parse_args()
    reason = unavailable_reason(faults=True)
    if reason is not None:
        raise SystemExit(reason)
    with tempfile.TemporaryDirectory() as folder:
        bag = feed_bag(args.sequence, Path(folder), args.rate)
        summary = run(args, bag, Path(folder) / 'outputs')
    _print(args, summary)
    if args.json is not None:
        args.json.write_text(json.dumps(summary))


if __name__ == '__main__':
    main()
