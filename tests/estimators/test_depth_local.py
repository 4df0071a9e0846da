"""Local depth (paper II-D): windows on projected features, per-feature Gaussians, eq. (7)."""
import json

import numpy as np
import pytest

from scenes.camera import Microscope, project
from scenes.errors import ConfigError
from scenes.gear import build_gear
from scenes.geometry import euler_zyx_to_matrix
from estimators.focus import measure_windows
from estimators.depth.local_depth import (HELD, INVALID, OK, PEAK, UNCALIBRATED,
                                          LocalDepthCalibration, LocalDepthTracker,
                                          calibrate_local, calibrate_local_from_frames,
                                          feature_depths, local_sharpness,
                                          local_sharpness_series, solve_local_depth,
                                          solve_window_shift, windows_inside)

SIZE = 15


def _analytic_cal(F=24, seed=0, rel_noise=0.01):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.5, 1.5, F)
    b = rng.uniform(-0.3, 0.3, F)
    c = rng.uniform(1.5, 2.5, F)
    return LocalDepthCalibration(
        feature_names=[f"f{i:02d}" for i in range(F)], a=a, b=b, c=c, offset=np.zeros(F),
        rmse=rel_noise * a, r2=np.ones(F), n_points=np.full(F, 100), success=np.ones(F, bool),
        depth_range=np.tile([-6.0, 6.0], (F, 1)))


# ------------------------------------------------------------ geometry and windows

def test_feature_depths_single_and_batched():
    P = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, -1.0]])
    R = euler_zyx_to_matrix(0.0, 90.0, 0.0)         # x -> -z, z -> x
    d = feature_depths(P, R, [0.0, 0.0, 5.0], 1.0)
    np.testing.assert_allclose(d, [4.0, 2.0], atol=1e-12)
    Rs = np.stack([np.eye(3), R])
    ts = np.array([[0, 0, 0.0], [0, 0, 5.0]])
    d2 = feature_depths(P, Rs, ts, [0.0, 1.0])
    np.testing.assert_allclose(d2, [[1.0, -1.0], [4.0, 2.0]], atol=1e-12)


def test_windows_inside_and_off_image_nan():
    img = np.random.default_rng(0).random((40, 50))
    uv = np.array([[7.0, 7.0], [6.4, 20.0], [42.0, 32.0], [43.0, 20.0], [np.nan, 5.0],
                   [25.0, 33.0]])
    inside = windows_inside(uv, img.shape, SIZE)
    np.testing.assert_array_equal(inside, [True, False, True, False, False, False])
    phi = local_sharpness(img, uv, SIZE)
    assert np.isnan(phi[~inside]).all() and np.isfinite(phi[inside]).all()
    np.testing.assert_allclose(phi[inside], measure_windows("GLVN", img, uv[inside], SIZE))
    np.testing.assert_allclose(local_sharpness(img, uv, SIZE, "GDER")[inside],
                               measure_windows("GDER", img, uv[inside], SIZE))
    allout = local_sharpness(img, [[-50.0, -50.0]], SIZE)
    assert allout.shape == (1,) and np.isnan(allout[0])
    series = local_sharpness_series(np.stack([img, img]), uv, SIZE)
    assert series.shape == (2, 6)
    with pytest.raises(ConfigError, match="window_size"):
        local_sharpness(img, uv, 2)
    with pytest.raises(ConfigError, match="image"):
        local_sharpness(img[None], uv)
    with pytest.raises(KeyError):
        local_sharpness(img, uv, SIZE, "NOPE")


# ------------------------------------------------------------ eq. (7) solver

def test_closed_form_inverts_the_gaussian_on_the_chosen_side():
    cal = _analytic_cal()
    rng = np.random.default_rng(1)
    z_true = cal.b + rng.choice([-1, 1], cal.n_features) * rng.uniform(0.2, 1.6, cal.n_features) * cal.c
    phi = cal.model(z_true)
    est = solve_local_depth(phi, cal, z_ref=z_true + rng.normal(0, 0.1, cal.n_features))
    np.testing.assert_allclose(est.z, z_true, atol=1e-9)
    assert np.all(est.status == OK)
    np.testing.assert_array_equal(est.branch, np.where(z_true >= cal.b, 1, -1))
    # the other branch is the mirror image about b
    mirror = solve_local_depth(phi, cal, z_true, branch=-est.branch)
    np.testing.assert_allclose(mirror.z, 2 * cal.b - z_true, atol=1e-9)


