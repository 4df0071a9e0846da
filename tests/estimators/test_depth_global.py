"""Global depth (paper II-C): calibration, split depth, inverses, switching tracker."""
import json

import numpy as np
import pytest
from scipy import ndimage

from scenes.errors import ConfigError
from estimators.focus import measure
from estimators.depth.gaussians import gaussian_sum
from estimators.depth.global_depth import (GlobalDepthCalibration, GlobalDepthTracker,
                                           calibrate_global, global_sharpness, track_global)

# an analytic global focus curve: a dominant peak plus a weaker one from the
# other face of the transparent gear
A, B, C = np.array([1000.0, 450.0]), np.array([0.0, -4.0]), np.array([3.0, 2.5])


def _true_peak():
    g = np.linspace(-3, 3, 600001)
    return g[np.argmax(gaussian_sum(g, A, B, C))]


def _calibration(seed=0, noise=0.01):
    rng = np.random.default_rng(seed)
    z = np.concatenate([np.linspace(-10, 8, 150), np.linspace(8, -10, 150)])
    phi = gaussian_sum(z, A, B, C) * (1 + noise * rng.normal(size=z.size))
    return z, phi


@pytest.fixture(scope="module")
def cal():
    return calibrate_global(*_calibration())


def test_calibration_model_and_split(cal):
    assert cal.global_fit.n == 2 and cal.global_fit.criterion == "bic"
    np.testing.assert_allclose(cal.global_fit.b, np.sort(B), atol=0.1)
    assert cal.z_s == pytest.approx(_true_peak(), abs=0.05)
    assert cal.phi_s == pytest.approx(gaussian_sum(cal.z_s, A, B, C), rel=0.01)
    assert cal.z_range == (-10.0, 8.0)
    assert cal.n_frames == 300 and cal.n_dropped == 0
    # the peak noise is the 1 % of ~1000 near the peak
    assert 6 < cal.peak_noise < 14


def test_inverses_are_monotone_and_invert_the_model(cal):
    for k in (1, 2):
        p, zz = cal._lut[k - 1]
        assert np.all(np.diff(p) > 0)
    z1 = np.linspace(-8.0, cal.z_s - 1.0, 50)
    np.testing.assert_allclose(cal.invert(gaussian_sum(z1, A, B, C), 1), z1, atol=0.05)
    z2 = np.linspace(cal.z_s + 1.0, 7.5, 50)
    np.testing.assert_allclose(cal.invert(gaussian_sum(z2, A, B, C), 2), z2, atol=0.05)
    # above the peak: clamped to z_s on both branches
    assert cal.invert(2000.0, 1) == pytest.approx(cal.z_s, abs=0.05)
    assert cal.invert(2000.0, 2) == pytest.approx(cal.z_s, abs=0.05)
    with pytest.raises(ConfigError, match="branch"):
        cal.invert(1.0, 3)


def test_calibration_json_roundtrip(cal, tmp_path):
    path = tmp_path / "global.json"
    cal.save(path)
    back = GlobalDepthCalibration.load(path)
    assert back.z_s == cal.z_s and back.focus_code == "GDER"
    phi = np.linspace(10, 1100, 77)
    for k in (1, 2):
        np.testing.assert_allclose(back.invert(phi, k), cal.invert(phi, k))
    json.dumps(cal.to_dict())
    with pytest.raises(ConfigError, match="kind"):
        GlobalDepthCalibration.from_dict({"kind": "local"})
    with pytest.raises(ConfigError, match="not found"):
        GlobalDepthCalibration.load(tmp_path / "missing.json")


@pytest.mark.parametrize("seed,noise,bound", [(0, 0.01, 0.2), (1, 0.01, 0.2), (2, 0.01, 0.2),
                                              (3, 0.03, 0.6)])
