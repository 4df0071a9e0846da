"""The reference-stack estimator on an analytic object whose image is known at every z.

The object (``_image``), gear-like: a star outline (8 lobes, radius 40 +- 6 px)
whose edge contrast changes sign through focus (tanh z: the sign of defocus is
in the image, as for a phase object) and widens with defocus; a bore circle
of 12 px in focus 2 um higher, and an off-centre spot that breaks the
symmetry; on a background of 1000 DN. Noise: var = a + b * I (read + shot
noise), optionally blurred (spatially correlated, as Monte Carlo noise under
the PSF). Every expected value is computed from this closed form.
"""
import numpy as np
import pytest
from scipy import ndimage

from estimators.stack import StackEstimator, UniformCubicBasis, build_reference, locate, refine
from estimators.protocol import InitialGuess
from estimators.stack.covariance import noise_covariance

SIZE = 144
BG = 1000.0
NOISE = (20.0, 0.1)           # DN^2: read noise variance, shot-noise slope (sd ~11 DN, as the renders)


def _edge(dist, z):
    """An edge's profile at signed distance ``dist`` (px) and defocus z (um)."""
    s = np.sqrt(1.2 ** 2 + (0.5 * z) ** 2)
    return np.tanh(z / 2.0) * np.exp(-dist ** 2 / (2 * s ** 2)) * 1.2 / s - 0.15 * np.exp(
        -dist ** 2 / (2 * (2 * s) ** 2))


def _image(z, du=0.0, dv=0.0, size=SIZE, phi=0.0):
    """The object at defocus z, its centre at (size/2 + du, size/2 + dv), turned by phi
    (rad, counter-clockwise in (u, v)) about its centre."""
    y, x = np.mgrid[0:size, 0:size].astype(float)
    cx, cy = size / 2 + du, size / 2 + dv
    r, th = np.hypot(x - cx, y - cy), np.arctan2(y - cy, x - cx) - phi
    star = 0.3 * _edge(r - (40 + 6 * np.cos(8 * th)), z)
    bore = 0.2 * _edge(r - 12, z - 2.0)
    su, sv = np.cos(phi) * 20 + np.sin(phi) * 9, np.sin(phi) * 20 - np.cos(phi) * 9
    spot = 0.2 * np.exp(-z ** 2 / 30.0) * np.exp(-((x - cx - su) ** 2 + (y - cy - sv) ** 2) / (2 * 2.0 ** 2))
    return BG * (1 + star + bore + spot)


def _noisy(img, rng, corr_px=0.0):
    n = rng.standard_normal(img.shape)
    if corr_px:
        n = ndimage.gaussian_filter(n, corr_px)
        n /= n.std()
    return img + n * np.sqrt(NOISE[0] + NOISE[1] * img)


def _scan(rng, step=0.5, lo=-6.0, hi=6.0, corr_px=0.0):
    up = np.arange(lo, hi + 1e-9, step)
    z = np.concatenate([up, up[::-1]])
    return np.stack([_noisy(_image(zz), rng, corr_px) for zz in z]), z


@pytest.fixture(scope="module")
def reference():
    frames, z = _scan(np.random.default_rng(1))
    return build_reference(frames, z, margin_px=8)


def test_basis_sums_to_one_and_its_derivatives_are_the_finite_differences():
    b = UniformCubicBasis(z0=-2.0, h=0.5, n=8)
    z = np.linspace(-2, 2, 101)
    np.testing.assert_allclose(b.values(z).sum(1), 1.0, atol=1e-12)       # partition of unity
    np.testing.assert_allclose(b.values(z, 1).sum(1), 0.0, atol=1e-9)
    eps = 1e-5                          # central differences: error O(eps^2) ~ 1e-10 of O(1) terms
    zi = z[1:-1] + 0.013                # off the knots, where the 2nd derivative has its kinks
    np.testing.assert_allclose(b.values(zi, 1), (b.values(zi + eps) - b.values(zi - eps)) / (2 * eps),
                               atol=1e-6)
    np.testing.assert_allclose(b.values(zi, 2), (b.values(zi + eps, 1) - b.values(zi - eps, 1)) / (2 * eps),
                               atol=1e-4)
    j, w = b.local(0.3)
    np.testing.assert_array_equal(b.values(0.3)[0, j:j + 4], w)
    assert np.count_nonzero(b.values(0.3)) == 4
    with pytest.raises(ValueError, match="h must"):
        UniformCubicBasis(0.0, 0.0, 3)