def test_bfgs_reference_agrees_with_closed_form():
    cal = _analytic_cal(seed=2)
    rng = np.random.default_rng(2)
    z_true = cal.b + rng.choice([-1, 1], cal.n_features) * rng.uniform(0.4, 3.0, cal.n_features)
    phi = cal.model(z_true) * (1 + 0.01 * rng.normal(size=cal.n_features))
    z_prev = z_true + rng.normal(0, 0.15, cal.n_features)
    fast = solve_local_depth(phi, cal, z_prev)
    ref = solve_local_depth(phi, cal, z_prev, method="bfgs")
    live = fast.status == OK
    assert live.sum() >= 20
    np.testing.assert_allclose(ref.z[live], fast.z[live], atol=1e-5)
    np.testing.assert_array_equal(ref.status, fast.status)
    assert np.all(ref.nit[live] > 0) and np.all(fast.nit == 0)


def test_tail_is_held_peak_is_clipped_nan_is_invalid():
    cal = _analytic_cal(F=5)
    z_prev = np.array([1.0, -1.0, 0.5, 0.5, 0.5])
    phi = cal.model(np.array([1.2, -1.1, 0.7, 0.0, 0.0]))
    phi[2] = 0.01 * cal.a[2]                     # deep in the tail: depth unobservable
    phi[3] = 2.0 * cal.a[3]                      # above the calibrated peak
    phi[4] = np.nan
    est = solve_local_depth(phi, cal, z_prev)
    np.testing.assert_array_equal(est.status, [OK, OK, HELD, PEAK, INVALID])
    assert est.z[2] == 0.5 and est.z[4] == 0.5   # held values
    assert est.z[3] == pytest.approx(cal.b[3])
    np.testing.assert_array_equal(est.valid, [True, True, False, True, False])
    np.testing.assert_array_equal(est.held, [False, False, True, False, False])
    assert "held" in est.reasons()[2] and "invalid" in est.reasons()[4]
    # BFGS started in the tail does not move either: the paper's "object static"
    ref = solve_local_depth(phi, cal, z_prev, method="bfgs")
    assert ref.z[2] == 0.5


def test_uncalibrated_feature_and_extrapolation():
    cal = _analytic_cal(F=3)
    cal.success[1] = False
    cal.depth_range[2] = [-1.0, 1.0]
    z = np.array([0.8, 0.8, 2.0])
    est = solve_local_depth(cal.model(z), cal, z_ref=[0.5, 0.5, 1.5])
    assert est.status[1] == UNCALIBRATED and est.z[1] == 0.5
    np.testing.assert_array_equal(est.extrapolated, [False, False, True])


def test_solver_bad_input():
    cal = _analytic_cal(F=3)
    with pytest.raises(ConfigError, match="phi"):
        solve_local_depth(np.ones(4), cal, 0.0)
    with pytest.raises(ConfigError, match="method"):
        solve_local_depth(np.ones(3), cal, 0.0, method="newton-raphson")
    with pytest.raises(ConfigError, match="hold_fraction"):
        solve_local_depth(np.ones(3), cal, 0.0, hold_fraction=1.5)
    with pytest.raises(ConfigError, match="branch"):
        solve_local_depth(np.ones(3), cal, 0.0, branch=[1, 0, -1])


# ------------------------------------------------------------ sine trajectory (Fig. 7)

def _sine(cal, seed=3, T=400):
    rng = np.random.default_rng(seed)
    F = cal.n_features
    start = cal.b + rng.choice([-1, 1], F) * rng.uniform(0.8, 2.0, F)
    z = start + 3.0 * np.sin(2 * np.pi * np.arange(T) / 200)[:, None]
    phi = cal.model(z) + 0.01 * cal.a * rng.normal(size=z.shape)
    return z, phi