def test_triangular_trajectory_through_the_peak(seed, noise, bound):
    cal = calibrate_global(*_calibration(seed, noise))
    rng = np.random.default_rng(100 + seed)
    t = np.arange(400)
    z_true = np.interp(t, [0, 100, 200, 300, 400], [-6, 6, -6, 6, -6])
    phi = gaussian_sum(z_true, A, B, C) * (1 + noise * rng.normal(size=t.size))
    tr = track_global(cal, phi, z0=z_true[0])
    err = tr.z - z_true
    rmse = float(np.sqrt(np.mean(err ** 2)))
    assert rmse < bound, rmse
    assert tr.switched.sum() == 4          # four passages through z_s
    assert tr.valid.all()
    # away from the peak zone the estimate is good to noise level
    far = np.abs(z_true - cal.z_s) > 1.5
    assert np.sqrt(np.mean(err[far] ** 2)) < 15 * noise
    assert np.all(tr.branch[z_true < cal.z_s - 1.5] == 1)
    assert np.all(tr.branch[z_true > cal.z_s + 1.5] == 2)


def test_hovering_past_the_peak_switches_once():
    # cross the peak, then stay near the zone's edge: noise flickers back into
    # the zone must not switch back (re-arming rule)
    cal = calibrate_global(*_calibration(4, 0.02))
    rng = np.random.default_rng(4)
    z = np.concatenate([np.linspace(-6, 0.9, 60), np.full(200, 0.9)])
    phi = gaussian_sum(z, A, B, C) * (1 + 0.02 * rng.normal(size=z.size))
    tr = track_global(cal, phi, z0=-6.0)
    assert tr.switched.sum() == 1
    assert np.all(tr.branch[70:] == 2)
    assert np.abs(tr.z[70:] - 0.9).max() < 0.5


def test_fast_motion_jumps_over_the_peak(cal):
    # 1.3 um per frame: the peak zone is skipped between two frames
    z_true = np.concatenate([np.arange(-7.0, 6.0, 1.3), np.arange(6.0, -7.0, -1.3)])
    tr = track_global(cal, gaussian_sum(z_true, A, B, C), z0=z_true[0])
    assert tr.switched.sum() == 2
    far = np.abs(z_true - cal.z_s) > 0.5       # the flat top is uncertain by ~noise/curvature
    np.testing.assert_allclose(tr.z[far], z_true[far], atol=0.1)
    np.testing.assert_allclose(tr.z, z_true, atol=0.3)


def test_turn_around_away_from_the_peak_keeps_the_branch(cal):
    z_true = np.concatenate([np.linspace(-8, -2, 40), np.linspace(-2, -8, 40)])
    tr = track_global(cal, gaussian_sum(z_true, A, B, C), z0=-8.0)
    assert not tr.switched.any() and np.all(tr.branch == 1)
    np.testing.assert_allclose(tr.z, z_true, atol=0.05)


def test_nan_sharpness_is_invalid_and_held(cal):
    tr = GlobalDepthTracker(cal, z0=-5.0)
    e = tr.update(gaussian_sum(-4.8, A, B, C))
    assert e.valid and e.value == pytest.approx(-4.8, abs=0.05)
    bad = tr.update(float("nan"))
    assert not bad.valid and "not finite" in bad.reason
    assert bad.value == e.value and bad.branch == 1
    nxt = tr.update(gaussian_sum(-4.6, A, B, C))
    assert nxt.valid and nxt.value == pytest.approx(-4.6, abs=0.05)
    # before any estimate the held value is NaN
    fresh = GlobalDepthTracker(cal)
    assert np.isnan(fresh.update(np.inf).value)


def test_below_calibrated_range_is_invalid(cal):
    tr = GlobalDepthTracker(cal, z0=-9.0)
    e = tr.update(0.0)
    assert not e.valid and "below the calibrated range" in e.reason
    assert e.value == pytest.approx(cal.z_range[0])


