"""The measured side-of-focus cues: window means and the phase sign."""
import numpy as np
import pytest

from scenes.errors import ConfigError
from estimators.depth import (RigidSide, calibrate_phase_side,
                              calibrate_window_side, window_mean_deviation)


def odd_curve(x):
    """A window-mean curve falling monotonically through focus (x = 0)."""
    return -0.1 * np.tanh(x / 2.0) - 0.05


def test_window_mean_deviation_is_the_window_mean():
    rng = np.random.default_rng(0)
    f = 1000.0 + rng.normal(0, 5, (60, 80))
    f[20:35, 30:45] = 800.0
    uv = np.array([[37.0, 27.0], [10.0, 10.0], [2.0, 2.0], [np.nan, 5.0]])
    m = window_mean_deviation(f, uv, size=15, background=1000.0)
    assert m[0] == pytest.approx(f[20:35, 30:45].mean() / 1000.0 - 1.0)
    assert m[1] == pytest.approx(f[3:18, 3:18].mean() / 1000.0 - 1.0)
    assert np.isnan(m[2]) and np.isnan(m[3])          # off the image, no centre
    # gain-invariant with the frame's own background
    assert np.allclose(window_mean_deviation(3.0 * f, uv[:2], 15), window_mean_deviation(f, uv[:2], 15))
    with pytest.raises(ConfigError, match="size"):
        window_mean_deviation(f, uv, size=1)
    # an even window is placed as the sharpness windows are: size // 2 left and up
    assert window_mean_deviation(f, uv[:1], size=14, background=1000.0)[0] == pytest.approx(
        f[20:34, 30:44].mean() / 1000.0 - 1.0)
    # a NaN pixel spoils its window only; a frame of NaN gives NaN, no error
    g = f.copy()
    g[27, 37] = np.nan
    m = window_mean_deviation(g, uv[:2], 15)
    assert np.isnan(m[0]) and np.isfinite(m[1])
    assert np.all(np.isnan(window_mean_deviation(np.full((60, 80), np.nan), uv[:2], 15)))


def test_window_cue_tells_the_two_solutions_apart():
    rng = np.random.default_rng(1)
    b = np.array([0.3, -0.2, 0.1, 0.0])
    zk = np.r_[np.linspace(-6, 6, 49), np.linspace(6, -6, 49)]        # up and down
    means = odd_curve(zk[:, None] - b[None, :]) + rng.normal(0, 0.002, (zk.size, b.size))
    cue = calibrate_window_side(means, zk, b)
    assert np.all(cue.noise < 0.004)
    for z_true in (-3.0, -1.2, 1.5, 4.0):
        d_true = z_true - b
        measured = odd_curve(d_true) + rng.normal(0, 0.002, b.size)
        hint, votes = cue.side_hint(np.abs(d_true), measured)      # the sign is hidden
        assert hint == np.sign(z_true)
        assert np.all(votes == np.sign(z_true))
    # at the peak (d = 0) and for absent features there is no vote
    hint, votes = cue.side_hint(np.array([0.0, np.nan, 0.0, 0.0]), odd_curve(np.zeros(4)))
    assert hint is None and not votes.any()


def test_window_cue_abstains_on_an_even_curve():
    b = np.zeros(3)
    zk = np.linspace(-5, 5, 41)
    means = np.exp(-zk[:, None] ** 2 / 4) + 0.0 * b        # even: both solutions look alike
    means = means + np.random.default_rng(2).normal(0, 0.01, means.shape)
    cue = calibrate_window_side(means, zk, b)
    hint, votes = cue.side_hint(np.full(3, 2.0), np.full(3, np.exp(-1.0)))
    assert hint is None and not votes.any()


def test_rigid_side_follows_the_hint_over_its_prediction():
    class _T:        # the attributes RigidSide moves
        def __init__(self, n):
            self.calibration = type("C", (), {"b": np.zeros(n)})()
            self.z = np.zeros(n)
            self.branch = np.zeros(n, int)

    tr = _T(3)
    side = RigidSide(d0=-3.0)
    side.v = -0.5                                      # moving away from focus, nearer side
    d, s = side.apply(np.full(3, 2.0), tr)             # prediction: -2.5 -> the near side
    assert s == -1 and np.all(d == -2.0)
    d, s = side.apply(np.full(3, 2.0), tr, hint=1)     # a measured side wins
    assert s == 1 and np.all(d == 2.0) and np.all(tr.branch == 1)
    # ... except nearer the peak than hint_min_depth
    near = RigidSide(d0=-3.0, hint_min_depth=2.5)
    near.v = -0.5
    d, s = near.apply(np.full(3, 2.0), tr, hint=1)
    assert s == -1 and np.all(d == -2.0)
    d, s = near.apply(np.full(3, 3.0), tr, hint=1)
    assert s == 1
    with pytest.raises(ConfigError, match="hint_min_depth"):
        RigidSide(hint_min_depth=-1.0)