def test_sine_trajectory_per_feature():
    cal = _analytic_cal()
    z, phi = _sine(cal)
    tr = LocalDepthTracker(cal, z0=z[0])
    est = [tr.update_phi(p) for p in phi]
    Z = np.array([e.z for e in est])
    S = np.array([e.status for e in est])
    held = S == HELD
    assert 0.1 < held.mean() < 0.5               # the focal plane leaves some features
    err = np.where(held, 0.0, Z - z)
    per_feature = np.sqrt((err ** 2).sum(0) / (~held).sum(0))
    assert per_feature.max() < 0.2, per_feature
    assert np.sqrt(np.mean(err[~held] ** 2)) < 0.12
    # the held value is the last estimate before the feature left the focal range
    for i in range(cal.n_features):
        for k in np.flatnonzero(held[:, i]):
            if k > 0:
                assert Z[k, i] == Z[k - 1, i]
    # and features resume tracking once back in range
    assert np.all((S[-20:] == OK) | (S[-20:] == PEAK) | (S[-20:] == HELD))


def test_hovering_past_focus_changes_side_once():
    cal = _analytic_cal(F=8, seed=9, rel_noise=0.02)
    rng = np.random.default_rng(9)
    # every feature passes through its focus depth b, then hovers 0.3 c beyond,
    # at its peak zone's edge: noise flickers back into the zone must not flip
    # it back (re-arming rule; with zone_rearm = zone_exit they do)
    path = np.concatenate([np.linspace(-1.5, 0.3, 40), np.full(300, 0.3)])
    z = cal.b + path[:, None] * cal.c
    phi = cal.model(z) + 0.02 * cal.a * rng.normal(size=z.shape)
    tr = LocalDepthTracker(cal, z0=z[0])
    flips = np.zeros(cal.n_features, dtype=int)
    last = tr.branch.copy()
    for p in phi:
        tr.update_phi(p)
        flips += tr.branch != last
        last = tr.branch.copy()
    np.testing.assert_array_equal(flips, 1)
    np.testing.assert_array_equal(tr.branch, 1)


def test_previous_side_rule_cannot_pass_through_focus():
    # the paper's "start at the previous estimate" only changes side via the peak
    cal = _analytic_cal()
    z, phi = _sine(cal)
    tr = LocalDepthTracker(cal, z0=z[0], branch_rule="previous")
    Z = np.array([tr.update_phi(p).z for p in phi])
    zone = LocalDepthTracker(cal, z0=z[0])
    Zz = np.array([zone.update_phi(p).z for p in phi])
    assert np.abs(Z - z).mean() > 2 * np.abs(Zz - z).mean()


# ------------------------------------------------------------ frames, poses, windows

def _scene():
    model = build_gear()
    names = model.select("tip*top")
    P = model.feature_points[model.feature_index(names)]
    mic = Microscope()
    R = euler_zyx_to_matrix(10.0, 6.0, -4.0)
    return model, names, P, mic, R


def _render(P, R, t, focal_z, mic, gauss, shape=(480, 640), mean=1000.0):
    """A frame whose windows' GLVN is exactly gauss(depth) (zero-mean unit-var texture)."""
    img = np.full(shape, mean)
    uv = project(P, R, t, mic)
    depth = feature_depths(P, R, t, focal_z)
    g = gauss(depth)
    rng = np.random.default_rng(42)
    for k, (u, v) in enumerate(uv):
        c0 = int(np.rint(u)) - SIZE // 2
        r0 = int(np.rint(v)) - SIZE // 2
        if c0 < 0 or r0 < 0 or c0 + SIZE > shape[1] or r0 + SIZE > shape[0]:
            continue
        tex = rng.normal(size=(SIZE, SIZE))
        tex = (tex - tex.mean()) / tex.std()
        img[r0:r0 + SIZE, c0:c0 + SIZE] = mean + np.sqrt(g[k] * mean) * tex
    return img


@pytest.fixture(scope="module")
def frame_setup():
    model, names, P, mic, R = _scene()
    F = len(names)
    rng = np.random.default_rng(7)
    a, b, c = rng.uniform(2, 4, F), rng.uniform(-0.5, 0.5, F), rng.uniform(1.5, 2.5, F)

    def gauss(d):
        return a * np.exp(-((d - b) / c) ** 2)
    t = np.array([0.0, 0.0, 2.0])
    focal = np.linspace(-4.0, 8.0, 49)               # the stage scans the focal plane
    frames = np.stack([_render(P, R, t, f, mic, gauss) for f in focal])
    cal = calibrate_local_from_frames(frames, model, R, t, focal, mic, names)
    return model, names, P, mic, R, t, (a, b, c), gauss, cal