def test_never_peaking_calibration_is_a_clear_error():
    z = np.linspace(-10, 10, 100)
    with pytest.raises(ConfigError, match="never peaks"):
        calibrate_global(z, 100 + 20 * z)              # monotone
    with pytest.raises(ConfigError, match="never peaks"):
        calibrate_global(z, gaussian_sum(z, [100.0], [14.0], [4.0]))   # peak beyond the scan
    with pytest.raises(ConfigError, match="flat"):
        calibrate_global(z, np.full(100, 5.0))
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="never peaks"):
        calibrate_global(z, 50 + rng.normal(0, 1.0, 100))   # flat plus noise


def test_calibration_bad_input():
    z = np.linspace(-10, 10, 100)
    phi = gaussian_sum(z, [100.0], [0.0], [3.0])
    with pytest.raises(ConfigError, match="calibration.z"):
        calibrate_global(z, phi[:-1])
    with pytest.raises(ConfigError, match="finite"):
        calibrate_global(z[:6], phi[:6] * np.nan)
    # NaN samples are dropped and counted
    phi2 = phi.copy()
    phi2[::10] = np.nan
    assert calibrate_global(z, phi2).n_dropped == 10
    with pytest.raises(ConfigError, match="lut_size"):
        calibrate_global(z, phi, lut_size=4)


def test_tracker_bad_parameters(cal):
    with pytest.raises(ConfigError, match="calibration"):
        GlobalDepthTracker({"z_s": 0})
    with pytest.raises(ConfigError, match="zone_exit"):
        GlobalDepthTracker(cal, zone_enter=3, zone_exit=2)
    with pytest.raises(ConfigError, match="zone_rearm"):
        GlobalDepthTracker(cal, zone_rearm=1.0)
    with pytest.raises(ConfigError, match="velocity_smoothing"):
        GlobalDepthTracker(cal, velocity_smoothing=0)
    with pytest.raises(ConfigError, match="z0"):
        GlobalDepthTracker(cal, z0=float("nan"))


def test_global_sharpness_from_frames():
    rng = np.random.default_rng(5)
    base = rng.random((48, 64))
    frames = np.stack([ndimage.gaussian_filter(base, s) for s in (0.5, 1.0, 2.0, 3.0)])
    phi = global_sharpness(frames)
    assert phi.shape == (4,)
    assert np.all(np.diff(phi) < 0)            # more blur, less sharpness
    assert phi[1] == pytest.approx(measure("GDER", frames[1]))
    assert global_sharpness(frames, "GLVN")[0] == pytest.approx(measure("GLVN", frames[0]))
    with pytest.raises(KeyError):
        global_sharpness(frames, "NOPE")


def test_end_to_end_on_frames_of_a_two_faced_transparent_object():
    """Frames -> GDER -> calibration -> tracking, with a blur-law focus curve.

    Two textured layers 5.6 um apart (the top and bottom faces seen through a
    transparent object), each blurred by sigma = 0.6 + 0.8 |z - z_face| px:
    the global curve has a dominant peak and a secondary one, which makes
    data set 1 non-invertible beyond the dip between them. The calibration
    reports that monotone range; inside it the trajectory is recovered.
    """
    rng = np.random.default_rng(0)
    t1, t2 = rng.random((64, 64)), rng.random((64, 64))
    noise = np.random.default_rng(1)

    def frame(z):
        img = (100 + 30 * ndimage.gaussian_filter(t1, 0.6 + 0.8 * abs(z), mode="wrap")
               + 15 * ndimage.gaussian_filter(t2, 0.6 + 0.8 * abs(z + 5.6), mode="wrap"))
        return img + noise.normal(0, 0.05, img.shape)

    zc = np.concatenate([np.linspace(-10, 6, 80), np.linspace(6, -10, 80)])
    cal = calibrate_global(zc, global_sharpness([frame(z) for z in zc]))
    assert cal.global_fit.n >= 2 and cal.global_fit.r2 > 0.99
    assert cal.z_s == pytest.approx(0.0, abs=0.05)
    lo, hi = cal.monotone_range
    assert -4.0 < lo < -2.0 and hi == pytest.approx(6.0)
    assert cal.cut_fraction[0] > 0.5 and cal.cut_fraction[1] == 0.0
    t = np.arange(200)
    z_true = np.interp(t, [0, 50, 100, 150, 200], [-2.0, 4.0, -2.0, 4.0, -2.0])
    tr = track_global(cal, global_sharpness([frame(z) for z in z_true]), z0=z_true[0])
    assert tr.valid.all() and tr.switched.sum() == 4
    assert np.sqrt(np.mean((tr.z - z_true) ** 2)) < 0.1
    far = GlobalDepthTracker(cal, z0=-2.0).update(global_sharpness([frame(-10.0)])[0])
    assert not far.valid and far.value == pytest.approx(lo)


