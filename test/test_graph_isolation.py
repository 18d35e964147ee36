"""The graph keeps to its hosts: with the deployment settings of docs/transport.md (discovery on
localhost and the static peers; a host firewall that takes packets from the peers only), a
third host on the same network sees none of the nodes' topics and adds no target. Without the
firewall, a stranger that names the peers in its own ROS_STATIC_PEERS joins: discovery settings
keep out strangers that do not ask, not those that do."""

import os
import re
import sys
from pathlib import Path

import pytest

from network_hosts import NetworkHosts, unavailable_reason
from ros_helpers import SMALL_GRID, command, node_args, stop

pytestmark = [pytest.mark.ros, pytest.mark.slow]
UNAVAILABLE = unavailable_reason(faults=True)
PROBE = str(Path(__file__).with_name('graph_probe.py'))
PROBE_S = 6
MODEL_OFF = ['-p', 'model.enabled:=false']


def _deployed(peer: str) -> dict[str, str]:
    return {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': peer}


def _probe(hosts: NetworkHosts, env: dict[str, str], x: float) -> list[str]:
    """The topics a stranger on host c saw (publishing targets at ``x`` meanwhile)."""
    probe = hosts.start('c', [sys.executable, PROBE, str(PROBE_S), str(x)], env)
    out, err = probe.communicate(timeout=PROBE_S + 60)
    assert probe.returncode == 0, out + err
    return out.split()


def _targets_added_at(log: str) -> set[float]:
    """The x of every target the deformation node says it added."""
    return {float(x) for x in re.findall(r'target \d+ added at \[([-\d.e]+),', log)}


@pytest.mark.skipif(UNAVAILABLE is not None, reason=str(UNAVAILABLE))
def test_a_host_outside_the_deployment_sees_no_topic_and_adds_no_target():
    with NetworkHosts(f'tadfg{os.getpid() % 1000}', subnet=2, hosts='abc') as hosts:
        a, b = hosts.addresses['a'], hosts.addresses['b']
        deformation = hosts.start(
            'b',
            command('tadf-deformation', *node_args('deformation.yaml', *MODEL_OFF)),
            _deployed(a),
        )
        tracker = hosts.start(
            'a', command('tadf-tracker', *node_args('tracker.yaml', *SMALL_GRID)), _deployed(b)
        )
        try:
            found = hosts.await_tracker('b', _deployed(a))  # the peers find each other
            assert found.wait(timeout=90) == 0, stop(found)
            stock = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
            stranger = _probe(hosts, stock, 0.01)
            naming_peers = _probe(hosts, {**stock, 'ROS_STATIC_PEERS': f'{a};{b}'}, 0.02)
            hosts.firewall('ab')
            firewalled = _probe(hosts, {**stock, 'ROS_STATIC_PEERS': f'{a};{b}'}, 0.03)
            still_found = hosts.await_tracker('b', _deployed(a))
            assert still_found.wait(timeout=90) == 0, stop(still_found)
        finally:
            logs = [stop(tracker), stop(deformation, timeout=60)]
    added = _targets_added_at(logs[1])
    assert stranger == [] and 0.01 not in added, (stranger, logs)
    # what discovery settings do not keep out (the control: this test can see a stranger)
    assert '/endoscope/deformation/points' in naming_peers and 0.02 in added, (naming_peers, logs)
    assert firewalled == [] and 0.03 not in added, (firewalled, logs)