def test_calibration_from_frames_recovers_each_gaussian(frame_setup):
    model, names, P, mic, R, t, (a, b, c), gauss, cal = frame_setup
    assert cal.feature_names == names and cal.success.all()
    np.testing.assert_allclose(cal.a, a, rtol=1e-6)
    np.testing.assert_allclose(cal.b, b, atol=1e-6)
    np.testing.assert_allclose(cal.c, c, rtol=1e-6)
    assert np.all(cal.rmse < 1e-6) and cal.window_size == 15 and cal.focus_code == "GLVN"
    d = feature_depths(P, R, t, np.array([-4.0, 8.0]))
    np.testing.assert_allclose(cal.depth_range[:, 0], d[1])
    np.testing.assert_allclose(cal.depth_range[:, 1], d[0])


def test_tracker_on_frames_follows_a_stage_sine(frame_setup):
    model, names, P, mic, R, t, _, gauss, cal = frame_setup
    focal = 1.5 + 2.0 * np.sin(np.linspace(0, 2 * np.pi, 30))
    tr = LocalDepthTracker(cal, model, mic, z0=feature_depths(P, R, t, focal[0]))
    for f in focal:
        est = tr.update(_render(P, R, t, f, mic, gauss), R, t)
        truth = feature_depths(P, R, t, f)
        ok = est.status == OK
        assert est.uv.shape == (len(names), 2)
        np.testing.assert_allclose(est.z[ok], truth[ok], atol=1e-5)


def test_tracker_flags_off_image_windows(frame_setup):
    model, names, P, mic, R, t, _, gauss, cal = frame_setup
    t_off = np.array([18.0, 0.0, 2.0])               # part of the gear beyond the right edge
    img = _render(P, R, t_off, 1.0, mic, gauss)
    z0 = feature_depths(P, R, t_off, 1.0)
    tr = LocalDepthTracker(cal, model, mic, z0=z0 + 0.01)
    est = tr.update(img, R, t_off)
    off = ~windows_inside(est.uv, img.shape, SIZE)
    assert 0 < off.sum() < len(names)
    assert np.all(est.status[off] == INVALID)
    np.testing.assert_allclose(est.z[off], (z0 + 0.01)[off])     # held
    good = est.status == OK
    np.testing.assert_allclose(est.z[good], z0[good], atol=1e-5)
    with pytest.raises(ConfigError, match="model"):
        LocalDepthTracker(cal).update(img, R, t_off)


def test_calibration_json_roundtrip_and_subset(frame_setup, tmp_path):
    cal = frame_setup[-1]
    p = tmp_path / "local.json"
    cal.save(p)
    back = LocalDepthCalibration.load(p)
    np.testing.assert_allclose(back.model(np.linspace(-3, 3, 7)[:, None]),
                               cal.model(np.linspace(-3, 3, 7)[:, None]))
    sub = cal.subset(cal.feature_names[3:5][::-1])
    assert sub.feature_names == cal.feature_names[3:5][::-1]
    assert sub.a[0] == cal.a[4]
    with pytest.raises(ConfigError, match="features"):
        cal.subset(["nope"])
    with pytest.raises(ConfigError, match="kind"):
        LocalDepthCalibration.from_dict({"kind": "global"})
    json.dumps(cal.to_dict())


def test_calibrate_local_marks_bad_features_and_checks_shapes():
    rng = np.random.default_rng(4)
    z = np.linspace(-4, 4, 40)
    phi = np.stack([2.0 * np.exp(-((z - 0.5) / 1.8) ** 2), np.full(40, np.nan),
                    1.0 * np.exp(-((z + 0.2) / 2.2) ** 2) + rng.normal(0, 0.01, 40)], axis=1)
    phi[:35, 1] = np.nan
    cal = calibrate_local(phi, z)                   # one depth for all features
    np.testing.assert_array_equal(cal.success, [True, False, True])
    assert "finite samples" in cal.messages[1] and cal.n_points[1] == 0
    assert cal.b[0] == pytest.approx(0.5) and cal.c[2] == pytest.approx(2.2, rel=0.02)
    with pytest.raises(ConfigError, match="calibration.phi"):
        calibrate_local(phi[:, 0], z)
    with pytest.raises(ConfigError, match="calibration.depth"):
        calibrate_local(phi, z[:-1])
    with pytest.raises(ConfigError, match="feature_names"):
        calibrate_local(phi, z, ["a"])


# ------------------------------------------------------------ wider windows