def test_reference_measures_the_scan_noise_and_keeps_the_object_box(reference):
    a, b = reference.noise
    # 2 x 49 frames of 96 x 96 pixels: the fitted line is known to ~2 %; 15 % leaves room for
    # the bins' median-to-mean scaling, which is exact only for Gaussian noise
    assert b == pytest.approx(NOISE[1], rel=0.15)
    assert a + b * BG == pytest.approx(NOISE[0] + NOISE[1] * BG, rel=0.05)
    assert reference.noise_ratio == pytest.approx(1.0, abs=0.1)
    r0, r1, c0, c1 = reference.box
    # the star's tips at 46 px + their blur, plus the 8 px margin, inside the 144 px frame
    assert r0 <= SIZE / 2 - 46 and r1 >= SIZE / 2 + 46 and c0 <= SIZE / 2 - 46 and c1 >= SIZE / 2 + 46
    assert reference.dof == 2 * 25 - 25          # two frames per position, one natural spline


def test_reference_refuses_a_scan_without_range_or_residuals():
    f = np.ones((10, 8, 8))
    with pytest.raises(ValueError, match="spans no range"):
        build_reference(f, np.zeros(10))
    with pytest.raises(ValueError, match="cannot fit"):
        build_reference(f[:5], np.arange(5.0))          # one frame per position: no residuals
    with pytest.raises(ValueError, match="10 entries for 9"):
        build_reference(f[:9], np.arange(10.0))


@pytest.mark.parametrize("z_true, du, dv", [(1.23, 0.3, -0.2), (-1.77, 2.6, 1.4), (0.1, -0.45, 0.05)])
def test_frame_between_knots_is_matched_in_depth_and_shift(reference, z_true, du, dv):
    """Both signs of defocus and a shift beyond a pixel, at a z between the knots (0.5 um
    apart), one noisy frame: within 4 of its own standard errors (a 4-sigma miss has odds
    of 1 in 16,000), and those below 0.05 um and 0.03 px (here 0.005-0.03 um and
    0.008-0.02 px). A nearest-knot match would be off by 0.1-0.27 um, the wrong side of
    focus by 2 |z|, an integer shift by 0.3-0.45 px."""
    frame = _noisy(_image(z_true, du, dv), np.random.default_rng(11))
    off = locate(reference, frame)
    np.testing.assert_allclose(off, [du, dv], atol=1.0)
    m = refine(reference, frame, off)                  # from the knot nearest the frame there
    assert not m.reason
    se = np.sqrt(np.diag(m.cov))
    assert se[0] < 0.05 and np.all(se[1:] < 0.03), se
    assert abs(m.z - z_true) < 4 * se[0]
    assert np.all(np.abs(m.offset - [du, dv]) < 4 * se[1:])


def test_the_stack_noise_does_not_pull_estimates_between_its_positions(reference):
    """An interpolating model is less noisy between the scan's positions than at them; a raw
    squared difference prefers those midpoints (on the rendered global scan by up to 0.07 um,
    periodic in the knot phase). Mean error over 40 frames at a quarter and three quarters of
    a knot interval: each mean's standard error ~0.002 um; the pull left uncorrected is
    ~0.02 um here, 0.01 um is between."""
    rng = np.random.default_rng(5)
    est = StackEstimator(margin_px=8)
    est.reference = reference
    for phase, sign in ((0.25, -1), (0.75, 1)):
        errs = [est.estimate(_noisy(_image(1.0 + 0.5 * phase), rng)).stage_z - (1.0 + 0.5 * phase)
                for _ in range(40)]
        assert abs(np.mean(errs)) < 0.01, (phase, np.mean(errs))


