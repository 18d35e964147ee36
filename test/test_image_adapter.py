import numpy as np
import pytest

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    MessageConversionError,
    array_to_image,
    deserialize,
    image_to_array,
    image_to_depth_m,
    image_to_mask,
    image_to_rgb8,
    serialize,
    stamp_ns,
)

RNG = np.random.default_rng(0)
CASES = {
    'rgb8': RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    'bgr8': RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8),
    'bgra8': RNG.integers(0, 256, (5, 7, 4), dtype=np.uint8),
    'mono8': RNG.integers(0, 256, (5, 7), dtype=np.uint8),
    '16UC1': RNG.integers(0, 65536, (5, 7), dtype=np.uint16),
    '32FC1': RNG.normal(size=(5, 7)).astype(np.float32),
    '32FC2': RNG.normal(size=(5, 7, 2)).astype(np.float32),
}


@pytest.mark.parametrize('flavour', [ROSBAGS, RCLPY], ids=lambda f: f.name)
@pytest.mark.parametrize('encoding', sorted(CASES))
def test_round_trip_through_cdr(encoding, flavour):
    message = array_to_image(
        CASES[encoding], encoding, stamp_ns=1_234_567_890_123, frame_id='cam', flavour=flavour
    )
    assert message.step == 7 * CASES[encoding].itemsize * (
        CASES[encoding].shape[2] if CASES[encoding].ndim == 3 else 1
    )
    np.testing.assert_array_equal(image_to_array(message), CASES[encoding])
    decoded = deserialize(serialize(message), 'sensor_msgs/msg/Image')
    np.testing.assert_array_equal(image_to_array(decoded), CASES[encoding])
    assert stamp_ns(decoded) == 1_234_567_890_123
    assert decoded.header.frame_id == 'cam'


def _raw_image(encoding, height, width, step, data, bigendian=False):
    return ROSBAGS.new(
        'sensor_msgs/msg/Image',
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=step,
        data=np.frombuffer(data, np.uint8),
    )


def test_row_padding_is_skipped():
    pixels = CASES['16UC1']
    padded = np.zeros((5, 7 * 2 + 6), np.uint8)
    padded[:, :14] = pixels.astype('<u2').view(np.uint8).reshape(5, 14)
    message = _raw_image('16UC1', 5, 7, 20, padded.tobytes())
    np.testing.assert_array_equal(image_to_array(message), pixels)


def test_big_endian_data_is_read_in_native_order():
    pixels = CASES['32FC1']
    message = _raw_image('32FC1', 5, 7, 28, pixels.astype('>f4').tobytes(), bigendian=True)
    result = image_to_array(message)
    np.testing.assert_array_equal(result, pixels)
    assert result.dtype == np.float32 and result.dtype.isnative


@pytest.mark.parametrize(
    'encoding, height, width, step, size, reason',
    [
        ('yuv422', 2, 2, 4, 8, 'unsupported image encoding'),
        ('rgb8', 2, 2, 5, 10, 'step 5 is less than'),
        ('mono8', 2, 2, 2, 3, 'data holds 3 bytes'),
        ('mono8', 0, 2, 2, 0, 'empty image'),
    ],
)
def test_inconsistent_messages_are_rejected(encoding, height, width, step, size, reason):
    with pytest.raises(MessageConversionError, match=reason):
        image_to_array(_raw_image(encoding, height, width, step, bytes(size)))


def test_building_checks_dtype_and_shape():
    with pytest.raises(MessageConversionError, match='dtype'):
        array_to_image(np.zeros((2, 2, 3), np.float32), 'rgb8', stamp_ns=0, frame_id='c')
    with pytest.raises(MessageConversionError, match='shape'):
        array_to_image(np.zeros((2, 2), np.uint8), 'rgb8', stamp_ns=0, frame_id='c')


def test_colour_depth_and_mask_helpers():
    bgr = CASES['bgr8']
    rgb = image_to_rgb8(array_to_image(bgr, 'bgr8', stamp_ns=0, frame_id='c'))
    np.testing.assert_array_equal(rgb, bgr[:, :, ::-1])
    mono = image_to_rgb8(array_to_image(CASES['mono8'], 'mono8', stamp_ns=0, frame_id='c'))
    assert mono.shape == (5, 7, 3)
    bgra = CASES['bgra8']
    np.testing.assert_array_equal(
        image_to_rgb8(array_to_image(bgra, 'bgra8', stamp_ns=0, frame_id='c')), bgra[:, :, 2::-1]
    )
    np.testing.assert_array_equal(
        image_to_rgb8(array_to_image(bgra, 'rgba8', stamp_ns=0, frame_id='c')), bgra[:, :, :3]
    )
    grey16 = image_to_rgb8(
        array_to_image(
            np.array([[0, 256 * 200 + 99]], np.uint16), 'mono16', stamp_ns=0, frame_id='c'
        )
    )
    np.testing.assert_array_equal(grey16[0, :, 0], [0, 200])
    with pytest.raises(MessageConversionError, match='colour image must be one of'):
        image_to_rgb8(array_to_image(CASES['32FC2'], '32FC2', stamp_ns=0, frame_id='c'))
    millimetres = np.array([[0, 1500], [65535, 20]], np.uint16)
    depth = image_to_depth_m(array_to_image(millimetres, '16UC1', stamp_ns=0, frame_id='c'))
    assert np.isnan(depth[0, 0]) and depth[0, 1] == pytest.approx(1.5)
    metres = np.array([[np.nan, 0.0], [-1.0, 0.07]], np.float32)
    depth = image_to_depth_m(array_to_image(metres, '32FC1', stamp_ns=0, frame_id='c'))
    assert np.isnan(depth[:, 0]).all() and np.isnan(depth[1, 0]) and depth[1, 1] == np.float32(0.07)
    mask = image_to_mask(
        array_to_image(np.array([[0, 255]], np.uint8), 'mono8', stamp_ns=0, frame_id='c')
    )
    np.testing.assert_array_equal(mask, [[False, True]])
    with pytest.raises(MessageConversionError, match='mono8'):
        image_to_mask(array_to_image(CASES['rgb8'], 'rgb8', stamp_ns=0, frame_id='c'))
    with pytest.raises(MessageConversionError, match='32FC1'):
        image_to_depth_m(array_to_image(CASES['rgb8'], 'rgb8', stamp_ns=0, frame_id='c'))
