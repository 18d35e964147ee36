"""The tracker and the deformation node on two hosts: two network namespaces joined by a veth
pair, DDS over UDP between them with the project's own Fast DDS profile (shared memory stays
within a host). The veth byte counters show that the frames really crossed the link."""

import os
import time

import numpy as np
import pytest

from bags.reading import topic_messages
from msg_adapters import pointcloud_to_array
from msg_adapters.flavours import deserialize
from network_hosts import NetworkHosts, player_arguments, unavailable_reason
from ros_helpers import NODE_INPUTS, SMALL_GRID, command, node_args, stop

pytestmark = pytest.mark.ros

POINTS = '/endoscope/deformation/points'
IMAGE = '/endoscope/left/image_rect'
FRAMES = 12


@pytest.mark.skipif(unavailable_reason() is not None, reason=str(unavailable_reason()))
def test_nodes_on_two_hosts_talk_over_udp(phantom_bag, tmp_path):
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    recorded = tmp_path / 'outputs'
    with NetworkHosts(f'tadf{os.getpid() % 10000}') as hosts:
        deformation = hosts.start(
            'b',
            command(
                'tadf-deformation', *node_args('deformation.yaml', '-p', 'model.enabled:=false')
            ),
            env,
        )
        recorder = hosts.start('b', command('tadf-record', recorded, IMAGE, POINTS), env)
        tracker = hosts.start(
            'a', command('tadf-tracker', *node_args('tracker.yaml', *SMALL_GRID)), env
        )
        try:
            waiter = hosts.await_tracker('b', env)
            assert waiter.wait(timeout=90) == 0, stop(waiter)
            sent_before = hosts.bytes_sent('a')
            player = hosts.start(
                'a',
                command('tadf-play', *player_arguments(phantom_bag, NODE_INPUTS, 2)),
                env,
            )
            assert player.wait(timeout=120) == 0, stop(player)
            time.sleep(5)  # the outputs of the last frames are still on their way
            sent = hosts.bytes_sent('a') - sent_before
        finally:
            logs = [stop(recorder, timeout=30), stop(tracker), stop(deformation, timeout=60)]
    images = topic_messages(recorded, IMAGE)
    clouds = topic_messages(recorded, POINTS)
    assert len(images) == FRAMES, logs
    assert len(clouds) == FRAMES, logs
    for _, data, msgtype in clouds:
        points = pointcloud_to_array(deserialize(data, msgtype))
        assert np.isfinite(points['dx']).mean() > 0.5
    # every input of the deformation node from the bag crossed the link (and the tracker's key
    # points did: no frame's points without them)
    needed = sum(
        len(data) for topic in NODE_INPUTS for _, data, _ in topic_messages(phantom_bag, topic)
    )
    assert sent > needed, (sent, needed, logs)
    print(
        f'{sent / 1e6:.1f} MB crossed the veth link, {needed / 1e6:.1f} MB of them the '
        f"deformation node's inputs from the bag ({FRAMES} frames)"
    )