@pytest.mark.parametrize("corr_px", [0.0, 1.2])
def test_95_percent_intervals_cover_the_truth(corr_px):
    """Coverage of the 95 % intervals of z and u over 150 noisy frames at random depths and
    shifts, white and spatially correlated noise (blurred over 1.2 px, as the PSF blurs Monte
    Carlo noise). Binomial spread of the coverage over 150 frames: 1.8 %; the window 88-99 %
    takes 3.5 of them below. A frame the matcher flags (no convergence within its standard
    errors) is counted as a miss; at most 3 % may be flagged."""
    rng = np.random.default_rng(7 + int(10 * corr_px))
    frames, z = _scan(rng, corr_px=corr_px)
    ref = build_reference(frames, z, margin_px=8)
    est = StackEstimator(margin_px=8)
    est.reference = ref
    hits_z, hits_u, flagged = [], [], []
    for _ in range(150):
        zt, du, dv = rng.uniform(-5, 5), rng.uniform(-3, 3), rng.uniform(-3, 3)
        e = est.estimate(_noisy(_image(zt, du, dv), rng, corr_px))
        flagged.append(not e.valid)
        hits_z.append(e.valid and abs(e.stage_z - zt) < 1.96 * e.extra["stage_z_se"])
        hits_u.append(e.valid and abs(e.extra["offset_px"][0] - du) < 1.96 * e.extra["offset_se"][0])
    assert np.mean(flagged) <= 0.03, np.mean(flagged)
    assert 0.88 <= np.mean(hits_z) <= 0.99, np.mean(hits_z)
    assert 0.88 <= np.mean(hits_u) <= 0.99, np.mean(hits_u)


def test_covariance_from_projections_is_the_direct_sandwich(reference):
    """The reference's stored projections give the same sandwich as the residual images
    themselves through the Jacobian at z (the residuals are stored in float32: 1e-5 relative)."""
    from estimators.stack.covariance import information, linearisation
    for z in (-3.3, 2.2, 4.9):
        _, J, w = linearisation(reference, z)
        A = information(reference, z, J, w)
        G = reference.residuals.astype(float) @ (J * w[:, None])
        Ainv = np.linalg.inv(A)
        level = (reference.noise_level(z) + reference.model_noise(z)) / reference.noise_ratio
        direct = Ainv @ (G.T @ G / reference.dof) @ Ainv * level
        np.testing.assert_allclose(noise_covariance(reference, z), direct, rtol=1e-5, atol=0)


def _gain(z, lo=-6.0, hi=6.0):
    """A noise level that rises through the scan: the noise's sd 0.7x at its bottom, 1.4x at
    its top (a transparent object's Monte Carlo noise changes through focus as much)."""
    return 0.7 + 0.7 * (np.asarray(z, float) - lo) / (hi - lo)


def _ramped(img, z, rng):
    return img + rng.standard_normal(img.shape) * np.sqrt(NOISE[0] + NOISE[1] * img) * _gain(z)


@pytest.fixture(scope="module")
def ramped_reference():
    rng = np.random.default_rng(11)
    up = np.arange(-6.0, 6.0 + 1e-9, 0.5)
    z = np.concatenate([up, up[::-1]])
    return build_reference(np.stack([_ramped(_image(zz), zz, rng) for zz in z]), z, margin_px=8)


def test_the_noise_level_along_z_is_measured_from_the_scan(ramped_reference):
    """The level follows the noise's variance along z, gain(z)^2 (0.49 to 1.96), relative to
    the noise model's (which holds the scan's mean level: the ratio to the level at z = 0 is
    what is measured). Each position's two residual images measure it to ~1/sqrt(P) of
    ~13,000 pixels, the spline through them (knots 2 um apart) to a few per cent; 10 % is
    between that and the ramp's change over two knot intervals (3.2x from end to end). Its
    slope, d ln(rho) / dz = 2 gain' / gain, within 30 %."""
    ref = ramped_reference
    for z in (-5.0, -2.0, 3.0, 5.0):
        assert ref.noise_level(z) / ref.noise_level(0.0) == pytest.approx(
            (_gain(z) / _gain(0.0)) ** 2, rel=0.10), z
    assert ref.noise_level(0.0, 1) / ref.noise_level(0.0) == pytest.approx(
        2 * (0.7 / 12) / _gain(0.0), rel=0.3)


def test_no_bias_where_the_noise_level_changes_along_z(ramped_reference):
    """Where the noise's level changes along z, the model noise's expected share in the cost
    changes with it: subtracting a share at one level for the whole scan leaves a slope that
    pulls estimates towards the low-noise end, here by 10 to 80 standard errors. Over 80
    frames in the bottom third (sd 0.7x to 0.85x the mean) and 80 in the middle, rms of
    error / standard error stays below 1.25 (its spread over 80 frames is ~8 %) and no
    frame is beyond 4 standard errors (1 in 16,000 for a Gaussian). The standard errors
    are conservative on this object, about 0.75-0.9 of the errors' rms with or without
    the ramp (the model error's estimate takes its floor): the lower bound, 0.55, only
    says they do not grow without reason."""
    rng = np.random.default_rng(13)
    est = StackEstimator(margin_px=8)
    est.reference = ramped_reference
    for lo, hi in ((-5.0, -2.0), (-1.5, 1.5)):
        ratios = []
        for _ in range(80):
            zt, du, dv = rng.uniform(lo, hi), rng.uniform(-2, 2), rng.uniform(-2, 2)
            e = est.estimate(_ramped(_image(zt, du, dv), zt, rng))
            assert e.valid, e.reason
            ratios.append((e.stage_z - zt) / e.extra["stage_z_se"])
        rms = float(np.sqrt(np.mean(np.square(ratios))))
        assert 0.55 <= rms <= 1.25, (lo, rms)
        assert np.max(np.abs(ratios)) < 4.0, (lo, np.max(np.abs(ratios)))


