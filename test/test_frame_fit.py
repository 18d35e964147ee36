"""The live fit against analytic scenes: each failure class of the observations (a bad track, a
dragged patch beside an instrument, a moving depth hole, a highlight, a frame without depth)
leaves the estimate near the truth where `direct` is thrown off or has nothing."""

import numpy as np
import pytest
from scipy.interpolate import griddata

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.direct import direct_deformation, reference_points
from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.frame_fit import FitResult, FrameFitter
from tadf_ros.geometry.instrument_tips import instrument_tips
from tadf_ros.geometry.pinhole import nearest_pixel, project, regular_query_grid, sample_bilinear
from tadf_ros.geometry.track_field import DenseTrackField
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.pipeline.session_config import SessionConfig

WIDTH, HEIGHT = 160, 128
INTRINSICS = CameraIntrinsics.pinhole(WIDTH, HEIGHT, 140.0, 140.0, 79.5, 63.5)
STRIDE = 8


def _reference_depth() -> np.ndarray:
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    return (0.075 + 0.01 * (u - 80) / 160 + 0.002 * np.sin(u / 25) * np.cos(v / 20)).astype(
        np.float32
    )


def _motion(points: np.ndarray, amount: float) -> np.ndarray:
    """A smooth 3D displacement (m) of reference points: a lateral shift, a bulge in depth."""
    x, y = points[:, 0], points[:, 1]
    bulge = np.exp(-((x - 0.005) ** 2 + y**2) / (2 * 0.015**2))
    return amount * np.stack([0.4 + 0.1 * bulge, -0.2 + 0 * x, -0.6 * bulge], 1)


def _frame(amount: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P̂_t (H, W, 2), depth of frame t (H, W), true Δx of the query points (N, 3))."""
    depth = _reference_depth().astype(np.float64)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    pixels = np.stack([u.ravel(), v.ravel()], 1)
    x_ref = reference_points(pixels, depth.astype(np.float32), INTRINSICS)
    moved = x_ref + _motion(x_ref, amount)
    tracked = project(moved, INTRINSICS)
    field = (tracked - pixels).reshape(HEIGHT, WIDTH, 2).astype(np.float32)
    depth_t = griddata(tracked, moved[:, 2], (u, v), method='linear').astype(np.float32)
    uv = regular_query_grid(WIDTH, HEIGHT, STRIDE)
    x_query = reference_points(uv, depth.astype(np.float32), INTRINSICS)
    return field, depth_t, _motion(x_query, amount)


@pytest.fixture(scope='module')
def scene():
    uv = regular_query_grid(WIDTH, HEIGHT, STRIDE)
    depth = _reference_depth()
    x_ref = reference_points(uv, depth, INTRINSICS)
    frames = [_frame(amount) for amount in (0.0, 0.001, 0.002, 0.003)]
    return uv, depth, x_ref, frames


def _fitter(scene, x_ref=None) -> FrameFitter:
    uv, depth, reference, _ = scene
    return FrameFitter(
        uv,
        reference if x_ref is None else x_ref,
        np.zeros(len(uv), bool),
        INTRINSICS,
        FitConfig(node_columns=11),
    )


def _fit(fitter: FrameFitter, field: np.ndarray, *rest) -> FitResult:
    """The fit of frame t from its dense P̂_t (H, W, 2)."""
    return fitter.fit(sample_bilinear(field, fitter.uv), *rest)


def _errors(delta: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(delta - truth, axis=1)


def _warm(fitter: FrameFitter, frames, upto: int) -> None:
    for field, depth, _ in frames[:upto]:
        _fit(fitter, field, depth)


def _inside(uv: np.ndarray) -> np.ndarray:
    """Points away from the border (the motion moves those on it out of the image)."""
    return (uv[:, 0] > 8) & (uv[:, 0] < WIDTH - 8) & (uv[:, 1] > 8) & (uv[:, 1] < HEIGHT - 8)


def _near(uv: np.ndarray, centre: tuple[float, float], radius: float) -> np.ndarray:
    return np.linalg.norm(uv - np.array(centre), axis=1) <= radius


def _holed_reference(scene) -> tuple[np.ndarray, np.ndarray]:
    """The reference points with a 40 px hole in their depth (NaN), and the hole's points."""
    uv, _, x_ref, _ = scene
    missing = _near(uv, (80, 64), 20)
    holed = x_ref.copy()
    holed[missing] = np.nan
    return holed, missing