def test_phase_side_calibration_finds_the_flip():
    stage = np.r_[np.arange(-12, 14.5, 0.5), np.arange(14, -12.5, -0.5)]
    signs = np.where(stage < 1.25, 1, -1)
    snr = np.full(stage.size, 20.0)
    signs[np.argmin(np.abs(stage - 1.0))] = -1         # one misread frame near the flip
    cal = calibrate_phase_side(stage, signs, snr)
    assert cal.polarity == 1 and abs(cal.flip_stage - 1.25) <= 0.5 and cal.n_wrong == 1
    assert cal.stage_below(1, 20.0) is True and cal.stage_below(-1, 20.0) is False
    assert cal.stage_below(1, 1.0) is None                 # below snr_min
    # features focused at b (d = s - b): far beyond the flip only the + solution agrees
    flip = cal.flip_stage - np.array([0.0, 0.5])
    assert cal.side_hint(np.array([4.0, 4.0]), flip, -1, 20.0) == 1
    assert cal.side_hint(np.array([4.0, 4.0]), flip, 1, 20.0) == -1
    assert cal.side_hint(np.array([0.2, 0.1]), flip, 1, 20.0) is None   # both agree: undecided
    # an object less dense than its medium: the polarity flips
    assert calibrate_phase_side(stage, -signs, snr).polarity == -1


def test_phase_side_calibration_rejects_a_useless_scan():
    stage = np.linspace(-5, 5, 21)
    with pytest.raises(ConfigError, match="flips"):
        calibrate_phase_side(stage, np.ones(21), np.full(21, 10.0))
    with pytest.raises(ConfigError, match="usable"):
        calibrate_phase_side(stage, np.where(stage < 0, 1, -1), np.full(21, 1.0))
    noisy = np.random.default_rng(3).choice([-1, 1], 21)
    with pytest.raises(ConfigError, match="does not follow"):
        calibrate_phase_side(stage, noisy, np.full(21, 10.0))
    with pytest.raises(ConfigError, match="signs"):
        calibrate_phase_side(stage, np.ones(5), np.ones(21))


def test_local_estimator_rejects_an_unknown_side_cue():
    from estimators.paper import LocalDepthEstimator
    with pytest.raises(ConfigError, match="side_cue"):
        LocalDepthEstimator(side_cue="sharpness")


# -- the window cue in LocalDepthEstimator, on frames whose window mean is odd in depth

def _odd_frame(model, stage_z, rng, micro, k):
    """Textured tooth-corner patches blurred by their depth (even), on a smooth
    blob whose brightness is odd in depth (-8 % tanh(d / 2): the Becke balance)."""
    from scipy import ndimage
    from scenes.camera import project
    H, W = micro.camera.shape
    img = np.ones((H, W))
    uv = project(model.feature_points, np.eye(3), np.zeros(3), micro)
    depth = model.feature_points[:, 2] + k * stage_z
    tex = np.random.default_rng(0).normal(0, 1, (9, 9))
    yy, xx = np.mgrid[-20:21, -20:21]
    blob = np.exp(-(xx ** 2 + yy ** 2) / (2 * 8.0 ** 2))
    for (u, v), d in zip(uv, depth):
        patch = np.zeros((41, 41))
        patch[16:25, 16:25] = tex
        patch = 0.5 * ndimage.gaussian_filter(patch, 0.6 + 0.9 * abs(d))
        patch -= 0.08 * np.tanh(d / 2.0) * blob
        r, c = int(round(v)) - 20, int(round(u)) - 20
        img[r:r + 41, c:c + 41] += patch
    return img * 1000 + rng.normal(0, 10.0, img.shape)


