import numpy as np
import pytest

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    array_to_pointcloud,
    deserialize,
    pack_rgb,
    pointcloud_to_array,
    serialize,
    unpack_rgb,
)

PADDED = np.dtype(
    {
        'names': ['x', 'y', 'z', 'rgb', 'label', 'normal'],
        'formats': ['<f4', '<f4', '<f4', '<f4', 'u1', ('<f4', (3,))],
        'offsets': [0, 4, 8, 16, 20, 24],
        'itemsize': 40,
    }
)


def _points(count: int) -> np.ndarray:
    rng = np.random.default_rng(1)
    points = np.zeros(count, PADDED)
    for name in ('x', 'y', 'z'):
        points[name] = rng.normal(size=count)
    points['rgb'] = pack_rgb(rng.integers(0, 256, (count, 3), dtype=np.uint8))
    points['label'] = rng.integers(0, 256, count)
    points['normal'] = rng.normal(size=(count, 3))
    return points


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
def test_round_trip_keeps_offsets_padding_and_counts(flavour):
    points = _points(33)
    message = array_to_pointcloud(points, stamp_ns=7, frame_id='cam', flavour=flavour)
    assert message.point_step == 40 and message.row_step == 40 * 33
    assert [f.offset for f in message.fields] == [0, 4, 8, 16, 20, 24]
    assert message.fields[-1].count == 3 and message.is_dense
    decoded = pointcloud_to_array(deserialize(serialize(message), 'sensor_msgs/msg/PointCloud2'))
    for name in PADDED.names:
        np.testing.assert_array_equal(decoded[name], points[name])


def test_organised_cloud_and_nan_make_it_not_dense():
    points = np.zeros((4, 5), np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4')]))
    points['z'][1, 2] = np.nan
    message = array_to_pointcloud(points, stamp_ns=0, frame_id='cam')
    assert (message.height, message.width, message.is_dense) == (4, 5, False)
    assert pointcloud_to_array(message).shape == (4, 5)


def test_big_endian_cloud_is_read():
    dtype = np.dtype([('x', '>f4'), ('i', '>u4')])
    points = np.array([(1.5, 7), (-2.0, 70000)], dtype)
    fields = [
        ROSBAGS.new('sensor_msgs/msg/PointField', name='x', offset=0, datatype=7, count=1),
        ROSBAGS.new('sensor_msgs/msg/PointField', name='i', offset=4, datatype=6, count=1),
    ]
    message = ROSBAGS.new(
        'sensor_msgs/msg/PointCloud2',
        height=1,
        width=2,
        fields=fields,
        is_bigendian=True,
        point_step=8,
        row_step=16,
        data=np.frombuffer(points.tobytes(), np.uint8),
    )
    decoded = pointcloud_to_array(message)
    assert decoded['x'].tolist() == [1.5, -2.0] and decoded['i'].tolist() == [7, 70000]


def test_rgb_packing_is_0x00rrggbb():
    colors = np.array([[255, 0, 0], [1, 2, 3]], np.uint8)
    packed = pack_rgb(colors)
    assert packed.dtype == np.float32
    assert packed.view(np.uint32).tolist() == [0xFF0000, 0x010203]
    np.testing.assert_array_equal(unpack_rgb(packed), colors)


def test_inconsistent_cloud_is_rejected():
    message = array_to_pointcloud(_points(3), stamp_ns=0, frame_id='cam')
    message.row_step = 10
    with pytest.raises(MessageConversionError, match='row_step'):
        pointcloud_to_array(message)
    message = array_to_pointcloud(_points(3), stamp_ns=0, frame_id='cam')
    message.data = message.data[:-1]
    with pytest.raises(MessageConversionError, match='data holds'):
        pointcloud_to_array(message)
    message = array_to_pointcloud(_points(3), stamp_ns=0, frame_id='cam')
    message.fields[0].datatype = 42
    with pytest.raises(MessageConversionError, match='unknown datatype'):
        pointcloud_to_array(message)
    with pytest.raises(MessageConversionError, match='structured'):
        array_to_pointcloud(np.zeros((3, 3), np.float32), stamp_ns=0, frame_id='cam')