def test_frames_the_stack_cannot_explain_are_flagged_with_their_reason(reference):
    est = StackEstimator(margin_px=8)
    est.reference = reference
    rng = np.random.default_rng(3)
    ok = est.estimate(_noisy(_image(1.0), rng))
    assert ok.valid, ok.reason
    occluded = _noisy(_image(1.0), rng)
    occluded[26:36, 68:78] = 0.7 * BG                      # debris over a lobe's rim
    e = est.estimate(occluded)
    assert not e.valid and "matching cost" in e.reason
    e = est.estimate(_noisy(_image(9.0), rng))              # beyond the scan's +-6 um
    assert not e.valid and "outside the stack's range" in e.reason
    m = refine(reference, _noisy(_image(1.0, du=80.0), rng), [80.0, 0.0], 1.0)
    assert "leaves the frame" in m.reason                   # a third of its support on the frame
    e = est.estimate(_noisy(_image(1.0, du=90.0), rng))
    assert not e.valid                                      # whatever it matches, it is not this
    e = est.estimate(np.ones((SIZE, SIZE + 1)))
    assert not e.valid and "frame shape" in e.reason


def test_an_object_at_the_frame_border_is_matched_on_its_part_in_the_frame(reference):
    """The star 40 px right of the scan's place: a quarter of the box (its margin and the
    star's right rim, a quarter of its support weight) lies off the frame. The box's
    pixels off the frame weigh nothing; the match is within 4 of its standard errors,
    and those grow with the information lost (here 1.13 times the full box's z error;
    the bound is 1.5). Mirrored pixels counted in (planted) bias the shift."""
    rng = np.random.default_rng(8)
    est = StackEstimator(margin_px=8)
    est.reference = reference
    inside = est.estimate(_noisy(_image(1.3, 10.0, 0.3), rng))
    e = est.estimate(_noisy(_image(1.3, 40.0, 0.3), rng))
    assert e.valid, e.reason
    se = np.sqrt(np.diag(np.asarray(e.extra["cov"])))
    assert abs(e.stage_z - 1.3) < 4 * se[0]
    assert np.all(np.abs(np.asarray(e.extra["offset_px"]) - [40.0, 0.3]) < 4 * np.asarray(e.extra["offset_se"]))
    assert se[0] < 1.5 * inside.extra["stage_z_se"]


def test_intervals_cover_the_truth_for_objects_at_the_frame_border(reference):
    """80 frames with the star 34-44 px right of the scan's place (a fifth to a third of the
    box off the frame), each alone: the masked match's 95 % intervals of z and u hold the
    truth on 88-99 % (binomial spread over 80 frames: 2.4 %), and the rms of error over
    standard error is 0.8-1.25 (found 1.00 and 0.91; its spread over 80 frames is ~8 %).
    The whole box's projections in the covariance instead of the masked residuals
    (planted) overstate the standard errors: rms 0.87 and 0.70."""
    rng = np.random.default_rng(12)
    est = StackEstimator(margin_px=8)
    est.reference = reference
    nz, nu, valid = [], [], []
    for _ in range(80):
        zt, du, dv = rng.uniform(-5, 5), rng.uniform(34, 44), rng.uniform(-2, 2)
        est.reset(InitialGuess(None, None))           # every frame a new sequence: searched whole
        e = est.estimate(_noisy(_image(zt, du, dv), rng))
        valid.append(e.valid)
        nz.append((e.stage_z - zt) / e.extra["stage_z_se"])
        nu.append((e.extra["offset_px"][0] - du) / e.extra["offset_se"][0])
    nz, nu, valid = np.abs(nz), np.abs(nu), np.array(valid)
    for n in (nz, nu):
        assert 0.88 <= np.mean(valid & (n < 1.96)) <= 0.99, np.mean(valid & (n < 1.96))
        assert 0.8 <= np.sqrt(np.mean(n[valid] ** 2)) <= 1.25, np.sqrt(np.mean(n[valid] ** 2))