@pytest.mark.parametrize("cue,min_depth,lo,hi", [
    ("window", 0.0, 0.0, 0.05),       # the cue decides from the first frame after the stay
    ("window", 1.0, 0.0, 0.12),       # the default: from |d| >= 1 um on, a frame or two late
    ("prediction", 0.0, 0.3, 1.0),    # the rule alone: the wrong side after the stay
])
def test_window_cue_survives_a_turn_around_at_the_peak(cue, min_depth, lo, hi):
    """The top face comes up to its focus and goes back the way it came. The rigid
    rule alone reads a stay at the peak entered while approaching as a passage
    (wrong side after it); the window means see the side."""
    from estimators.paper import LocalDepthEstimator
    from estimators.protocol import CalibrationRun, Clicks, InitialGuess
    from scenes.camera import Camera, Microscope, project
    from scenes.gear import build_gear
    micro = Microscope(camera=Camera(width=400, height=320))
    k = micro.optics.axial_scale
    model = build_gear()
    rng = np.random.default_rng(5)
    z_cal = np.concatenate([np.linspace(-10, 10, 41), np.linspace(10, -10, 41)[1:]])
    frames = np.stack([_odd_frame(model, z, rng, micro, k) for z in z_cal])
    names = model.select("*_tip_*_top")[:8]
    uv = project(model.feature_points[model.feature_index(names)], np.eye(3), np.zeros(3), micro)
    clicks = Clicks(names=names, uv=uv)
    est = LocalDepthEstimator(side_cue=cue, side_hint_min_depth=min_depth)
    est.calibrate(CalibrationRun(frames, z_cal, micro, model, clicks))
    z0 = -5.6 / k                                       # the top face in focus
    s = z0 - 3.0 + 3.0 * np.sin(np.linspace(0, np.pi, 25))   # up to focus and back
    est.reset(InitialGuess(micro, model, clicks, stage_z=float(s[0])))
    wrong = total = 0
    for z in s:
        e = est.estimate(_odd_frame(model, z, rng, micro, k))
        d = e.feature_depth[est.idx]
        true = (model.feature_points[est.idx, 2] + k * z) - (model.feature_points[est.idx, 2] + k * z0)
        far = np.isfinite(d) & (np.abs(true) > 1.0)
        wrong += int(np.sum(np.sign(d[far]) != np.sign(true[far])))
        total += int(far.sum())
    assert total > 50
    assert lo * total <= wrong <= hi * total, (wrong, total)


def test_phase_branch_hint_for_the_global_method():
    stage = np.linspace(-10, 10, 41)
    cal = calibrate_phase_side(stage, np.where(stage < 1.25, 1, -1), np.full(41, 20.0))
    assert cal.branch_hint(-3.0, 6.0, 1, 20.0) == 1       # below the flip: the lower candidate
    assert cal.branch_hint(-3.0, 6.0, -1, 20.0) == 2
    assert cal.branch_hint(3.0, 6.0, -1, 20.0) is None     # both beyond the flip
    assert cal.branch_hint(-3.0, 6.0, 1, 1.0) is None      # sign not trusted



def test_window_cue_predict_matches_per_feature_interpolation():
    """The packed table (one np.interp for all features) gives each feature's own
    curve, NaN outside its range and for a feature without a curve."""
    from estimators.depth.window_side import WindowSideCue
    rng = np.random.default_rng(5)
    xs, ms = [], []
    for i in range(7):
        n = 0 if i == 3 else int(rng.integers(2, 30))
        x = np.sort(rng.uniform(-6, 6, n)) + (0.0 if n == 0 else np.arange(n) * 1e-6)
        xs.append(x)
        ms.append(rng.normal(size=n))
    cue = WindowSideCue(x=xs, m=ms, noise=np.ones(7))
    for _ in range(20):
        d = rng.uniform(-8, 8, 7)
        d[rng.integers(0, 7)] = np.nan
        got = cue.predict(d)
        for i in range(7):
            ok = xs[i].size >= 2 and np.isfinite(d[i]) and xs[i][0] <= d[i] <= xs[i][-1]
            if ok:
                assert got[i] == pytest.approx(np.interp(d[i], xs[i], ms[i]), abs=1e-12)
            else:
                assert np.isnan(got[i])
    # the ends are inside
    ends = np.array([x[0] if x.size else np.nan for x in xs])
    np.testing.assert_allclose(cue.predict(ends)[[0, 1, 2, 4, 5, 6]],
                               [m[0] for i, m in enumerate(ms) if i != 3])
