import numpy as np
import pytest

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    array_to_compressed_image,
    compressed_depth_to_depth_m,
    compressed_image_to_mask,
    compressed_image_to_rgb8,
    depth_to_compressed_depth,
    deserialize,
    serialize,
    stamp_ns,
)

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, (24, 32, 3), dtype=np.uint8)
COMPRESSED = 'sensor_msgs/msg/CompressedImage'


def _through_cdr(message):
    return deserialize(serialize(message), COMPRESSED)


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
def test_png_is_exact_and_jpeg_close(flavour):
    png = _through_cdr(
        array_to_compressed_image(RGB, 'png', stamp_ns=7, frame_id='c', flavour=flavour)
    )
    assert png.format == 'png' and stamp_ns(png) == 7
    np.testing.assert_array_equal(compressed_image_to_rgb8(png), RGB)
    smooth = np.repeat(np.linspace(0, 255, 32, dtype=np.uint8)[None, :, None], 24, 0).repeat(3, 2)
    jpeg = array_to_compressed_image(
        smooth, 'jpeg', stamp_ns=0, frame_id='c', jpeg_quality=95, flavour=flavour
    )
    assert np.abs(compressed_image_to_rgb8(jpeg).astype(int) - smooth).max() <= 4


def test_compressed_mask_is_255_excluded():
    mask = np.zeros((24, 32), np.uint8)
    mask[4:10, 5:20] = 255
    for fmt in ('png', 'jpeg'):
        message = array_to_compressed_image(mask, fmt, stamp_ns=0, frame_id='c')
        np.testing.assert_array_equal(compressed_image_to_mask(message), mask == 255)


@pytest.mark.parametrize('encoding, tolerance_m', [('16UC1', 0.0005), ('32FC1', 4e-5)])
def test_compressed_depth_round_trip(encoding, tolerance_m):
    # 32FC1 is quantised inverse depth: a step of d² / 1100 m, 36 µm at 0.2 m
    depth = RNG.uniform(0.03, 0.2, (24, 32)).astype(np.float32)
    depth[0, :4] = [np.nan, 0.0, -1.0, np.inf]
    message = _through_cdr(depth_to_compressed_depth(depth, encoding, stamp_ns=3, frame_id='c'))
    assert message.format == f'{encoding}; compressedDepth png'
    assert bytes(message.data[12:16]) == b'\x89PNG'
    decoded = compressed_depth_to_depth_m(message)
    assert decoded.dtype == np.float32 and np.isnan(decoded[0, :4]).all()
    np.testing.assert_allclose(decoded[1:], depth[1:], atol=tolerance_m)


def test_bad_compressed_data_gives_a_clear_error():
    message = array_to_compressed_image(RGB, 'png', stamp_ns=0, frame_id='c')
    message.data = np.frombuffer(b'not an image at all', np.uint8)
    with pytest.raises(MessageConversionError, match='not an image'):
        compressed_image_to_rgb8(message)
    depth = depth_to_compressed_depth(np.full((4, 4), 0.1), stamp_ns=0, frame_id='c')
    depth.format = '16UC1; compressedDepth rvl'
    with pytest.raises(MessageConversionError, match='rvl'):
        compressed_depth_to_depth_m(depth)
    depth.format = 'jpeg'
    with pytest.raises(MessageConversionError, match='compressedDepth format'):
        compressed_depth_to_depth_m(depth)
    depth.format = '16UC1; compressedDepth png'
    depth.data = depth.data[:12]
    with pytest.raises(MessageConversionError, match='12-byte header'):
        compressed_depth_to_depth_m(depth)
    rgb_as_depth = array_to_compressed_image(RGB, 'png', stamp_ns=0, frame_id='c')
    rgb_as_depth.format = '16UC1; compressedDepth png'
    rgb_as_depth.data = np.concatenate([np.zeros(12, np.uint8), rgb_as_depth.data])
    with pytest.raises(MessageConversionError, match='16-bit grey'):
        compressed_depth_to_depth_m(rgb_as_depth)