def test_window_shift_sum_of_gaussians():
    cal = _analytic_cal(F=6, seed=5)
    offsets = np.array([0.0, 0.8, -0.6, 1.5, -1.2, 0.3])    # feature depths in the pose
    members = np.array([[1, 1, 0, 0, 0, 0],
                        [0, 0, 1, 1, 0, 0],
                        [0, 0, 0, 0, 1, 1],
                        [1, 0, 1, 0, 1, 0]], dtype=bool)
    delta = 1.1
    u = (delta + offsets - cal.b) / cal.c
    phi = members @ (cal.a * np.exp(-u * u))
    gn = solve_window_shift(phi, cal, members, offsets, delta0=0.7)
    assert gn.success and gn.x == pytest.approx(delta, abs=1e-8)
    assert gn.cost < 1e-15 and gn.residuals.shape == (4,)
    ref = solve_window_shift(phi, cal, members, offsets, delta0=0.7, method="bfgs")
    assert ref.x == pytest.approx(gn.x, abs=1e-6)
    with pytest.raises(ConfigError, match="members"):
        solve_window_shift(phi, cal, members[:, :5], offsets)
    with pytest.raises(ConfigError, match="method"):
        solve_window_shift(phi, cal, members, offsets, method="lm")
    cal.success[0] = False
    with pytest.raises(ConfigError, match="uncalibrated"):
        solve_window_shift(phi, cal, members, offsets)


def test_tracker_bad_parameters():
    cal = _analytic_cal(F=3)
    with pytest.raises(ConfigError, match="branch_rule"):
        LocalDepthTracker(cal, branch_rule="nearest")
    with pytest.raises(ConfigError, match="zone_exit"):
        LocalDepthTracker(cal, zone_enter=4.0, zone_exit=1.0)
    with pytest.raises(ConfigError, match="zone_rearm"):
        LocalDepthTracker(cal, zone_rearm=2.0)
    with pytest.raises(ConfigError, match="velocity_smoothing"):
        LocalDepthTracker(cal, velocity_smoothing=1.5)
    with pytest.raises(ConfigError, match="z0"):
        LocalDepthTracker(cal, z0=[0.0, np.nan, 0.0])
    with pytest.raises(ConfigError, match="calibration"):
        LocalDepthTracker({"a": 1})
    with pytest.raises(ConfigError, match="model"):
        LocalDepthTracker(cal, model=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="phi"):
        LocalDepthTracker(cal).update_phi(np.ones(4))


def test_blurred_texture_window_near_focus():
    """A textured patch blurred by sigma = 0.7 + 0.9 |z - b| px: GLVN's real fall-off.

    The blur law makes GLVN fall like 1/sigma^2, heavier-tailed than a
    Gaussian: the single-Gaussian model of II-D.1 recovers the focus depth b
    exactly (symmetry) and depths near focus well, with a bias that grows
    with defocus.
    """
    from scipy import ndimage
    tex = np.random.default_rng(0).random((64, 64))
    b_true = 0.3

    def frame(z):
        return 100.0 + 40.0 * ndimage.gaussian_filter(tex, 0.7 + 0.9 * abs(z - b_true),
                                                      mode="wrap")
    zc = np.linspace(-3, 3, 41)
    phi = np.array([local_sharpness(frame(z), [[32.0, 32.0]], SIZE)[0] for z in zc])
    assert np.all(np.diff(phi[zc > b_true]) < 0) and np.all(np.diff(phi[zc < b_true]) > 0)
    cal = calibrate_local(phi[:, None], zc, offset=True)
    assert cal.b[0] == pytest.approx(b_true, abs=0.01)
    assert 0.85 < cal.r2[0] < 0.999                 # the misfit is real
    zt = np.linspace(b_true - 1.0, b_true + 1.0, 21)
    zt = zt[np.abs(zt - b_true) > 0.15]
    pt = np.array([local_sharpness(frame(z), [[32.0, 32.0]], SIZE)[0] for z in zt])
    est = solve_local_depth(pt, cal.subset(["f00"] * len(zt)), z_ref=zt + 0.05 * np.sign(zt - b_true))
    assert np.all(est.status == OK)
    err = np.abs(est.z - zt)
    assert np.max(err[np.abs(zt - b_true) <= 0.6]) < 0.15
    assert np.max(err) < 0.4