def _depth_hole(depth_t: np.ndarray) -> np.ndarray:
    """(H, W) the pixels of a frame's depth around the reference hole (60 px across)."""
    v, u = np.mgrid[0 : depth_t.shape[0], 0 : depth_t.shape[1]]
    return np.hypot(u - 80, v - 64) <= 30


def _edge_stated_as_poor(scene, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``reference`` with the points of the band u 24-40 px 3 mm too deep, a stated depth error
    of 5 mm over them (0.1 mm elsewhere), and the band's points: stereo's matches at the edge
    of the strip its right camera does not see."""
    uv, depth, _, _ = scene
    edge = (uv[:, 0] >= 24) & (uv[:, 0] < 40)
    wrong = reference.copy()
    wrong[edge] = reference_points(uv[edge], depth + 0.003, INTRINSICS)
    stated = np.full(depth.shape, 1e-4, np.float32)
    stated[:, 20:44] = 0.005
    return wrong, stated, edge


def test_clean_observations_give_the_motion_everywhere(scene):
    uv, _, _, frames = scene
    fitter = _fitter(scene)
    _warm(fitter, frames, 3)
    field, depth, truth = frames[3]
    result = _fit(fitter, field, depth)
    inside = _inside(uv)
    # measured: median 0.05 mm, 95th percentile 0.26 mm (the membrane flattens the bulge's
    # peak) of a motion of 1.3-3 mm
    assert np.isfinite(result.delta).all()
    assert np.median(_errors(result.delta, truth)[inside]) < 0.1e-3
    assert np.percentile(_errors(result.delta, truth)[inside], 95) < 0.4e-3


def test_a_bad_track_does_not_move_its_neighbours(scene):
    uv, _, x_ref, frames = scene
    field, depth, truth = frames[3]
    bad = field.copy()
    centre = (uv[40, 0], uv[40, 1])
    u0, v0 = int(centre[0]), int(centre[1])
    bad[v0 - 2 : v0 + 3, u0 - 2 : u0 + 3] += np.float32([12.0, -9.0])
    fitter = _fitter(scene)
    _warm(fitter, frames, 3)
    result = _fit(fitter, bad, depth)
    direct = direct_deformation(uv, x_ref, sample_bilinear(bad, uv), depth, INTRINSICS)
    assert _errors(direct, truth)[40] > 2e-3  # the bad track throws direct off
    assert _errors(result.delta, truth)[40] < 0.3e-3
    around = _near(uv, centre, 3 * STRIDE)
    assert _errors(result.delta, truth)[around].max() < 0.3e-3
    assert not result.observed[40] and result.observed[around & ~_near(uv, centre, 1)].all()


def test_tracks_dragged_beside_an_instrument_are_outvoted(scene):
    uv, _, x_ref, frames = scene
    field, depth, truth = frames[3]
    excluded = np.zeros((HEIGHT, WIDTH), bool)
    excluded[100:, 40:100] = True  # the instrument, at the lower border
    dragged = field.copy()
    dragged[84:100, 40:100] += np.float32([6.0, 0.0])  # the tissue beside it "moves with it"
    fitter = _fitter(scene)
    _warm(fitter, frames, 3)
    result = _fit(fitter, dragged, depth, excluded)
    beside = (uv[:, 1] >= 84) & (uv[:, 1] < 100) & (uv[:, 0] >= 40) & (uv[:, 0] < 100)
    direct = direct_deformation(
        uv, x_ref, sample_bilinear(dragged, uv), depth, INTRINSICS, excluded
    )
    assert np.nanmedian(_errors(direct, truth)[beside]) > 2e-3
    assert np.percentile(_errors(result.delta, truth)[beside], 95) < 0.5e-3


def test_tissue_hidden_at_an_instrument_tip_is_not_trusted(scene):
    """An instrument over the right border, its tip at u = 90, pulls the tissue under its
    tip 3 mm toward the camera, which no observation shows: the fit cannot know it, and its
    sigma says so there (the error within 3 sigma), not under the shaft, where the hidden
    tissue lies still."""
    uv, _, _, frames = scene
    excluded = np.zeros((HEIGHT, WIDTH), bool)
    excluded[52:77, 90:] = True
    fitter = _fitter(scene)
    for field, depth, _ in frames[:3]:
        _fit(fitter, field, depth, excluded)
    field, depth, truth = frames[3]
    tent = 3e-3 * np.exp(-0.5 * (np.linalg.norm(uv - [96.0, 64.0], axis=1) / 6.0) ** 2)
    truth = truth - tent[:, None] * np.array([0.0, 0.0, 1.0])
    result = _fit(fitter, field, depth, excluded)
    errors = _errors(result.delta, truth)
    at_tip = _near(uv, (96, 64), 8)
    under_shaft = (uv[:, 0] >= 136) & (uv[:, 1] >= 60) & (uv[:, 1] <= 68)
    assert at_tip.sum() >= 3 and under_shaft.sum() >= 3
    assert errors[at_tip].max() > 1.5e-3  # what the fit does not see
    assert (errors[at_tip] < 3 * result.sigma[at_tip]).all()
    assert np.median(result.sigma[under_shaft]) < 0.3e-3
    assert np.median(result.sigma[~_near(uv, (96, 64), 40)]) < 0.2e-3


@pytest.mark.parametrize('distance_m', [0.05, 0.1])
def test_how_far_behind_a_tip_hidden_tissue_is_untrusted_is_millimetres_of_tissue(distance_m):
    """A jaw's pull spreads over millimetres of tissue whatever the camera's distance: hidden
    tissue under the shaft 6 mm behind the tip is not trusted, 25 mm behind it is, seen from 5
    or from 10 cm (a reach in grid spacings covered 17 mm of tissue from 10 cm)."""
    uv = regular_query_grid(WIDTH, HEIGHT, STRIDE)
    depth = np.full((HEIGHT, WIDTH), distance_m, np.float32)
    x_ref = reference_points(uv, depth, INTRINSICS)
    mm_per_px = distance_m / INTRINSICS.fx * 1e3
    row, tip_u = 67, 80
    half_width = int(round(8 / mm_per_px))  # an 8 mm shaft over the right border
    excluded = np.zeros((HEIGHT, WIDTH), bool)
    excluded[row - half_width : row + half_width + 1, tip_u:] = True
    fitter = FrameFitter(uv, x_ref, np.zeros(len(uv), bool), INTRINSICS, FitConfig(node_columns=11))
    still = np.zeros((HEIGHT, WIDTH, 2), np.float32)
    for _ in range(3):
        result = _fit(fitter, still, depth, excluded)
    on_row = np.flatnonzero(uv[:, 1] == row)

    def behind_tip(mm: float) -> float:
        point = on_row[np.argmin(np.abs(uv[on_row, 0] - (tip_u + mm / mm_per_px)))]
        return float(result.sigma[point])

    assert behind_tip(6) > 1.0e-3
    assert behind_tip(25) < 0.3e-3


def test_an_instrument_tip_is_its_end_away_from_the_border():
    excluded = np.zeros((HEIGHT, WIDTH), bool)
    excluded[52:77, 90:] = True  # over the right border
    excluded[10:20, 10:20] = True  # a highlight inside the image: no tip
    tips = instrument_tips(excluded)
    assert tips.shape == (1, 2)
    assert abs(tips[0, 0] - 90) <= 4 and abs(tips[0, 1] - 64) <= 13
    assert instrument_tips(np.zeros((HEIGHT, WIDTH), bool)).shape == (0, 2)


@pytest.mark.parametrize('hole', ['moving_depth_hole', 'highlight'])
def test_points_without_depth_or_with_wrong_depth_follow_their_neighbours(scene, hole):
    uv, _, x_ref, frames = scene
    fitter = _fitter(scene)
    for index, (field, depth, _) in enumerate(frames):
        damaged = depth.copy()
        u0 = 30 + 25 * index  # the hole moves across the image
        region = (slice(40, 72), slice(u0, u0 + 32))
        if hole == 'moving_depth_hole':
            damaged[region] = np.nan
        else:  # a specular highlight: depth 4 mm short, tracks lost there
            damaged[region] -= 0.004
            field = field.copy()
            field[region] = np.nan
        result = _fit(fitter, field, damaged)
    truth = frames[-1][2]
    inside = (uv[:, 0] >= u0) & (uv[:, 0] < u0 + 32) & (uv[:, 1] >= 40) & (uv[:, 1] < 72)
    assert inside.sum() >= 12 and np.isfinite(result.delta[inside]).all()
    assert np.percentile(_errors(result.delta, truth)[inside], 95) < 0.4e-3
    if hole == 'moving_depth_hole':
        direct = direct_deformation(uv, x_ref, sample_bilinear(field, uv), damaged, INTRINSICS)
        assert not np.isfinite(direct[inside]).any()
    # the points without their own observation are trusted less than those with
    outside = ~_near(uv, (u0 + 16, 56), 40)
    assert np.median(result.sigma[inside]) > 1.5 * np.median(result.sigma[outside])


def _session_frame(index: int, depth: np.ndarray, field: np.ndarray) -> InputFrame:
    """Frame ``index`` of the scene for a DeformationSession (one second apart, no tool)."""
    return InputFrame(
        stamp_ns=10**9 * (index + 1),
        frame_id='camera',
        rgb=np.zeros((HEIGHT, WIDTH, 3), np.uint8),
        excluded=np.zeros((HEIGHT, WIDTH), bool),
        intrinsics=INTRINSICS,
        depth_m=depth,
        displacement=DenseTrackField(field),
    )


def test_a_frame_without_depth_is_estimated_from_its_tracks(scene):
    uv, _, _, frames = scene
    fitter = _fitter(scene)
    _warm(fitter, frames, 3)
    field, depth, truth = frames[3]
    result = _fit(fitter, field, np.full_like(depth, np.nan))
    assert np.isfinite(result.delta).all()
    previous = frames[2][2]
    depth_step = np.abs(truth[:, 2] - previous[:, 2]).max()  # what only depth could tell
    inside = _inside(uv)
    assert np.median(_errors(result.delta, truth)[inside]) < depth_step + 0.05e-3


def test_reference_points_without_depth_start_on_the_fitted_surface(scene):
    uv, depth, x_ref, frames = scene
    holed, missing = _holed_reference(scene)
    fitter = _fitter(scene, holed)
    # a 40 px hole in a surface with 2 mm bumps
    assert np.abs(fitter.x_ref[missing, 2] - x_ref[missing, 2]).max() < 1e-3
    _warm(fitter, frames, 3)
    field, depth_t, truth = frames[3]
    result = _fit(fitter, field, depth_t)
    assert np.percentile(_errors(result.delta, truth)[missing], 95) < 0.8e-3  # measured 0.47


def test_a_strip_without_depth_continues_the_surface_and_poor_depth_does_not_bend_it(scene):
    """The strip beside the image border that a stereo pair's right camera does not see: its
    points continue the measured surface's slope, and depths beside it that state a large
    error (stereo's matches whose windows reach past the right image) weigh little."""
    uv, depth, x_ref, _ = scene
    strip = uv[:, 0] < 24
    holed = x_ref.copy()
    holed[strip] = np.nan

    def strip_rms(reference: np.ndarray, depth_error_m: np.ndarray | None = None) -> float:
        fitter = FrameFitter(
            uv,
            reference,
            np.zeros(len(uv), bool),
            INTRINSICS,
            FitConfig(node_columns=11),
            depth_error_m,
        )
        return float(np.sqrt(np.mean((fitter.x_ref[strip, 2] - x_ref[strip, 2]) ** 2)))

    # a 24 px strip of a surface tilted 1.5 mm across it, with 2 mm bumps; flattened it was
    # 1.22 mm off (RMS), continued 0.57
    assert strip_rms(holed) < 0.8e-3
    wrong, stated, _ = _edge_stated_as_poor(scene, holed)
    # 3.97 mm off when the wrong depths counted as much as the others, 0.99 weighed
    assert strip_rms(wrong, stated) < 1.5e-3


def test_a_depth_stated_as_poor_leans_on_its_neighbours_surface_in_the_canonical_position(scene):
    """Reference depths 3 mm off that state a 5 mm error: the published canonical position
    takes them near the surface their neighbours measured; well measured points keep theirs."""
    uv, depth, x_ref, frames = scene
    wrong, stated, edge = _edge_stated_as_poor(scene, x_ref)
    fitter = FrameFitter(
        uv, wrong, np.zeros(len(uv), bool), INTRINSICS, FitConfig(node_columns=11), stated
    )
    _warm(fitter, frames, 4)
    canonical = fitter.canonical
    off = np.abs(canonical[:, 2] - x_ref[:, 2])
    assert np.abs(fitter.x_ref[edge, 2] - x_ref[edge, 2]).min() > 2.5e-3  # the fit's own mean
    assert np.sqrt(np.mean(off[edge] ** 2)) < 1e-3  # 0.36 mm
    assert np.sqrt(np.mean(off[~edge & _inside(uv)] ** 2)) < 0.2e-3  # 0.04 mm


def test_a_first_measurement_stated_as_poor_does_not_move_an_unmeasured_point_far(scene):
    """A point without reference depth whose first measurement is a stereo mismatch metres
    away (and states so): it stays on its completed surface; good measurements then move it."""
    uv, depth, x_ref, frames = scene
    holed, missing = _holed_reference(scene)
    fitter = _fitter(scene, holed)
    field, depth_t, _ = frames[1]
    hole = _depth_hole(depth_t)
    stated = np.where(hole, 4.0, 1e-4).astype(np.float32)
    _fit(fitter, field, np.where(hole, 1.6, depth_t).astype(np.float32), None, stated)
    # taken as it was, it put them 1.5 m off
    assert np.abs(fitter.x_ref[missing, 2] - x_ref[missing, 2]).max() < 2e-3
    for field, depth_t, _ in frames[2:]:
        _fit(fitter, field, depth_t)
    assert np.abs(fitter.x_ref[missing, 2] - x_ref[missing, 2]).max() < 1e-3


def test_a_canonical_depth_no_frame_measured_gets_a_larger_sigma(scene):
    """A point whose depth neither the reference nor any frame since measured sits on an
    extrapolated surface: its sigma says so; after a frame has measured it, it no longer does."""
    uv, depth, x_ref, frames = scene
    holed, missing = _holed_reference(scene)
    fitter = _fitter(scene, holed)
    field, depth_t, _ = frames[1]
    hole = _depth_hole(depth_t)
    hidden = _fit(fitter, field, np.where(hole, np.nan, depth_t))
    assert np.min(hidden.sigma[missing]) > 0.4e-3
    assert np.median(hidden.sigma[~missing]) < 0.2e-3
    _fit(fitter, *frames[2][:2])  # measures them: their sigma drops from the next frame on
    seen = _fit(fitter, *frames[3][:2])
    assert np.median(seen.sigma[missing]) < 0.5e-3  # 0.23 mm


def test_sigma_follows_the_bend_of_the_motion_not_its_slope(scene):
    """A smooth field reproduces a steep slope exactly; what it rounds is a sharp bend. A
    motion toward the camera that grows 4 mm across the image gets the sigma of still tissue;
    a 4 mm tent (tissue pulled by a grasp) gets a larger one at its apex."""
    uv, depth, x_ref, _ = scene
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    pixels = np.stack([u.ravel(), v.ravel()], 1)
    dense_ref = reference_points(pixels, depth, INTRINSICS)

    def sigma(motion) -> np.ndarray:
        moved = dense_ref + motion(dense_ref)
        tracked = project(moved, INTRINSICS)
        field = (tracked - pixels).reshape(HEIGHT, WIDTH, 2).astype(np.float32)
        depth_t = griddata(tracked, moved[:, 2], (u, v), method='linear').astype(np.float32)
        return _fit(_fitter(scene), field, depth_t).sigma

    def ramp(points):
        return np.column_stack([0 * points[:, :2], -0.002 - 0.002 * points[:, 0] / 0.03])

    def tent(points):
        r2 = (points[:, 0] - 0.005) ** 2 + points[:, 1] ** 2
        return np.column_stack([0 * points[:, :2], -0.004 * np.exp(-r2 / (2 * 0.003**2))])

    inside = _inside(uv)
    still = np.median(sigma(lambda points: 0 * points)[inside])
    # 0.023 against 0.020 mm still (a term of the slope gave it 0.29)
    assert np.median(sigma(ramp)[inside]) < 2 * still
    apex = np.argmin(np.linalg.norm(x_ref[:, :2] - [0.005, 0.0], axis=1))
    assert sigma(tent)[apex] > 3 * still  # 0.36 mm


def test_a_strip_without_depth_is_less_sure_where_the_surface_continued_into_it_is_steep():
    """The strip's depth continues the measured surface's slope (a thin plate); where that
    slope is steep, a surface that levels off instead would put it millimetres elsewhere, and
    sigma says that neither is known."""
    uv = regular_query_grid(WIDTH, HEIGHT, STRIDE)
    strip = uv[:, 0] < 24
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)

    def strip_sigma(slope_m_per_px: float) -> float:
        depth = (0.075 + slope_m_per_px * (u - 80)).astype(np.float32)
        x_ref = reference_points(uv, depth, INTRINSICS)
        x_ref[strip] = np.nan
        fitter = FrameFitter(
            uv, x_ref, np.zeros(len(uv), bool), INTRINSICS, FitConfig(node_columns=11)
        )
        unseen = np.where(u < 24, np.nan, depth).astype(np.float32)
        result = _fit(fitter, np.zeros((HEIGHT, WIDTH, 2), np.float32), unseen)
        return float(np.median(result.sigma[strip]))

    level, steep = strip_sigma(0.0), strip_sigma(2e-4)  # flat; 32 mm across the image
    assert 0.3e-3 < level < 0.7e-3  # 0.45 mm: the strip's own term
    assert steep > 1.5 * level  # 3.96 mm (without the spread: 0.45, as level)


def test_the_session_goes_on_through_a_frame_without_depth(scene):
    uv, depth, _, frames = scene
    session = DeformationSession(SessionConfig(model_enabled=False, points_stride_px=STRIDE), print)
    estimates = []
    for index, (field, depth_t, _) in enumerate(frames):
        if index == 2:
            depth_t = np.full_like(depth_t, np.nan)
        frame = _session_frame(index, depth if index == 0 else depth_t, field)
        estimates.append(session.step(frame))
    assert session.frames_without_depth == 1
    assert [e.source for e in estimates] == ['fit'] * 4
    assert np.isfinite(estimates[2].delta).all() and np.isfinite(estimates[2].sigma).all()
    assert estimates[3].model_parts == ()
    column, row = nearest_pixel(session.reference.uv, WIDTH, HEIGHT)
    np.testing.assert_allclose(session.reference.x_ref[:, 2], depth[row, column], atol=1e-3)


@pytest.fixture(scope='module')
def whole_millimetre_frames():
    """The scene moving through 4 mm, its depth in whole millimetres."""
    return [
        (field, np.rint(depth * 1000) / 1000, motion)
        for field, depth, motion in (_frame(amount) for amount in np.linspace(0.0, 0.004, 10))
    ]


def test_whole_millimetre_depth_fused_over_frames_comes_closer_to_the_surface(
    scene, whole_millimetre_frames
):
    """Depth in whole mm (EndoNeRF, 16UC1 drivers) puts the reference points up to 0.5 mm
    off; the tissue moving through the steps, each frame's depth taken back through its
    displacement averages the steps away."""
    uv, _, truth, _ = scene
    quantised = whole_millimetre_frames
    reference = reference_points(uv, quantised[0][1].astype(np.float32), INTRINSICS)
    inside = _inside(uv)

    def canonical_error(fusion_frames: int) -> tuple[float, float]:
        fitter = FrameFitter(
            uv,
            reference,
            np.zeros(len(uv), bool),
            INTRINSICS,
            FitConfig(node_columns=11, fusion_frames=fusion_frames),
        )
        errors = []
        for field, depth, motion in quantised:
            result = _fit(fitter, field, depth)
            errors.append(_errors(fitter.x_ref + result.delta, truth + motion)[inside])
        rmse = float(np.sqrt(np.mean(_errors(fitter.x_ref, truth)[inside] ** 2)))
        return rmse, float(np.sqrt(np.mean(np.concatenate(errors[-4:]) ** 2)))

    measured = float(np.sqrt(np.mean(_errors(reference, truth)[inside] ** 2)))
    kept, kept_published = canonical_error(0)
    fused, fused_published = canonical_error(30)
    assert kept == pytest.approx(measured)  # without fusion the reference stays as measured
    assert measured > 1.5e-4  # the steps are there
    assert fused < 0.6 * measured, (fused, measured)
    assert fused_published < 0.7 * kept_published, (fused_published, kept_published)


def test_the_depth_mesh_follows_the_fused_surface(scene, whole_millimetre_frames):
    """The depth-map mesh moves with the fit's canonical surface: along the rays it was built
    on, to the depth its nearest points now have (`bench/bench_fit.py` measures what that
    gains on phantoms: the whole-millimetre terraces go)."""
    uv, _, truth, _ = scene
    session = DeformationSession(SessionConfig(model_enabled=False, points_stride_px=STRIDE), print)
    for index, (field, depth, _) in enumerate(whole_millimetre_frames):
        session.step(_session_frame(index, depth.astype(np.float32), field))
    mesh, fitter = session.reference.mesh, session.reference.fitter
    np.testing.assert_allclose(
        project(mesh.vertices, INTRINSICS), project(mesh.built_vertices, INTRINSICS), atol=1e-6
    )
    moved = np.abs(mesh.vertices[:, 2] - mesh.built_vertices[:, 2])
    assert np.median(moved) > 5e-5  # it followed the fusion
    # each vertex is where the canonical points around it are
    pixels = project(mesh.vertices, INTRINSICS)
    near = np.linalg.norm(pixels[:, None] - uv[None], axis=-1) < STRIDE
    nearest_depths = np.where(near, fitter.x_ref[None, :, 2], np.nan)
    inside = near.any(axis=1)
    low, high = np.nanmin(nearest_depths[inside], 1), np.nanmax(nearest_depths[inside], 1)
    z = mesh.vertices[inside, 2]
    assert ((z >= low - 1e-9) & (z <= high + 1e-9)).mean() > 0.9