def test_a_measured_branch_overrides_the_rules(cal):
    """update(phi, branch=...) takes the branch given (e.g. by the phase sign); the
    candidates are the two branches' depths of one sharpness."""
    tr = GlobalDepthTracker(cal, z0=cal.z_s - 3.0)
    phi = float(gaussian_sum(np.array([cal.z_s - 2.0]), A, B, C)[0])
    z1, z2 = tr.candidates(phi)
    assert z1 < cal.z_s < z2
    e = tr.update(phi)                       # the rules keep branch 1
    assert e.branch == 1 and e.value == pytest.approx(z1)
    e = tr.update(phi, branch=2)             # measured: beyond the split
    assert e.branch == 2 and e.switched and e.value == pytest.approx(z2)
    assert tr.update(phi).branch == 2        # and the state follows
    with pytest.raises(ConfigError, match="branch"):
        tr.update(phi, branch=3)


def test_a_measured_branch_inside_the_peak_zone_is_not_undone(cal):
    """Up through z_s; one correct measured branch just past the peak, then the rules
    alone: the zone's passage-on-leaving must not switch back (a review found it did)."""
    z_true = np.linspace(cal.z_s - 4.0, cal.z_s + 4.0, 81)
    phi = gaussian_sum(z_true, A, B, C)
    plain = track_global(cal, phi, z0=float(z_true[0]))
    tr = GlobalDepthTracker(cal, z0=float(z_true[0]))
    i_meas = int(np.argmax(z_true > cal.z_s + 0.3))
    out = [tr.update(p, branch=2 if i == i_meas else None) for i, p in enumerate(phi)]
    z = np.array([e.value for e in out])
    far = np.abs(z_true - cal.z_s) > 1.0
    np.testing.assert_allclose(z[far], z_true[far], atol=0.1)
    np.testing.assert_allclose(plain.z[far], z_true[far], atol=0.1)
    assert out[-1].branch == 2


# two faces seen apart: a dominant peak at +3 and a separate, lower one at -6
A2, B2, C2 = np.array([1000.0, 600.0]), np.array([3.0, -6.0]), np.array([1.6, 1.8])


def _two_peaks(seed=0, noise=0.01):
    rng = np.random.default_rng(seed)
    z = np.concatenate([np.linspace(-12, 8, 161), np.linspace(8, -12, 161)])
    return z, gaussian_sum(z, A2, B2, C2) * (1 + noise * rng.normal(size=z.size))


def test_split_at_the_peak_climbed_from_the_start():
    """``split_near``: a sequence on the flanks of the lower peak is tracked there;
    split at the dominant peak it is not (its branch 1 ends at the dip)."""
    z, phi = _two_peaks()
    dom = calibrate_global(z, phi)
    low = calibrate_global(z, phi, split_near=-8.5)
    assert dom.z_s == pytest.approx(3.0, abs=0.1)
    assert low.z_s == pytest.approx(-6.0, abs=0.1)
    assert low.phi_s == pytest.approx(600.0, rel=0.02)
    lo, hi = low.monotone_range
    assert lo == pytest.approx(-12.0, abs=0.1) and -3.5 < hi < -1.0   # up to the dip
    # climbing from the dominant peak's flank gives the dominant split
    assert calibrate_global(z, phi, split_near=5.0).z_s == pytest.approx(dom.z_s, abs=1e-6)
    # a triangle over the lower peak
    traj = np.r_[np.linspace(-9.0, -3.5, 30), np.linspace(-3.5, -9.0, 30)]
    seq = gaussian_sum(traj, A2, B2, C2) * (1 + 0.005 * np.random.default_rng(1).normal(size=60))
    err_low = track_global(low, seq, z0=traj[0]).z - traj
    err_dom = track_global(dom, seq, z0=traj[0]).z - traj
    assert np.sqrt(np.mean(err_low ** 2)) < 0.3
    assert np.sqrt(np.mean(err_dom ** 2)) > 3.0
    with pytest.raises(ConfigError, match="split_near"):
        calibrate_global(z, phi, split_near=float("nan"))


