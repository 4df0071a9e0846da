"""The reference stack's spin about the optical axis: the frame turned by Fourier shears.

The analytic object of ``test_stack`` (a star of 8 lobes, a bore and an off-centre
spot that breaks the 8-fold symmetry), turned by a known angle about its centre.
"""
import numpy as np
import pytest

from estimators.stack import StackEstimator, build_reference, locate, refine
from estimators.stack.covariance import information, linearisation, noise_covariance
from estimators.stack.match import _rotate, rotation_matrix
from estimators.protocol import CalibrationRun, Clicks, InitialGuess

from test_stack import SIZE, _image, _noisy, _scan

CENTRE = (SIZE / 2, SIZE / 2)          # the object's centre in the scan: its spin axis


@pytest.fixture(scope="module")
def spin_reference():
    frames, z = _scan(np.random.default_rng(1))
    return build_reference(frames, z, margin_px=8, spin=True, centre=CENTRE)


def test_three_shears_rotate_a_band_limited_image_exactly():
    """Rotation by 0.3 rad about an off-centre point and a sub-pixel shift, against the
    image evaluated at the moved coordinates: a smooth image (well inside the band) is
    moved to 1e-8 of its peak (found 3e-10; the residue is the FFT's periodic wrap, kept
    20 px from the compared region), also when only some rows are asked for. A shear
    sign, an angle half-swapped or the shift on the wrong pass errs by ~0.01-1."""
    y, x = np.mgrid[0:120, 0:130].astype(float)

    def f(x, y):
        return np.exp(-((x - 60) ** 2 / 200 + (y - 55) ** 2 / 80)) * np.cos(0.2 * x)

    cu, cv, phi, d = 64.0, 58.0, 0.3, (1.3, -0.7)
    X = np.stack([x - cu, y - cv], -1) @ rotation_matrix(phi).T
    expected = f(X[..., 0] + cu + d[0], X[..., 1] + cv + d[1])
    got = _rotate(f(x, y), phi, cu, cv, d)
    assert np.abs(got - expected)[20:100, 20:110].max() < 1e-8
    rows = _rotate(f(x, y), phi, cu, cv, d, rows=slice(20, 100))
    assert np.abs(rows - expected[20:100])[:, 20:110].max() < 1e-8


@pytest.mark.parametrize("z_true, du, dv, phi", [(1.23, 0.3, -0.2, 0.05), (-1.77, 2.6, 1.4, -0.12),
                                                  (0.1, -0.45, 0.05, 0.2)])
def test_a_turned_frame_is_matched_in_spin_depth_and_shift(spin_reference, z_true, du, dv, phi):
    """From spin 0, a frame turned by up to 0.2 rad (11 deg, a quarter of the lobes' period)
    is matched within 4 of its standard errors in each of z, du, dv and phi (a 4-sigma miss:
    1 in 16,000), and those are below 0.05 um, 0.05 px and 0.01 rad (here 0.006-0.03 um,
    0.007-0.024 px, 0.0002-0.003 rad). Without spin the same frames cost 1.8-14 times the
    noise and miss the depth by 0.2-1.5 um."""
    frame = _noisy(_image(z_true, du, dv, phi=phi), np.random.default_rng(11))
    m = refine(spin_reference, frame, locate(spin_reference, frame))
    assert not m.reason and m.converged
    se = np.sqrt(np.diag(m.cov))
    assert se[0] < 0.05 and np.all(se[1:3] < 0.05) and se[3] < 0.01, se
    err = np.array([m.z - z_true, *(m.offset - [du, dv]), m.spin - phi])
    assert np.all(np.abs(err) < 4 * se), (err, se)


def test_without_spin_a_turned_frame_is_flagged_and_with_it_is_not(spin_reference):
    """A frame turned by 0.12 rad: the scan's orientation alone cannot explain it (its cost
    is many times the noise's: flagged); with spin it costs what the noise does (within
    the flag limit)."""
    frames, z = _scan(np.random.default_rng(1))
    frame = _noisy(_image(-1.77, 2.6, 1.4, phi=-0.12), np.random.default_rng(11))
    plain = StackEstimator(margin_px=8, spin=False)
    plain.reference = build_reference(frames, z, margin_px=8)
    e = plain.estimate(frame)
    assert not e.valid and "matching cost" in e.reason and "spin_deg" not in e.extra
    turned = StackEstimator(margin_px=8)
    turned.reference = spin_reference
    e = turned.estimate(frame)
    assert e.valid, e.reason
    assert e.extra["spin_deg"] == pytest.approx(np.degrees(-0.12), abs=4 * e.extra["spin_se_deg"])


