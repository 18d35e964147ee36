import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.direct import NeighbourhoodCheck, direct_deformation, reference_points
from tadf_ros.geometry.pinhole import sample_bilinear

INTRINSICS = CameraIntrinsics.pinhole(40, 30, 50.0, 50.0, 19.5, 14.5)


def test_direct_follows_the_tracks_and_refuses_depth_speckles():
    depth = np.full((30, 40), 0.05, np.float32)
    uv = np.array([[10.0, 10.0], [20.0, 15.0], [30.0, 20.0]])
    x_ref = reference_points(uv, depth, INTRINSICS)
    field = np.zeros((30, 40, 2), np.float32)
    field[..., 0] = 2.0
    later = depth + 0.002
    later[15, 22] = 0.15  # a stereo speckle where the second point is tracked to
    delta = direct_deformation(uv, x_ref, sample_bilinear(field, uv), later, INTRINSICS)
    np.testing.assert_allclose(
        delta[0],
        [2.0 * 0.052 / 50 + (10 - 19.5) * 0.002 / 50, (10 - 14.5) * 0.002 / 50, 0.002],
        atol=1e-7,
    )
    assert np.isnan(delta[1]).all() and np.isfinite(delta[2]).all()
    speckled = depth.copy()
    speckled[20, 30] = 0.01
    assert np.isnan(reference_points(uv, speckled, INTRINSICS)[2]).all()


def test_neighbourhood_check_refuses_a_point_that_jumps_alone_and_keeps_smooth_motion():
    rows, cols = np.mgrid[0:10, 0:12]
    uv = np.stack([cols.ravel() * 8.0, rows.ravel() * 8.0], -1)
    smooth = np.stack([uv[:, 0] * 1e-5, 0.002 + 0.0 * uv[:, 0], uv[:, 1] * -2e-5], -1)
    check = NeighbourhoodCheck(uv, 0.003)
    np.testing.assert_array_equal(check(smooth), smooth)  # up to 1.8 mm across the grid
    jumped = smooth.copy()
    jumped[30] = [0.0, 0.0, -0.1]  # onto the background, 100 mm away
    checked = check(jumped)
    assert np.isnan(checked[30]).all()
    assert np.isfinite(np.delete(checked, 30, axis=0)).all()
    isolated = np.full_like(smooth, np.nan)
    isolated[[30, 60, 61]] = smooth[[30, 60, 61]]
    checked = check(isolated)  # 30 has no known neighbour, 60 and 61 only each other
    assert np.isnan(checked[30]).all() and np.isnan(checked[[60, 61]]).all()
    np.testing.assert_array_equal(NeighbourhoodCheck(uv, 0.0)(jumped), jumped)


def test_a_depth_radius_takes_the_millimetre_steps_out_of_direct():
    camera = CameraIntrinsics.pinhole(160, 128, 200.0, 200.0, 79.5, 63.5)
    columns = np.arange(160)[None].repeat(128, axis=0)

    def tilted(shift_px):  # a plane rising 0.1 mm a pixel, moved sideways, stored in whole mm
        return np.round((0.04 + 0.0001 * (columns - shift_px)) * 1000) / 1000

    rows, cols = np.mgrid[20:108:8, 20:140:8]
    uv = np.stack([cols.ravel(), rows.ravel()], -1).astype(float)
    field = np.zeros((128, 160, 2), np.float32)
    field[..., 0] = 3.0
    true_z = 0.04 + 0.0001 * uv[:, 0]  # each point keeps its depth as it moves
    errors = {}
    for radius in (0, 4):
        x_ref = reference_points(uv, tilted(0), camera, depth_radius_px=radius)
        delta = direct_deformation(
            uv, x_ref, sample_bilinear(field, uv), tilted(3), camera, depth_radius_px=radius
        )
        errors[radius] = np.sqrt(((x_ref[:, 2] + delta[:, 2] - true_z) ** 2).mean())
    assert errors[0] > 0.2e-3  # the steps' error, about 1 mm / sqrt(12)
    assert errors[4] < 0.5 * errors[0]
