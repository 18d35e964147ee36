import numpy as np
import pytest

from msg_adapters import (
    array_to_compressed_image,
    array_to_image,
    camera_info_to_raw_camera,
    intrinsics_to_camera_info,
    raw_camera_to_camera_info,
)
from tadf_ros.camera import RawCamera
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.errors import ConfigError, InputError
from tadf_ros.geometry.rectification import RawView, Rectifier, Rectifiers

# plumb_bob as the issue measured it: up to several pixels at the border
DISTORTION = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])


def _rotation_y(degrees: float) -> np.ndarray:
    angle = np.radians(degrees)
    return np.array(
        [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    )


@pytest.fixture(scope='module')
def sequence(small_phantom):
    return EndoNerfSequence(small_phantom)


def _raw_left(sequence) -> RawCamera:
    intrinsics = sequence.intrinsics
    return RawCamera(intrinsics.width, intrinsics.height, intrinsics.k, DISTORTION, p=intrinsics.p)


def _inner(camera: RawCamera, rectifier: Rectifier, margin: int = 3) -> np.ndarray:
    """Rectified pixels whose raw source is well inside the raw image."""
    inside = ~rectifier.outside
    inside[:margin] = inside[-margin:] = False
    inside[:, :margin] = inside[:, -margin:] = False
    return inside


def test_a_distorted_frame_rectified_is_the_rectified_frame_again(sequence):
    frame = sequence.frame(0)
    camera = _raw_left(sequence)
    view, rectifier = RawView(camera), Rectifier(camera)
    raw_rgb = view.image(frame.rgb)
    inside = _inner(camera, rectifier)
    grey = frame.rgb.astype(np.float64).mean(-1)
    distorted = np.abs(raw_rgb.astype(np.float64).mean(-1) - grey)[inside]
    back = np.abs(rectifier.image(raw_rgb).astype(np.float64).mean(-1) - grey)[inside]
    assert inside.mean() > 0.8
    assert np.mean(back) < 0.35 * np.mean(distorted)  # the lens matters, and is undone
    # the image centre keeps its pixel, the border moves by pixels
    shift = np.hypot(
        view.map_u - np.arange(camera.width), view.map_v - np.arange(camera.height)[:, None]
    )
    assert shift[camera.height // 2, camera.width // 2] < 0.2 and shift.max() > 3.0

    depth = frame.depth_m.astype(np.float32)
    raw_depth = view.depth(depth)
    back_depth = rectifier.depth(raw_depth)
    error = np.abs(back_depth - depth)[inside & np.isfinite(back_depth) & np.isfinite(depth)]
    assert np.median(error) < 1e-4  # the nearest pixel of a smooth surface
    tool = frame.excluded
    back_mask = rectifier.mask(view.mask(tool.astype(np.uint8)).astype(bool))
    assert np.mean(back_mask[inside] != tool[inside]) < 0.01
    assert back_mask[rectifier.outside].all()  # what the raw image does not see is excluded


def test_a_rotated_camera_keeps_depth_along_the_rectified_axis(sequence):
    intrinsics = sequence.intrinsics
    camera = RawCamera(
        intrinsics.width,
        intrinsics.height,
        intrinsics.k,
        np.zeros(5),
        _rotation_y(3.0),
        intrinsics.p,
    )
    assert not camera.is_rectified
    # a plane facing the rectified camera at 50 mm, as the rotated raw camera measures it
    plane = np.full((intrinsics.height, intrinsics.width), 0.05, np.float32)
    raw = RawView(camera).depth(plane)
    assert np.nanmax(np.abs(raw - 0.05)) > 5e-4  # the raw axis is not the rectified one
    rectifier = Rectifier(camera)
    back = rectifier.depth(raw)[_inner(camera, rectifier)]
    assert np.nanmax(np.abs(back - 0.05)) < 2e-4


def test_a_rectified_camera_needs_no_rectifier_and_a_raw_one_is_built_once(sequence):
    intrinsics = sequence.intrinsics
    rectifiers = Rectifiers()
    rectified = camera_info_to_raw_camera(
        intrinsics_to_camera_info(intrinsics, stamp_ns=0, frame_id='left')
    )
    assert rectified.is_rectified and rectifiers.for_camera(rectified) is None
    message = raw_camera_to_camera_info(_raw_left(sequence), stamp_ns=0, frame_id='left')
    first = rectifiers.for_camera(camera_info_to_raw_camera(message))
    assert first is not None and rectifiers.for_camera(camera_info_to_raw_camera(message)) is first
    unknown = RawCamera(
        intrinsics.width,
        intrinsics.height,
        intrinsics.k,
        DISTORTION,
        distortion_model='kannala_brandt',
    )
    with pytest.raises(ConfigError, match='cannot be rectified'):
        rectifiers.for_camera(unknown)


def test_decode_rectifies_a_raw_frame_and_its_mask_and_depth(sequence):
    from tadf_ros.ros.input_decoding import decode

    frame = sequence.frame(0)
    camera = _raw_left(sequence)
    view = RawView(camera)
    stamp = 10**9
    messages = {
        'image': array_to_compressed_image(
            view.image(frame.rgb), 'jpeg', stamp_ns=stamp, frame_id='left'
        ),
        'camera_info': raw_camera_to_camera_info(camera, stamp_ns=stamp, frame_id='left'),
        'depth': array_to_image(
            view.depth(frame.depth_m.astype(np.float32)), '32FC1', stamp_ns=stamp, frame_id='left'
        ),
        'mask': array_to_image(
            view.mask(frame.excluded.astype(np.uint8) * 255),
            'mono8',
            stamp_ns=stamp,
            frame_id='left',
        ),
    }
    as_raw = decode(messages)  # rectifying off: used as it is
    rectified = decode(messages, Rectifiers())
    assert np.any(as_raw.camera.d) and not np.any(rectified.camera.d)
    np.testing.assert_allclose(rectified.camera.k, sequence.intrinsics.k)
    rectifier = Rectifier(camera)
    inside = _inner(camera, rectifier)
    grey = frame.rgb.astype(np.float64).mean(-1)
    for decoded, most in ((as_raw, None), (rectified, 0.4)):
        error = np.abs(decoded.rgb.astype(np.float64).mean(-1) - grey)[inside].mean()
        if most is None:
            raw_error = error
        else:
            assert error < most * raw_error
    assert rectified.excluded[rectifier.outside].all()
    depth_error = np.abs(rectified.depth - frame.depth_m)[inside & np.isfinite(rectified.depth)]
    assert np.median(depth_error) < 1e-4
    broken = dict(
        messages,
        camera_info=raw_camera_to_camera_info(
            RawCamera(camera.width, camera.height, camera.k, DISTORTION, distortion_model='fov'),
            stamp_ns=stamp,
            frame_id='left',
        ),
    )
    with pytest.raises(InputError, match='left camera_info: distortion model'):
        decode(broken, Rectifiers())