def test_split_near_a_flat_tail_is_a_clear_error():
    z = np.linspace(-10, 10, 201)
    phi = gaussian_sum(z, np.array([1000.0]), np.array([9.0]), np.array([2.0])) + 5.0
    # climbing from -10 reaches the only peak (the dominant one): fine
    assert calibrate_global(z, phi, split_near=-10.0).z_s == pytest.approx(9.0, abs=0.1)
    # a wiggle on the flat tail is no peak: the climb goes on to the real one
    phi2 = phi + 0.3 * np.exp(-((z + 6.0) / 0.5) ** 2)
    assert calibrate_global(z, phi2, split_near=-6.5).z_s == pytest.approx(9.0, abs=0.1)
    # a sharpness with no inner peak at all (monotone): a clear error
    with pytest.raises(ConfigError, match="split_near.*no peak inside the scan"):
        calibrate_global(z, 100.0 + z, split_near=0.0)


def test_a_sharpness_only_the_other_branch_reaches_switches():
    """Rule 5: started on the wrong branch (branch 2 of the lower peak, which ends at
    the dip), the sharpness of the object moving down branch 1 soon falls below all
    branch 2 holds: one frame is flagged out of range, the second switches, and the
    jump is no velocity."""
    z, phi = _two_peaks()
    low = calibrate_global(z, phi, split_near=-8.5)
    assert low.phi_range(1)[0] < low.phi_range(2)[0]
    zs = np.linspace(-6.5, -11.0, 16)
    tr = GlobalDepthTracker(low, initial_branch=2)
    ests = [tr.update(float(gaussian_sum(q, A2, B2, C2))) for q in zs]
    k = next(i for i, e in enumerate(ests) if e.branch == 1)
    assert ests[k].switched and "only branch 1" in ests[k].reason
    assert not ests[k - 1].valid and ests[k - 2].valid
    assert all(e.branch == 1 and e.valid for e in ests[k:])
    np.testing.assert_allclose([e.value for e in ests[k:]], zs[k:], atol=0.1)
    assert -1.0 < tr.v < 0.0                   # the jump did not enter it; mirrored: moving down
    off = GlobalDepthTracker(low, initial_branch=2, range_switch_frames=None)
    assert all(off.update(float(gaussian_sum(q, A2, B2, C2))).branch == 2 for q in zs)
    with pytest.raises(ConfigError, match="range_switch_frames"):
        GlobalDepthTracker(low, range_switch_frames=0)


def test_leaving_the_range_from_a_known_start_is_flagged_not_mirrored():
    """With a known start the branch is no guess: an object that leaves the scanned
    range on one branch is flagged out of range (clamped), never switched to the
    other branch, and is tracked again when it comes back."""
    z, phi = _calibration()
    keep = (z >= -10.0) & (z <= 5.0)
    c = calibrate_global(z[keep], phi[keep])
    hi = c.monotone_range[1]
    traj = np.r_[np.linspace(1.5, 7.0, 12), np.linspace(7.0, 2.0, 12)]
    tr = track_global(c, gaussian_sum(traj, A, B, C), z0=1.5)
    out = traj > hi + 0.2
    assert out.any() and not tr.valid[out].any()
    assert np.all(tr.branch == 2)
    np.testing.assert_allclose(tr.z[out], hi, atol=0.05)
    back = traj < hi - 0.2
    np.testing.assert_allclose(tr.z[back], traj[back], atol=0.1)


