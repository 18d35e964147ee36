import numpy as np
import pytest

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    deserialize,
    marker_to_mesh,
    mesh_from_marker_cdr,
    mesh_marker,
    mesh_marker_cdr,
    serialize,
)

RNG = np.random.default_rng(2)
VERTICES = RNG.normal(size=(9, 3))
FACES = RNG.integers(0, 9, (6, 3))
COLORS = RNG.integers(0, 256, (9, 3), dtype=np.uint8)


def test_numpy_cdr_is_byte_identical_to_rosbags_serialisation():
    message = mesh_marker(
        VERTICES, FACES, COLORS, stamp_ns=3_000_000_007, frame_id='cam', ns='mesh', marker_id=4
    )
    assert mesh_marker_cdr(
        VERTICES, FACES, COLORS, stamp_ns=3_000_000_007, frame_id='cam', ns='mesh', marker_id=4
    ) == serialize(message)


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
def test_marker_follows_the_contract(flavour):
    data = serialize(
        mesh_marker(VERTICES, FACES, COLORS, stamp_ns=5, frame_id='cam', flavour=flavour)
    )
    message = deserialize(data, 'visualization_msgs/msg/Marker')
    assert message.type == message.TRIANGLE_LIST
    assert len(message.points) == len(message.colors) == 3 * len(FACES)
    assert (message.scale.x, message.scale.y, message.scale.z) == (1, 1, 1)
    assert message.pose.orientation.w == 1 and message.color.a == 1
    assert all(c.a == 1 for c in message.colors)
    mesh = mesh_from_marker_cdr(data)
    np.testing.assert_allclose(mesh.points, VERTICES[FACES.reshape(-1)])
    np.testing.assert_allclose(mesh.colors[:, :3], COLORS[FACES.reshape(-1)] / 255, atol=1e-6)
    assert mesh.stamp_ns == 5 and mesh.frame_id == 'cam'
    np.testing.assert_allclose(marker_to_mesh(message).points, mesh.points)


def test_empty_mesh_round_trips():
    data = mesh_marker_cdr(
        np.zeros((0, 3)),
        np.zeros((0, 3), int),
        np.zeros((0, 3), np.uint8),
        stamp_ns=1,
        frame_id='cam',
    )
    assert data == serialize(
        mesh_marker(
            np.zeros((0, 3)),
            np.zeros((0, 3), int),
            np.zeros((0, 3), np.uint8),
            stamp_ns=1,
            frame_id='cam',
        )
    )
    assert len(mesh_from_marker_cdr(data).points) == 0


def test_bad_meshes_are_rejected():
    with pytest.raises(MessageConversionError, match='index vertices'):
        mesh_marker_cdr(VERTICES, FACES + 9, COLORS, stamp_ns=0, frame_id='c')
    with pytest.raises(MessageConversionError, match='vertex_colors'):
        mesh_marker_cdr(VERTICES, FACES, COLORS[:3], stamp_ns=0, frame_id='c')
    with pytest.raises(MessageConversionError, match='ends early'):
        mesh_from_marker_cdr(
            mesh_marker_cdr(VERTICES, FACES, COLORS, stamp_ns=0, frame_id='c')[:100]
        )