def test_95_percent_intervals_cover_the_truth_with_spin(spin_reference):
    """120 frames at random z, shift and spin (+-0.15 rad), each alone (a fresh estimator
    each): each of z, u, v and phi within 1.96 standard errors on 88-99 % (binomial spread
    over 120 frames: 2 %); a flagged frame counts as a miss. Near focus the spin's basin is
    +-0.05 rad: Gauss-Newton from spin 0 alone settles at a wrong depth on a tenth of these
    frames (the binned spin grid, left out, gives 86-90 %)."""
    rng = np.random.default_rng(17)
    est = StackEstimator(margin_px=8)
    est.reference = spin_reference
    hits = []
    for _ in range(120):
        zt, du, dv, ph = rng.uniform(-5, 5), rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-.15, .15)
        est.reset(InitialGuess(None, None))           # every frame a new sequence: searched whole
        e = est.estimate(_noisy(_image(zt, du, dv, phi=ph), rng))
        err = np.array([e.stage_z - zt, *(np.asarray(e.extra["offset_px"]) - [du, dv]),
                        np.radians(e.extra["spin_deg"]) - ph])
        se = np.sqrt(np.diag(np.asarray(e.extra["cov"])))
        se[1:3] = e.extra["offset_se"]
        hits.append((np.abs(err) < 1.96 * se) & e.valid)
    cover = np.mean(hits, axis=0)
    assert np.all((cover >= 0.88) & (cover <= 0.99)), cover


@pytest.mark.parametrize("z", [-3.3, 2.2])
def test_the_spin_covariance_from_projections_is_the_direct_sandwich(spin_reference, z):
    """The (4, 4) covariance from the stored projections equals the sandwich of the residual
    images themselves through the Jacobian with its spin column (float32 residuals:
    1e-5 relative)."""
    ref = spin_reference
    _, J, w = linearisation(ref, z)
    assert J.shape[1] == 4
    A = information(ref, z, J, w)
    Gd = (ref.residuals.astype(float) * w) @ J
    Ainv = np.linalg.inv(A)
    direct = Ainv @ (Gd.T @ Gd / ref.dof) @ Ainv * (ref.noise_level(z) + ref.model_noise(z)) / ref.noise_ratio
    np.testing.assert_allclose(noise_covariance(ref, z), direct, rtol=1e-5, atol=0)


def test_a_spin_ramp_is_followed_from_frame_to_frame():
    """The gear spun 0.06 rad per frame up to 0.6 rad (beyond the half-period of the 8 lobes,
    0.39 rad, where a search from spin 0 would alias): each frame starts from the last
    spin; every frame valid, within 4 standard errors."""
    frames, z = _scan(np.random.default_rng(1))
    est = StackEstimator(margin_px=8)
    est.reference = build_reference(frames, z, margin_px=8, spin=True, centre=CENTRE)
    rng = np.random.default_rng(4)
    for phi in np.arange(0.0, 0.61, 0.06):
        e = est.estimate(_noisy(_image(0.9, 0.4, -0.3, phi=phi), rng))
        assert e.valid, (phi, e.reason)
        assert abs(e.extra["spin_deg"] - np.degrees(phi)) < 4 * e.extra["spin_se_deg"], phi


def test_the_orientation_is_the_registered_one_turned_about_the_optical_axis():
    """With clicks, the orientation is the registration's turned by the spin about the world
    z axis, the position the spin axis's image: the model's features projected with the
    estimate lie where the scan's projected features land when turned by the estimated spin
    about the origin and moved with it (an identity: to 1e-6 px), and the estimated spin is
    the frame's (0.1 rad, within 4 standard errors). The opposite sense of turn (planted)
    misplaces the features by up to 2 sin(0.1) times their radius, ~10 px."""
    from scenes.camera import Camera, Microscope, pixel_to_world_xy, project
    from scenes.gear import build_gear
    rng = np.random.default_rng(9)
    frames, z = _scan(rng)
    model, mic = build_gear(), Microscope(camera=Camera(width=SIZE, height=SIZE))
    names = model.feature_names[::5]
    R = np.eye(3)
    t = np.array([*pixel_to_world_xy(np.array(CENTRE), mic), 0.0])     # the origin on the star's axis
    uv = project(model.feature_points[model.feature_index(names)], R, t, mic)
    est = StackEstimator(margin_px=8)
    est.calibrate(CalibrationRun(frames, z, mic, model, Clicks(names, uv + rng.normal(0, 0.2, uv.shape))))
    est.reset(InitialGuess(mic, model))
    e = est.estimate(_noisy(_image(0.7, 0.0, 0.0, phi=0.1), rng))
    assert e.valid, e.reason
    assert np.linalg.det(e.R) == pytest.approx(1.0)
    X = model.feature_points
    t_est = np.array([*pixel_to_world_xy(e.uv, mic), 0.0])
    got = project(X, e.R, t_est, mic)
    scan = project(X, est.R_scan, t, mic)
    origin = project(np.zeros((1, 3)), est.R_scan, t, mic)[0]
    want = e.uv + (scan - origin) @ rotation_matrix(np.radians(e.extra["spin_deg"])).T
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert abs(e.extra["spin_deg"] - np.degrees(0.1)) < 4 * e.extra["spin_se_deg"]
