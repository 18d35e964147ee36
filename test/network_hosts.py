"""Hosts on one machine: Linux network namespaces, each with only its own address and loopback,
joined by a switch (a bridge in a namespace of its own), so that DDS between them goes over UDP
on each host's veth link (whose byte counters say how much crossed); faults on the links
(packet loss, a partition) and a host firewall are nftables filters in the hosts' namespaces.
Needs root and iproute2; faults and firewalls nftables."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

SUBNET = '10.77.{}.{}/24'
FAULT_TABLE = 'tadf_fault'  # the nftables table of the faults and firewalls
AWAIT_STATUS = str(Path(__file__).with_name('await_status.py'))


# what a replay on host a waits for: the subscriptions of a tracker, a deformation node and a
# recorder of the image on host b
PLAYED_SUBSCRIBERS = [
    '/endoscope/left/image_rect:=3',
    '/endoscope/depth/image:=1',
    '/endoscope/mask/image:=2',
    '/endoscope/left/camera_info:=2',
]


def player_arguments(bag: object, topics: Sequence[str], delay_s: float) -> list[str]:
    """tadf-play's arguments for that replay of ``topics``."""
    return [
        str(bag),
        '--topics',
        *topics,
        '--wait-for-subscribers',
        '60',
        '--subscribers',
        *PLAYED_SUBSCRIBERS,
        '--delay',
        f'{delay_s:g}',
    ]


def unavailable_reason(faults: bool = False) -> str | None:
    """Why the namespaces (with ``faults``: and their nftables filters) cannot be made here
    (None when they can)."""
    if os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return 'iproute2 (ip) is not installed'
    if faults and shutil.which('nft') is None:
        return 'nftables (nft) is not installed'
    return None


def _ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True)


class NetworkHosts:
    """Namespaces ``<prefix><host>`` for each host in ``hosts`` (addresses 10.77.N.1, .2, ...
    in that order) and the switch ``<prefix>sw``, deleted on exit."""

    def __init__(self, prefix: str, subnet: int = 0, hosts: str = 'ab') -> None:
        self.names = {host: f'{prefix}{host}' for host in hosts}
        self.links = {host: f'{prefix}v{host}' for host in hosts}
        self.addresses = {
            host: SUBNET.format(subnet, i + 1).split('/')[0] for i, host in enumerate(hosts)
        }
        self._switch = f'{prefix}sw'
        self._subnet = subnet

    def __enter__(self) -> NetworkHosts:
        try:
            _ip('netns', 'add', self._switch)
            _ip('-n', self._switch, 'link', 'add', 'switch', 'type', 'bridge')
            _ip('-n', self._switch, 'link', 'set', 'switch', 'up')
            for i, (host, namespace) in enumerate(self.names.items()):
                link, port = self.links[host], f'port{host}'
                _ip('netns', 'add', namespace)
                _ip('link', 'add', link, 'type', 'veth', 'peer', 'name', f'{link}s')
                _ip('link', 'set', link, 'netns', namespace)
                _ip('link', 'set', f'{link}s', 'netns', self._switch)
                _ip('-n', self._switch, 'link', 'set', f'{link}s', 'name', port)
                _ip('-n', self._switch, 'link', 'set', port, 'master', 'switch', 'up')
                _ip('-n', namespace, 'addr', 'add', SUBNET.format(self._subnet, i + 1), 'dev', link)
                _ip('-n', namespace, 'link', 'set', link, 'up')
                _ip('-n', namespace, 'link', 'set', 'lo', 'up')
        except subprocess.CalledProcessError as error:
            self.__exit__()
            raise RuntimeError(
                f'cannot create network namespaces: {error.stderr.strip()}'
            ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        for name in [*self.names.values(), self._switch]:
            subprocess.run(['ip', 'netns', 'del', name], capture_output=True)

    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside ``host``'s namespace (ip netns exec replaces itself with it)."""
        return ['ip', 'netns', 'exec', self.names[host], *map(str, argv)]

    def start(self, host: str, argv: Sequence[str], env: dict[str, str]) -> subprocess.Popen:
        return subprocess.Popen(
            self.command(host, argv),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )

    def await_tracker(self, host: str, env: dict[str, str]) -> subprocess.Popen:
        """A process on ``host`` that exits 0 once the deformation node there reports the
        tracker's key-point publisher (within 60 s): discovery across the link takes seconds,
        and a deformation node that has not found it before the reference frame asks for a new
        reference and loses frames."""
        argv = [sys.executable, AWAIT_STATUS, 'tadf_deformation', 'publishers.keypoints']
        return self.start(host, [*argv, '1', '60'], env)

    def lose(self, percent: int) -> None:
        """Each host drops ``percent`` % of the packets that reach it from the others (both
        directions lose), at random (nftables' numgen)."""
        self._filter(f'numgen random mod 100 < {percent} drop')

    def partition(self) -> None:
        """Nothing crosses between the hosts in either direction."""
        self._filter('drop')

    def firewall(self, hosts: str) -> None:
        """Each of ``hosts`` takes packets only from the others among ``hosts``: a host
        firewall's allow-list of the deployment's peers."""
        for host in hosts:
            peers = ', '.join(self.addresses[peer] for peer in hosts if peer != host)
            self._filter(f'ip saddr != {{ {peers} }} drop', host)

    def heal(self) -> None:
        """The faults and firewalls removed."""
        for host in self.names:
            self._clear(host)

    def _clear(self, host: str) -> None:
        delete = ['nft', 'delete', 'table', 'inet', FAULT_TABLE]
        subprocess.run(self.command(host, delete), capture_output=True)

    def _filter(self, rule: str, hosts: str | None = None) -> None:
        """``rule`` on the input of ``hosts`` (all when None), in place of any before."""
        ruleset = (
            f'table inet {FAULT_TABLE} {{\n  chain input {{\n'
            f'    type filter hook input priority 0; policy accept;\n'
            f'    iif "lo" accept\n    {rule}\n  }}\n}}\n'
        )
        for host in hosts or self.names:
            self._clear(host)
            subprocess.run(
                self.command(host, ['nft', '-f', '-']),
                input=ruleset,
                check=True,
                capture_output=True,
                text=True,
            )

    def bytes_sent(self, host: str) -> int:
        """Bytes ``host`` has sent over its veth link to the switch."""
        shown = subprocess.run(
            ['ip', '-n', self.names[host], '-s', '-j', 'link', 'show', self.links[host]],
            check=True,
            capture_output=True,
            text=True,
        )
        return int(json.loads(shown.stdout)[0]['stats64']['tx']['bytes'])
