"""Two "hosts" on one machine: Linux network namespaces joined by a veth pair, each with only
its own address and loopback, so that DDS between them goes over UDP on the veth link (whose
byte counters say how much crossed). Needs root and iproute2."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

SUBNET = '10.77.{}.{}/24'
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


def unavailable_reason() -> str | None:
    """Why two namespaces cannot be made here (None when they can)."""
    if os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return 'iproute2 (ip) is not installed'
    return None


def _ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True)


class TwoHosts:
    """Namespaces ``<prefix>a`` and ``<prefix>b`` (addresses 10.77.N.1 and .2), deleted on exit."""

    def __init__(self, prefix: str, subnet: int = 0) -> None:
        self.names = {host: f'{prefix}{host}' for host in 'ab'}
        self.links = {host: f'{prefix}v{host}' for host in 'ab'}
        self.addresses = {
            host: SUBNET.format(subnet, i + 1).split('/')[0] for i, host in enumerate('ab')
        }
        self._subnet = subnet

    def __enter__(self) -> TwoHosts:
        try:
            for name in self.names.values():
                _ip('netns', 'add', name)
            _ip('link', 'add', self.links['a'], 'type', 'veth', 'peer', 'name', self.links['b'])
            for i, host in enumerate('ab'):
                namespace, link = self.names[host], self.links[host]
                _ip('link', 'set', link, 'netns', namespace)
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
        for name in self.names.values():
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
        tracker's displacement publisher (within 60 s): discovery across the link takes seconds,
        and a deformation node that has not found it before the reference frame asks for a new
        reference and loses frames."""
        argv = [sys.executable, AWAIT_STATUS, 'tadf_deformation', 'publishers.displacement']
        return self.start(host, [*argv, '1', '60'], env)

    def bytes_sent(self, host: str) -> int:
        """Bytes ``host`` has sent over its veth link to the other."""
        shown = subprocess.run(
            ['ip', '-n', self.names[host], '-s', '-j', 'link', 'show', self.links[host]],
            check=True,
            capture_output=True,
            text=True,
        )
        return int(json.loads(shown.stdout)[0]['stats64']['tx']['bytes'])
