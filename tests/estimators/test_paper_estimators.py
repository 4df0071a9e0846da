"""The paper's methods as protocol estimators, on synthetic frames (no renderer)."""
import numpy as np
import pytest
from scipy import ndimage

from estimators.paper import GlobalDepthEstimator, LocalDepthEstimator
from estimators.protocol import CalibrationRun, Clicks, Estimator, InitialGuess
from scenes.camera import Camera, Microscope, project
from scenes.errors import ConfigError
from scenes.gear import build_gear

MICRO = Microscope(camera=Camera(width=400, height=320))


def synthetic_frame(model, stage_z, rng, k=MICRO.optics.axial_scale, z_focus0=0.0, noise=0.01):
    """Grey background; a small textured patch at every tooth corner, blurred by
    an amount that grows with the corner's own depth from focus, the top and
    bottom corner of a tooth superimposed as under parallel projection."""
    H, W = MICRO.camera.shape
    img = np.ones((H, W))
    uv = project(model.feature_points, np.eye(3), np.zeros(3), MICRO)
    depth = model.feature_points[:, 2] + k * stage_z - z_focus0
    tex = np.random.default_rng(0).normal(0, 1, (9, 9))
    for (u, v), d in zip(uv, depth):
        patch = np.zeros((41, 41))
        patch[16:25, 16:25] = tex
        patch = ndimage.gaussian_filter(patch, 0.6 + 0.9 * abs(d))
        r, c = int(round(v)) - 20, int(round(u)) - 20
        img[r:r + 41, c:c + 41] += 0.5 * patch
    return img * 1000 + rng.normal(0, noise * 1000, img.shape)


@pytest.fixture(scope="module")
def setup():
    model = build_gear()
    rng = np.random.default_rng(1)
    z_cal = np.concatenate([np.linspace(-10, 10, 41), np.linspace(10, -10, 41)[1:]])
    frames = np.stack([synthetic_frame(model, z, rng) for z in z_cal])
    names = model.select("*_tip_*_top")[:8]
    uv = project(model.feature_points[model.feature_index(names)], np.eye(3), np.zeros(3), MICRO)
    clicks = Clicks(names=names, uv=uv + rng.normal(0, 0.5, uv.shape))
    return model, z_cal, frames, clicks, rng


def test_local_estimator_recovers_feature_depths_near_focus(setup):
    model, z_cal, frames, clicks, rng = setup
    est = LocalDepthEstimator(features="t0*_tip_a_*")
    assert isinstance(est, Estimator)
    info = est.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    assert all(info["success"])
    # in focus where the depth is 0: top corners (z = +5.6) at k s = -5.6 - C ...
    k = MICRO.optics.axial_scale
    b = np.array(info["b_depth"])
    zw = model.feature_points[est.idx, 2]
    assert np.allclose(b, -zw + np.median(b + zw), atol=0.5)   # the faces' foci 11.2 um apart
    # track the top face through its focus (stage z = -5.6 / k puts it in focus)
    top = LocalDepthEstimator()
    top.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    z0 = -5.6 / k
    top.reset(InitialGuess(MICRO, model, clicks, stage_z=z0 - 1.5))
    s = z0 - 1.5 * np.cos(np.linspace(0, 2 * np.pi, 30))
    errs, fresh = [], 0
    for z in s:
        e = top.estimate(synthetic_frame(model, z, rng))
        true = model.feature_points[:, 2] + k * z
        ok = np.isfinite(e.feature_depth)
        fresh += ok.sum()
        errs.append((e.feature_depth - true)[ok])
        assert np.all(np.isnan(e.feature_depth[~np.isin(np.arange(len(true)), top.idx)]))
    errs = np.concatenate(errs)
    assert fresh > 0.5 * 30 * len(top.idx)
    assert np.sqrt(np.mean(errs ** 2)) < 0.3


def test_global_estimator_follows_a_stage_ramp(setup):
    model, z_cal, frames, clicks, rng = setup
    est = GlobalDepthEstimator()
    est.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    lo, hi = est.calibration.monotone_range
    est.reset(InitialGuess(MICRO, model, clicks, stage_z=lo + 0.5))
    zs = np.linspace(lo + 0.5, est.calibration.z_s - 0.5, 12)
    out = np.array([est.estimate(synthetic_frame(model, z, rng)).stage_z for z in zs])
    assert np.sqrt(np.mean((out - zs) ** 2)) < 0.5
    assert est.split_note == "dominant peak" and est.sequence_calibration is est.calibration
    # split at the start: this curve has one peak, which the climb reaches
    st = GlobalDepthEstimator(split="start")
    st.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    st.reset(InitialGuess(MICRO, model, clicks, stage_z=lo + 0.5))
    assert "climbed from the start" in st.split_note
    assert st.sequence_calibration.z_s == pytest.approx(st.calibration.z_s)
    with pytest.raises(ConfigError, match="split"):
        GlobalDepthEstimator(split="middle")