def test_the_position_adds_the_clicks_uncertainty_to_the_shift(reference):
    """Through the protocol with calibration clicks: u, v is the clicked origin's place plus
    the shift, its variance the shift's plus sigma^2 / K of the clicks' mean (the registration
    estimates sigma from the clicks' own residuals)."""
    from estimators.protocol import CalibrationRun, Clicks
    from scenes.camera import Camera, Microscope, project
    from scenes.gear import build_gear
    rng = np.random.default_rng(9)
    frames, z = _scan(rng)
    model, mic = build_gear(), Microscope(camera=Camera(width=SIZE, height=SIZE))
    names = model.feature_names[::5]             # around the gear, both faces (no mirror twin)
    R, t = np.eye(3), np.array([1.5, -2.0, 0.0])
    uv = project(model.feature_points[model.feature_index(names)], R, t, mic)
    clicks = Clicks(names, uv + rng.normal(0, 0.5, uv.shape))
    est = StackEstimator(margin_px=8)
    info = est.calibrate(CalibrationRun(frames, z, mic, model, clicks))
    est.reset(InitialGuess(mic, model))
    e = est.estimate(_noisy(_image(0.7, 1.2, -0.4), rng))
    origin = project(np.zeros((1, 3)), R, t, mic)[0]
    np.testing.assert_allclose(e.uv, origin + [1.2, -0.4], atol=1.0)      # 0.5 px clicks: 4 se
    assert 0.05 < info["uv_scan_se"] < 0.5
    np.testing.assert_allclose(np.square(e.extra["uv_se"]),
                               np.square(e.extra["offset_se"]) + info["uv_scan_se"] ** 2, rtol=1e-9)


def test_model_error_is_zero_at_the_scan_positions_and_largest_between():
    from estimators.stack.model_error import model_error_variance
    table = {"z": np.array([0.25, 0.75, 1.25]), "variance": np.array([[1.0, 0, 0], [4.0, 0, 0], [9.0, 0, 0]])}
    assert model_error_variance(table, 0.5)[0] == pytest.approx(0.0)          # a scan position
    assert model_error_variance(table, 0.75)[0] == pytest.approx(4.0)         # a midpoint
    assert model_error_variance(table, 0.625)[0] == pytest.approx(4.0 * 0.75 ** 2)
    assert model_error_variance(table, 1.0)[0] == pytest.approx(0.0)


def test_intervals_cover_where_the_scan_is_too_coarse_for_its_spline():
    """A scan 1.5 um apart, coarse for the star's edges that sharpen over ~1 um: the spline
    errs between the positions by far more than the noise explains, and noise-only intervals
    cover 60 % of 100 frames. With the model error measured on the scan they cover at least
    90 % (the estimate is conservative where the scan is this coarse: it extrapolates the
    error from twice and four times the step)."""
    rng = np.random.default_rng(3)
    frames, z = _scan(rng, step=1.5)
    est = StackEstimator(margin_px=8)
    est.reference = build_reference(frames, z, margin_px=8)
    hits = []
    for _ in range(100):
        zt = rng.uniform(-5, 5)
        e = est.estimate(_noisy(_image(zt, 0.2, 0.1), rng))
        hits.append(e.valid and abs(e.stage_z - zt) < 1.96 * e.extra["stage_z_se"])
    assert np.mean(hits) >= 0.9, np.mean(hits)


def test_an_object_that_jumps_is_found_by_the_whole_frame_search(reference):
    """The last position is only where the search starts: a frame whose object moved 6 px
    since the last one fails the match there (its cost far beyond the noise) and is found by
    the whole-frame search; the estimate is the one a fresh estimator gives (to 1e-6)."""
    rng = np.random.default_rng(21)
    est = StackEstimator(margin_px=8)
    est.reference = reference
    first = est.estimate(_noisy(_image(0.8, 0.3, 0.2), rng))
    assert first.valid
    frame = _noisy(_image(1.4, 6.3, -4.8), rng)
    jumped = est.estimate(frame)
    fresh = StackEstimator(margin_px=8)
    fresh.reference = reference
    alone = fresh.estimate(frame)
    assert jumped.valid and alone.valid
    np.testing.assert_allclose(jumped.extra["offset_px"], [6.3, -4.8], atol=0.1)
    assert jumped.stage_z == pytest.approx(alone.stage_z, abs=1e-6)