def test_climb_goes_uphill_and_prominence_is_the_higher_saddle():
    """From a point nearer the lower peak but on the higher one's slope, the climb
    reaches the higher peak; a shoulder on the dominant peak's flank is no peak of
    its own (its prominence is measured to the saddle, not to the far tail)."""
    z = np.linspace(-12, 10, 441)
    a, b, c = np.array([600.0, 1000.0]), np.array([-6.0, 3.0]), np.array([1.0, 3.0])
    phi = gaussian_sum(z, a, b, c)
    # at -3.5 the narrow peak at -6 is 2.5 um away, the wide one at +3 6.5 um: uphill is +3
    assert calibrate_global(z, phi, split_near=-3.5).z_s == pytest.approx(3.0, abs=0.1)
    assert calibrate_global(z, phi, split_near=-6.5).z_s == pytest.approx(-6.0, abs=0.1)
    # prominence: to the higher of the two saddles (scipy's definition)
    from scipy.signal import peak_prominences
    from estimators.depth.global_depth import _prominence
    f = np.array([0.0, 5.0, 1.0, 3.0, 2.0, 10.0, 0.0])
    assert _prominence(f, 3) == pytest.approx(1.0)          # 3 - max(1, 2), not 3 - 1
    assert _prominence(f, 5) == pytest.approx(10.0)
    assert _prominence(f, 1) == pytest.approx(peak_prominences(f, [1])[0][0])
    rng = np.random.default_rng(5)
    g = np.cumsum(rng.normal(size=300))
    inner = [j for j in range(1, 299) if g[j] > g[j - 1] and g[j] > g[j + 1]]
    np.testing.assert_allclose([_prominence(g, j) for j in inner], peak_prominences(g, inner)[0])


def test_split_for_start():
    from dataclasses import replace
    from estimators.depth import split_for_start
    z, phi = _two_peaks()
    dom = calibrate_global(z, phi)
    np.testing.assert_allclose(dom.samples[0], z[np.isfinite(phi)])     # the samples it keeps
    low, note = split_for_start(dom, -8.5)
    assert low.z_s == pytest.approx(-6.0, abs=0.1) and "climbed from the start" in note
    assert low.focus_code == dom.focus_code
    same, note = split_for_start(dom, 5.0)
    assert same is dom and note.startswith("dominant peak (climbed")
    for start in (None, float("nan")):
        assert split_for_start(dom, start) == (dom, "dominant peak (no start depth)")
    # the samples travel with the calibration's JSON, and a split needs them
    back = GlobalDepthCalibration.from_dict(json.loads(json.dumps(dom.to_dict())))
    np.testing.assert_allclose(back.samples[1], dom.samples[1])
    assert split_for_start(back, -8.5)[0].z_s == pytest.approx(low.z_s)
    with pytest.raises(ConfigError, match="samples"):
        split_for_start(replace(dom, samples=None), -8.5)
    with pytest.raises(ConfigError, match="samples"):
        replace(dom, samples=(z, phi[:-1]))


def test_branch_is_guess_lifecycle(cal):
    """A branch is a guess with no start depth or a start inside the peak zone; a
    measured branch ends it; a known start outside the zone never is one."""
    phi_peak = float(cal.phi_s)
    phi_flank = float(gaussian_sum(cal.z_s - 3.0, A, B, C))
    assert GlobalDepthTracker(cal).branch_is_guess                 # no start depth
    known = GlobalDepthTracker(cal, z0=cal.z_s - 3.0)
    known.update(phi_flank)
    assert not known.branch_is_guess
    at_peak = GlobalDepthTracker(cal, z0=cal.z_s)
    assert not at_peak.branch_is_guess
    at_peak.update(phi_peak)                                       # first frame in the zone
    assert at_peak.branch_is_guess
    at_peak.update(phi_peak, branch=2)
    assert not at_peak.branch_is_guess