def test_bad_frames_are_flagged_not_crashing(setup):
    model, z_cal, frames, clicks, rng = setup
    est = LocalDepthEstimator(features="t00_tip_*")
    est.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    est.reset(InitialGuess(MICRO, model, clicks, stage_z=0.0))
    e = est.estimate(np.zeros((10, 10)))
    assert not e.valid and "shape" in e.reason
    g = GlobalDepthEstimator()
    g.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    g.reset(InitialGuess(MICRO, model, clicks, stage_z=0.0))
    bad = frames[0].copy()
    bad[3, 3] = np.nan
    e = g.estimate(bad)
    assert not e.valid and "NaN" in e.reason
    with pytest.raises(ValueError, match="clicks"):
        LocalDepthEstimator().calibrate(CalibrationRun(frames, z_cal, MICRO, model, None))


def test_rigid_side_rule_follows_a_sine_through_focus(setup):
    """All top-face features share the side of focus: through focus and back,
    the rigid rule keeps their depths on the true side."""
    model, z_cal, frames, clicks, rng = setup
    k = MICRO.optics.axial_scale
    z0 = -5.6 / k                                   # the top face in focus
    est = LocalDepthEstimator(rigid=True)
    est.calibrate(CalibrationRun(frames, z_cal, MICRO, model, clicks))
    s = z0 + 2.5 * np.cos(np.linspace(0, 4 * np.pi, 48))   # starts 2.5 um off focus
    est.reset(InitialGuess(MICRO, model, clicks, stage_z=s[0]))
    wrong = total = 0
    for z in s:
        e = est.estimate(synthetic_frame(model, z, rng))
        true = model.feature_points[:, 2] + k * z
        m = np.isfinite(e.feature_depth) & (e.feature_depth != 0) & (np.abs(true) > 1.0)
        wrong += int((np.sign(e.feature_depth[m]) != np.sign(true[m])).sum())
        total += int(m.sum())
    assert total > 100
    assert wrong / total < 0.05


def test_rigid_side_rule_on_magnitudes_alone():
    """Magnitudes only (the sharpness cannot sign them): a common depth going
    3, 2, 1, peak, peak, -1, -2 is signed by continuity and by the passage."""
    from types import SimpleNamespace
    from estimators.depth import RigidSide
    F = 4
    tr = SimpleNamespace(calibration=SimpleNamespace(b=np.zeros(F)), z=np.zeros(F),
                         branch=np.ones(F, int))
    rule = RigidSide(d0=3.5)
    truth = [3.0, 2.0, 1.0, 0.0, 0.0, -1.0, -2.0, -2.5]
    got = []
    for D in truth:
        mags = np.abs(D) + np.array([0.0, 0.1, -0.1, 0.05])
        d = np.where(np.arange(F) % 2 == 0, mags, -mags)   # per-feature sides scrambled
        if D == 0.0:
            d = np.zeros(F)
        out, side = rule.apply(d, tr)
        got.append(np.median(out))
        if D != 0.0:
            assert np.all(np.sign(out) == np.sign(D))
            assert np.all(tr.branch == np.sign(D))
    assert np.allclose(got, truth, atol=0.11)
    # a stay at the peak entered while moving away from focus is a turn-around
    rule = RigidSide(d0=0.5)
    for D in (1.0, 2.0):
        rule.apply(np.full(F, D), tr)
    rule.apply(np.zeros(F), tr)
    out, _ = rule.apply(np.full(F, 1.0), tr)
    assert np.all(out > 0)


def test_global_estimator_split_at_the_start(setup, monkeypatch):
    """GlobalDepthEstimator(split="start") tracks with the peak climbed from the start
    (a two-faced curve, its sharpness values standing in for the frames')."""
    import estimators.paper as paper
    from estimators.depth.gaussians import gaussian_sum
    model, z_cal, frames, clicks, rng = setup
    a, b, c = np.array([1000.0, 600.0]), np.array([3.0, -6.0]), np.array([1.6, 1.8])
    z = np.r_[np.linspace(-12, 8, 161), np.linspace(8, -12, 161)]
    monkeypatch.setattr(paper, "global_sharpness", lambda fr, *a_, **k: gaussian_sum(z, a, b, c))
    for split, z_s in (("start", -6.0), ("dominant", 3.0)):
        est = GlobalDepthEstimator(split=split)
        est.calibrate(CalibrationRun(frames[:1].repeat(len(z), 0), z, MICRO, model, clicks))
        est.reset(InitialGuess(MICRO, model, clicks, stage_z=-8.5))
        assert est.tracker.calibration is est.sequence_calibration
        assert est.sequence_calibration.z_s == pytest.approx(z_s, abs=0.1)
