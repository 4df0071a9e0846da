"""PaperTracker: calibration, reset, tracking and bad frames on synthetic brightfield frames.

The frames come from :mod:`estimators.synthetic` (shared with
``benchmarks/bench_tracker.py``): a thin gear's silhouette with a
difference-of-Gaussians rim whose blur grows with the depth of its top face,
riding the stage (top face in focus at stage 0).
"""
import json

import cv2
import numpy as np
import pytest

from scenes.camera import project
from scenes.errors import ConfigError
from estimators.depth import LocalDepthCalibration, OK, PEAK
from estimators.pose.orientation import symmetric_geodesic_deg
from estimators.protocol import (CalibrationRun, Estimate, Estimator, InitialGuess,
                                 load_estimator)
from estimators.synthetic import (GEAR, K_AX, MIC, R_CAL, REND, S_CAL, T_CAL_XY, TZ0,
                                  clicks_for, render, sequence, true_depths, world_t)
from estimators.tracker import PaperTracker, TrackerState, depth_calibration_from_stage

# these frames model an absorbing rim (DoG + 3 % attenuation), for which the zero
# crossing is the edge; the tracker's default, the phase boundary, is for pure phase
# objects (rendered frames): test_phase_object_with_the_default_contour runs it on the
# same scene without the attenuation (absorb=0), where the frames obey the TIE
DOG = {"contour_params": {"threshold": "otsu", "boundary": "zero_crossing"}}


@pytest.fixture(scope="module")
def calibrated():
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                       for i, s in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    tr = PaperTracker(**DOG)
    info = tr.calibrate(run)
    return tr, info


@pytest.fixture(scope="module")
def tracked(calibrated):
    tr, _ = calibrated
    s, poses = sequence()
    R0, t0 = poses[0]
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(R0, t0, seed=2),
                          stage_z=float(s[0])))
    ests = [tr.estimate(render(R, t, s[i], seed=500 + i)) for i, (R, t) in enumerate(poses)]
    return tr, s, poses, ests


def test_protocol_and_loader():
    assert isinstance(PaperTracker(), Estimator)
    obj = load_estimator("estimators.tracker:PaperTracker", window_size=11)
    assert isinstance(obj, PaperTracker) and obj.window_size == 11
    with pytest.raises(RuntimeError, match="calibrate"):
        PaperTracker().reset(InitialGuess(microscope=MIC, model=GEAR))
    with pytest.raises(RuntimeError, match="reset"):
        PaperTracker().estimate(np.zeros(MIC.camera.shape))


def test_depth_calibration_from_stage():
    F = 3
    cal = LocalDepthCalibration(feature_names=["a", "b", "c"], a=np.ones(F), b=[1.0, -2.0, np.nan],
                                c=[2.0, 1.0, np.nan], offset=np.zeros(F), rmse=np.full(F, 0.1),
                                r2=np.ones(F), n_points=np.full(F, 9), success=[True, True, False],
                                depth_range=[[-8, 8], [-8, 8], [np.nan, np.nan]])
    d = depth_calibration_from_stage(cal, 0.88)
    np.testing.assert_allclose(d.b[:2], 0.0)
    np.testing.assert_allclose(d.c[:2], [1.76, 0.88])
    np.testing.assert_allclose(d.depth_range[0], [0.88 * -9, 0.88 * 7])
    assert np.isnan(d.b[2]) and list(d.calibrated) == [True, True, False]
    # the same curve: sharpness at stage s equals the depth model at k (s - b)
    s = np.linspace(-5, 5, 11)
    np.testing.assert_allclose(cal.model(s[:, None])[:, :2],
                               d.model(0.88 * (s[:, None] - np.nan_to_num(cal.b)))[:, :2])


def test_calibration(calibrated):
    tr, info = calibrated
    json.dumps(info, allow_nan=False)                 # JSON-serialisable, no NaN
    assert len(info["phi"]) == len(S_CAL) == len(info["stage_z"])
    assert np.asarray(info["local_phi"], dtype=float).shape == (len(S_CAL), 32)
    # the static pose: registration + templates, mirror twin settled by the b_i
    R, t = tr.calibration_pose
    assert symmetric_geodesic_deg(R, R_CAL, GEAR.symmetries) < 1.0
    assert info["mirror"]["decided_by"].startswith("registration")
    assert np.isnan(t[2])
    # the refinement scored above min_template_score (a sharp DoG mask): used
    assert info["template"]["used"] and info["template"]["score"] >= tr.min_template_score
    assert np.hypot(*(t[:2] - T_CAL_XY)) * MIC.K[0, 0] < 0.5
    # global: the top face is in focus near stage 0
    assert abs(tr.global_calibration.z_s) < 0.5
    # local: b_i is the stage position where feature i is in focus
    cs, cd = tr.local_calibration_stage, tr.local_calibration
    names = cs.feature_names
    assert names == GEAR.select("*_top") and cs.calibrated.all()
    d0 = true_depths(R_CAL, world_t(T_CAL_XY, 0.0), 0.0)[GEAR.feature_index(names)]
    b_true = -d0 / K_AX                     # depth k s + d0 = 0
    assert np.max(np.abs(cs.b - b_true)) < 0.3
    np.testing.assert_allclose(cd.b, 0.0)
    np.testing.assert_allclose(cd.c, K_AX * cs.c)
    # the origin's in-focus stage position, from the b_i and the pose
    s0_true = -TZ0 / K_AX                   # origin depth k s + TZ0 = 0
    assert abs(info["origin_focus_stage"] - s0_true) < 0.3


def test_tracks_a_sequence(tracked):
    tr, s, poses, ests = tracked
    assert all(e.valid for e in ests), [e.reason for e in ests if not e.valid]
    rot = np.array([symmetric_geodesic_deg(e.R, R, GEAR.symmetries) for e, (R, _) in zip(ests, poses)])
    uv_true = np.array([project(np.zeros((1, 3)), R, t, MIC)[0] for R, t in poses])
    uv = np.array([e.uv for e in ests])
    duv = np.linalg.norm(uv - uv_true, axis=1)
    sz = np.array([e.stage_z for e in ests])
    rmse = float(np.sqrt(np.mean((sz - s) ** 2)))
    assert rot.max() < 1.0, rot
    assert duv.max() < 0.5, duv
    assert rmse < 0.3, rmse
    assert all(np.isnan(e.t[2]) for e in ests)
    # feature depths of the tracked top-face corners, NaN elsewhere
    idx = GEAR.feature_index(GEAR.select("*_top"))
    other = np.setdiff1d(np.arange(64), idx)
    fd = np.array([e.feature_depth for e in ests])
    assert fd.shape == (len(ests), 64) and np.isnan(fd[:, other]).all()
    truth = np.array([true_depths(R, t, s[i]) for i, (R, t) in enumerate(poses)])
    err = np.abs(fd[:, idx] - truth[:, idx])
    fin = np.isfinite(err)
    assert fin.mean() > 0.8
    assert np.median(err[fin]) < 0.3 and np.percentile(err[fin], 90) < 1.2
    st = np.array([e.extra["feature_status"] for e in ests])
    assert np.all(st[:, other] == -1)
    assert np.all(np.isfinite(fd[:, idx]) == np.isin(st[:, idx], (OK, PEAK)))
    # the carried state
    S = tr.state
    assert isinstance(S, TrackerState)
    assert S.frame == len(ests) and S.n_valid == len(ests) and S.missed == 0
    np.testing.assert_allclose(S.R, ests[-1].R)
    np.testing.assert_allclose(S.uv, ests[-1].uv)
    assert S.kalman_x.shape == (12,) and S.kalman_P.shape == (12, 12)
    assert S.stage_z == ests[-1].stage_z and S.global_branch in (1, 2)
    assert S.global_split == tr.sequence_global_calibration.z_s
    assert S.global_branch_is_guess is False            # a known start below the peak
    np.testing.assert_allclose(S.contour_bias_px, ests[-1].extra["contour_bias_px"])
    S.R[:] = 0.0                                # a snapshot: the tracker is unaffected
    assert np.allclose(tr.state.R, ests[-1].R)


def test_stage_fusion_weights_and_gates(tracked):
    """_fused_stage: the global and local stage positions by inverse variance, the
    global one's from the sharpness noise over the model's slope: on a steep flank
    the global one rules, at the flat peak the local one; a local stage too far
    from the global one or inconsistent with the frame's sharpness is not used;
    estimate() reports the fused value."""
    from types import SimpleNamespace
    tr = tracked[0]
    cal = tr.sequence_global_calibration
    b = tr.local_calibration_stage.b
    R = tr.calibration_pose[0]
    k = MIC.optics.axial_scale
    fresh = np.isfinite(b)
    loc_for = lambda s_l: SimpleNamespace(z=np.where(fresh, k * (s_l - b), np.nan),  # noqa: E731
                                          extrapolated=np.zeros(len(b), bool))
    grid = np.linspace(*cal.monotone_range, 401)
    slope = np.abs(np.gradient(cal.model(grid), grid))
    steep = float(grid[np.argmax(slope)])
    noise = tr._global.noise
    d = noise / slope.max()                   # one global sigma off: consistent
    st, info = tr._fused_stage(steep, float(cal.model(steep)), loc_for(steep + d), fresh, R)
    assert info["stage_from"] == "fused" and info["stage_local"] == pytest.approx(steep + d)
    assert info["stage_global_sigma"] == pytest.approx(d, rel=0.05)
    assert info["stage_global_sigma"] < info["stage_local_sigma"]
    assert abs(st - steep) < abs(st - (steep + d))
    zs = float(cal.z_s)
    off = np.linspace(0.0, 2.0, 2001)
    d0 = float(off[np.argmax(cal.model(zs) - cal.model(zs + off) >= noise)])   # one noise down
    assert d0 > 0
    st, info = tr._fused_stage(zs, float(cal.model(zs)), loc_for(zs + d0), fresh, R)
    assert info["stage_from"] == "fused" and info["stage_global_sigma"] > 10 * info["stage_local_sigma"]
    assert st == pytest.approx(zs + d0, abs=0.01 * d0 + 1e-3)
    st, info = tr._fused_stage(zs, float(cal.model(zs)), loc_for(zs + 5.0), fresh, R)
    assert st == zs and info["stage_from"].startswith("global (local too far")
    st, info = tr._fused_stage(zs, float(cal.model(zs)) * 0.5, loc_for(zs + d0), fresh, R)
    assert st == zs and "inconsistent" in info["stage_from"]
    st, info = tr._fused_stage(zs, 1.0, loc_for(zs), np.zeros_like(fresh), R)
    assert st == zs and info["stage_from"] == "global"
    # extrapolated depths are left out of the local stage
    lo = loc_for(zs + d0)
    lo.extrapolated = fresh.copy()
    assert tr._fused_stage(zs, float(cal.model(zs)), lo, fresh, R)[1]["stage_from"] == "global"
    with pytest.raises(ConfigError, match="stage_fusion"):
        PaperTracker(stage_fusion="yes")
    with pytest.raises(ConfigError, match="stage_fusion_max_gap_um"):
        PaperTracker(stage_fusion_max_gap_um=0.0)


def test_estimate_reports_the_fused_stage(tracked, monkeypatch):
    """The plumbing: Estimate.stage_z and the carried state are _fused_stage's value,
    with the same keys in ``extra`` on every frame."""
    tr, s, poses, ests = tracked
    keys = {"stage_global", "stage_local", "stage_local_sigma", "stage_global_sigma", "stage_from"}
    assert all(keys <= set(e.extra) for e in ests)
    monkeypatch.setattr(tr, "_fused_stage", lambda s_g, phi, loc, fresh, R: (
        s_g + 0.123, {"stage_global": s_g, "stage_local": s_g + 0.123, "stage_local_sigma": 0.1,
                      "stage_global_sigma": 0.1, "stage_from": "fused"}))
    R, t = poses[-1]
    e = tr.estimate(render(R, t, s[-1], seed=777))
    assert e.stage_z == pytest.approx(e.extra["stage_global"] + 0.123)
    assert tr.state.stage_z == e.stage_z and e.extra["stage_from"] == "fused"


def test_local_fits_off_the_cad_heights_are_rejected(calibrated):
    """A local fit in focus where the CAD heights do not put it (another face's peak
    in its window) is marked uncalibrated; the rest are kept; None turns it off."""
    from dataclasses import replace
    tr, _ = calibrated
    cal = tr.local_calibration_stage
    R = tr.calibration_pose[0]
    ok = np.flatnonzero(cal.calibrated)
    assert len(ok) >= 6
    k = MIC.optics.axial_scale
    b = cal.b.copy()
    b[ok[0]] += 3.0 / k                 # 3 um of depth off
    b[ok[1]] -= 1.0 / k                 # 1 um: within the 2 um allowed
    out = tr._screen_heights(replace(cal, b=b), R)
    assert not out.calibrated[ok[0]] and "CAD heights" in out.messages[ok[0]]
    assert out.calibrated[ok[1]] and out.calibrated[ok[2:]].all()
    # the fits in three groups 4.5 um apart: no majority, nothing rejected
    b2 = cal.b.copy()
    n3 = len(ok) // 3
    b2[ok[:n3]] += 4.5 / k
    b2[ok[n3:2 * n3]] -= 4.5 / k
    assert np.array_equal(tr._screen_heights(replace(cal, b=b2), R).calibrated, cal.calibrated)
    assert tr._height_screen_note.startswith("not applied")
    # a third off together: the densest cluster (the other two thirds) is kept
    b3 = cal.b.copy()
    b3[ok[: len(ok) // 3]] += 4.5 / k
    out3 = tr._screen_heights(replace(cal, b=b3), R)
    assert not out3.calibrated[ok[: len(ok) // 3]].any() and out3.calibrated[ok[len(ok) // 3:]].all()
    keep = tr.local_max_height_misfit_um
    try:
        tr.local_max_height_misfit_um = None
        assert tr._screen_heights(replace(cal, b=b), R).calibrated[ok[0]]
    finally:
        tr.local_max_height_misfit_um = keep
    with pytest.raises(ConfigError, match="local_max_height_misfit_um"):
        PaperTracker(local_max_height_misfit_um=-1.0)


def test_harness_shapes(tracked):
    from simbench.harness import TrackResult
    _, _, _, ests = tracked
    r = TrackResult.from_estimates(ests, GEAR.feature_names)
    assert r.feature_depth.shape == (len(ests), 64) and r.R.shape == (len(ests), 3, 3)
    assert r.uv.shape == (len(ests), 2) and r.valid.all()


def test_bad_frames_are_flagged_and_the_state_kept(calibrated):
    tr, _ = calibrated
    s, poses = sequence(12)
    R0, t0 = poses[0]
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(R0, t0, seed=3),
                          stage_z=float(s[0])))
    for i in range(6):
        assert tr.estimate(render(*poses[i], s[i], seed=900 + i)).valid
    before = tr.state
    H, W = MIC.camera.shape
    nan_frame = render(*poses[6], s[6]).astype(float)
    nan_frame[100:110, 200:210] = np.nan
    R6, t6 = poses[6]
    gone = render(R6, t6 + np.array([22.0, 0.0, 0.0]), s[6])     # mostly beyond the right edge
    bad = {"blank": np.full((H, W), 1000, np.uint16),
           "nan": nan_frame,
           "shape": np.zeros((H // 2, W), np.uint16),
           "ndim": np.zeros((H, W, 3), np.uint16),
           "dtype": np.zeros((H, W), complex),
           "bool": np.zeros((H, W), bool),
           "list": [[0] * W] * H,
           "out of view": gone}
    for name, f in bad.items():
        e = tr.estimate(f)
        assert isinstance(e, Estimate) and not e.valid and e.reason, name
        assert e.feature_depth.shape == (64,) and np.isnan(e.feature_depth).all()
        S = tr.state
        np.testing.assert_array_equal(S.R, before.R)
        np.testing.assert_array_equal(S.kalman_x, before.kalman_x)
        np.testing.assert_array_equal(S.kalman_P, before.kalman_P)
        assert S.stage_z == before.stage_z
    assert tr.state.missed == len(bad) and tr.state.frame == 6 + len(bad)
    # it picks up again (the Kalman filter predicts over the gap)
    for i in range(6, 12):
        e = tr.estimate(render(*poses[i], s[i], seed=950 + i))
        assert e.valid
        assert symmetric_geodesic_deg(e.R, poses[i][0], GEAR.symmetries) < 1.0
    assert tr.state.missed == 0


@pytest.mark.slow
def test_whole_frame_global_measure(calibrated):
    """global_region="frame" (the paper's whole-frame GDER) also tracks the stage."""
    _, info = calibrated
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                       for i, s in enumerate(S_CAL)])
    tr = PaperTracker(global_region="frame", **DOG)
    info_f = tr.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    assert info_f["region"] == [0, MIC.camera.height, 0, MIC.camera.width]
    assert info["region"] != info_f["region"]
    s, poses = sequence(20)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                          stage_z=float(s[0])))
    sz = np.array([tr.estimate(render(R, t, s[i], seed=500 + i)).stage_z
                   for i, (R, t) in enumerate(poses)])
    assert np.sqrt(np.mean((sz - s) ** 2)) < 0.4


def test_the_global_stage_reads_gder_at_the_global_methods_width(calibrated):
    """The tracker's global sharpness is GDER at sigma 2.5 px over its object box, the
    global method's width (results/ablations/tracker-gder: 1 px, the measure's own
    default, loses ~1 um of stage z on rotate-translate): the calibration's phi is that
    measure recomputed independently, and at 1 px it would differ by far more than
    rounding (> 5 %, where the two agree to 1e-9)."""
    from estimators.focus import measure_frames
    tr, info = calibrated
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                       for i, s in enumerate(S_CAL)])
    region = tuple(info["region"])
    phi = np.asarray(info["phi"], float)
    np.testing.assert_allclose(phi, measure_frames("GDER", frames, region=region, sigma=2.5),
                               rtol=1e-9)
    other = measure_frames("GDER", frames, region=region, sigma=1.0)
    assert np.max(np.abs(other / phi - 1)) > 0.05
    assert tr.global_focus_params == {"sigma": 2.5}


@pytest.mark.parametrize("perturb", [0.0, 1e-7])
def test_calibration_mirror_twin_settled_by_focus(perturb):
    """Top-face clicks only (coplanar): the registration cannot rule the twin out; the
    fitted in-focus stage positions b_i can (feature heights are -k b_i + const).

    These frames show the top face only, so the focus offset's matched filter over both
    faces' windows has two maxima a gear height apart, tied to rounding (they differ by
    ~1e-3 of the score): the top-face features that are fitted decide between them. The
    frames perturbed by 1e-7 (what another CPU's kernels do to rendered frames, and
    what flipped the tie before) give the same outcome. The margins: the right twin's
    misfit is ~0.02 um^2 against the 0.1 bound (b_i within ~0.03 um), the wrong one's
    ~10 um^2 (the twin's heights differ by ~1 um at the rim); 1e-3 perturbations move
    them by under 50 %."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                       for i, s in enumerate(S_CAL)]).astype(float)
    if perturb:
        frames *= 1 + perturb * np.random.default_rng(5).standard_normal(frames.shape)
    tr = PaperTracker(**DOG)
    info = tr.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                       clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1,
                                                         faces=("top",))))
    assert info["registration"]["ambiguous"]
    fo = info["local_fit"]["focus_offset"]
    assert fo["decided_by"] == "fitted features" and len(fo["candidates"]) == 2
    assert abs(fo["C"] + TZ0) < 0.2      # k s + TZ0 + z_i = 0 at focus: C = -TZ0
    assert info["mirror"]["decided_by"].startswith("focus")
    m0, m1 = info["mirror"]["misfit_um2"]
    assert min(m0, m1) < 0.1 < 1.0 < max(m0, m1)
    assert symmetric_geodesic_deg(tr.calibration_pose[0], R_CAL, GEAR.symmetries) < 1.0


@pytest.mark.parametrize("s0,chi2,decided", [(-1.5, None, True), (1.0, None, True),
                                             (-1.0, 1e12, False)])
def test_reset_mirror_twin_by_focus(calibrated, s0, chi2, decided):
    """Top-face clicks only at reset: the first frame's window sharpness against the
    calibrated curves picks the tilt sign, on the side of focus the stage prior gives.
    When the evidence is too weak (here forced by an impossible mirror_chi2; in practice
    near focus) the pose is kept and flagged ambiguous."""
    tr, _ = calibrated
    _, poses = sequence()
    R, t = poses[0]
    t = world_t(t[:2], s0)
    keep = tr.mirror_chi2
    tr.mirror_chi2 = chi2 or keep
    try:
        tr.reset(InitialGuess(microscope=MIC, model=GEAR,
                              clicks=clicks_for(R, t, seed=2, faces=("top",)), stage_z=s0))
        assert tr.last_reset["ambiguous"]             # coplanar clicks: registration undecided
        e = tr.estimate(render(R, t, s0, seed=7))
    finally:
        tr.mirror_chi2 = keep
    assert e.valid
    if decided:
        assert tr.last_reset["mirror"].startswith("focus")
        assert symmetric_geodesic_deg(e.R, R, GEAR.symmetries) < 1.0
        assert not e.extra["ambiguous"] and tr.state.ambiguous is False
    else:
        assert tr.last_reset["mirror"].startswith("undecided")
        assert e.extra["ambiguous"] and "mirror" in e.reason


def test_swollen_mask_keeps_the_predicted_orientation(calibrated):
    """A frame whose contour is swollen by a dark halo (IoU < 0.9 for any template):
    the template result is not used; the orientation is the Kalman prediction."""
    tr, _ = calibrated
    s, poses = sequence(8)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                          stage_z=float(s[0])))
    for i in range(6):
        assert tr.estimate(render(*poses[i], s[i], seed=700 + i)).extra["template_accepted"]
    R, t = poses[6]
    img = render(R, t, s[6], seed=706).astype(float)
    sil = REND.render(R, t, MIC, shape=MIC.camera.shape, fill_holes=True).astype(np.uint8)
    ring = cv2.dilate(sil, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (61, 61))) - sil
    img -= 150.0 * cv2.GaussianBlur(ring.astype(float), (0, 0), 3.0)
    e = tr.estimate(img)
    assert e.valid and not e.extra["template_accepted"] and "template rejected" in e.reason
    assert e.extra["template_score"] < tr.min_template_score
    assert symmetric_geodesic_deg(e.R, R, GEAR.symmetries) < 1.0
    e = tr.estimate(render(*poses[7], s[7], seed=707))
    assert e.extra["template_accepted"]
    assert symmetric_geodesic_deg(e.R, poses[7][0], GEAR.symmetries) < 1.0


@pytest.mark.slow
def test_side_cues_are_calibrated_or_say_why(calibrated):
    """The window-mean cue is built at calibration; the phase-sign cue of the global
    branch needs a sign that flips over the scan: these DoG frames are even in
    depth (no Becke-line flip), so the calibration says so and the rules are kept."""
    tr, info = calibrated
    assert tr.window_cue is not None and len(tr.window_cue.x) == len(tr._local_names)
    # every calibrated feature has a curve over the scan and a finite noise
    cal = np.flatnonzero(tr.local_calibration_stage.calibrated)
    assert cal.size and all(tr.window_cue.x[i].size >= 0.5 * len(S_CAL) / 2 for i in cal)
    assert np.all(np.isfinite(tr.window_cue.noise[cal]) & (tr.window_cue.noise[cal] > 0))
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                       for i, s in enumerate(S_CAL)])
    tp = PaperTracker(global_side_cue="phase", **DOG)
    info_p = tp.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    ph = info_p["phase_side"]
    assert len(ph["sign"]) == len(S_CAL)
    assert tp.phase_calibration is None and "flips" in ph["error"]   # absorbing: always +1
    with pytest.raises(ConfigError, match="global_side_cue"):
        PaperTracker(global_side_cue="sharpness")
    with pytest.raises(ConfigError, match="side_cue"):
        PaperTracker(side_cue="phase")


@pytest.mark.slow
def test_phase_object_with_the_default_contour():
    """The tracker's defaults (phase boundary, search gate, trust region) on frames
    of a pure phase object: the same scene with no attenuation."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i, absorb=0.0)
                       for i, s in enumerate(S_CAL)])
    tr = PaperTracker()
    assert tr.contour_params["boundary"] == "phase"
    tr.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    s, poses = sequence(24)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                          stage_z=float(s[0])))
    ests = [tr.estimate(render(R, t, s[i], seed=500 + i, absorb=0.0))
            for i, (R, t) in enumerate(poses)]
    assert all(e.valid for e in ests), [e.reason for e in ests if not e.valid]
    assert all(e.extra["contour_boundary"] == "phase" for e in ests)
    assert all(e.extra["template_accepted"] and e.extra["template_searched"] for e in ests)
    rot = np.array([symmetric_geodesic_deg(e.R, R, GEAR.symmetries) for e, (R, _) in zip(ests, poses)])
    uv_true = np.array([project(np.zeros((1, 3)), R, t, MIC)[0] for R, t in poses])
    duv = np.linalg.norm(np.array([e.uv for e in ests]) - uv_true, axis=1)
    sz = np.array([e.stage_z for e in ests])
    assert rot.max() < 1.0, rot
    assert duv.max() < 1.2, duv
    assert np.sqrt(np.mean((sz - s) ** 2)) < 0.3
    # a frame whose mask no template can match: not searched, rejected, predicted
    R, t = poses[-1]
    img = render(R, t, s[-1], seed=900, absorb=0.0).astype(float)
    sil = REND.render(R, t, MIC, shape=MIC.camera.shape, fill_holes=True).astype(np.uint8)
    ring = cv2.dilate(sil, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (31, 31))) - sil
    img -= 150.0 * cv2.GaussianBlur(ring.astype(float), (0, 0), 2.0)   # mask IoU about 0.7
    e = tr.estimate(img)
    assert e.valid and not e.extra["template_accepted"]
    assert not e.extra["template_searched"] and "not searched" in e.reason
    assert symmetric_geodesic_deg(e.R, R, GEAR.symmetries) < 1.5
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="template_search_margin"):
            PaperTracker(template_search_margin=bad)
    # None: always searched
    assert PaperTracker(template_search_margin=None).template_search_margin is None


@pytest.mark.slow
def test_global_branch_from_a_phase_side_calibration():
    """``global_side_cue="phase"``: with a phase-side calibration in place, each frame's
    phase sign inside the silhouette picks the global branch the calibration says.
    These frames (a DoG rim, even in depth) read -1 at every stage, so the test puts
    the calibration's flip at the model's split z_s, with either polarity: -1 read as
    "below" picks branch 1 (the truth: the sequence lies below the peak), -1 read as
    "beyond" branch 2, and the global estimate follows the measured branch."""
    from estimators.depth import calibrate_phase_side
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i, absorb=0.0)
                       for i, s in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    tr = PaperTracker(global_side_cue="phase")
    tr.calibrate(run)
    z_s = float(tr.global_calibration.z_s)
    s, poses = sequence(6)
    assert np.all(s < z_s - 0.2)
    stage = np.linspace(-10.0, 10.0, 81) + z_s + 0.125
    for polarity, branch in ((-1, 1), (1, 2)):
        tr.phase_calibration = calibrate_phase_side(
            stage, np.where(stage < z_s, polarity, -polarity), np.full(stage.size, 20.0))
        tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                              stage_z=float(s[0])))
        ests = [tr.estimate(render(R, t, s[i], seed=600 + i, absorb=0.0))
                for i, (R, t) in enumerate(poses)]
        assert all(e.valid for e in ests)
        assert all(e.extra["phase_sign"] == -1 for e in ests)
        assert {e.extra["global_branch_measured"] for e in ests} == {branch}
        assert {e.extra["branch"] for e in ests} == {branch}
        sz = np.array([e.stage_z for e in ests])
        assert (np.abs(sz - s).max() < 0.3) == (branch == 1), sz


@pytest.mark.slow
def test_global_split_and_the_local_cue(calibrated):
    """The sequence's global split (climbed from its start: here the only peak) and
    the branch from the local depths (``global_side_cue="local"``)."""
    tr, _ = calibrated
    s, poses = sequence(12)
    guess = InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                         stage_z=float(s[0]))
    tr.reset(guess)
    assert tr.sequence_global_calibration is tr.global_calibration
    assert "climbed from the start" in tr.last_reset["global_split_note"]
    assert tr.last_reset["global_split"] == tr.global_calibration.z_s
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i)
                       for i, z in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    tl = PaperTracker(global_side_cue="local", global_cue_min_gap=0.2, **DOG)
    tl.calibrate(run)
    tl.reset(guess)
    ests = [tl.estimate(render(R, t, s[i], seed=500 + i)) for i, (R, t) in enumerate(poses)]
    measured = [e.extra["global_branch_measured"] for e in ests]
    assert set(measured) <= {1, None} and measured.count(1) >= 6     # the sequence lies below z_s
    sz = np.array([e.stage_z for e in ests])
    assert np.sqrt(np.mean((sz - s) ** 2)) < 0.3
    for bad in ({"global_split": "peak"}, {"global_side_cue": "both"},
                {"global_cue_min_gap": -1.0}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            PaperTracker(**bad)
    td = PaperTracker(global_split="dominant", **DOG)
    td.calibrate(run)
    td.reset(guess)
    assert td.last_reset["global_split_note"] == "dominant peak"


def test_sequence_split_and_local_stage_plumbing(calibrated):
    """_sequence_split hands the start to calibrate_global(split_near); _local_stage
    inverts depth = k (s - b_i); the contour crop follows the detected region."""
    from estimators.depth import calibrate_global
    from estimators.depth.gaussians import gaussian_sum
    tr, _ = calibrated
    keep = tr.global_calibration
    try:
        z = np.r_[np.linspace(-12, 8, 161), np.linspace(8, -12, 161)]
        phi = gaussian_sum(z, np.array([1000.0, 600.0]), np.array([3.0, -6.0]), np.array([1.6, 1.8]))
        tr.global_calibration = calibrate_global(z, phi)
        low, note = tr._sequence_split(-8.5)
        assert low.z_s == pytest.approx(-6.0, abs=0.1) and "climbed from the start" in note
        same, note = tr._sequence_split(5.0)
        assert same is tr.global_calibration and "dominant" in note
        assert tr._sequence_split(None)[0] is tr.global_calibration
    finally:
        tr.global_calibration = keep
    b = tr.local_calibration_stage.b
    k = MIC.optics.axial_scale
    fresh = np.isfinite(b)
    assert tr._local_stage(k * (1.7 - b), fresh) == pytest.approx(1.7)
    assert np.isnan(tr._local_stage(k * (1.7 - b), np.zeros_like(fresh)))
    # the crop around the last contour holds its rims and halos (region_bbox), not the mask
    s, poses = sequence(3)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                          stage_z=float(s[0])))
    for i, (R, t) in enumerate(poses):
        img = render(R, t, s[i], seed=800 + i)
        tr.estimate(img)
    from estimators.pose import extract_contour
    c = extract_contour(img, **DOG["contour_params"])
    np.testing.assert_allclose(tr._last_bbox, c.region_bbox, atol=1.0)
    assert tr._last_bbox[2] - tr._last_bbox[0] > c.bbox[2] - c.bbox[0] + 2


@pytest.mark.slow
def test_the_template_search_stays_within_the_acceptance_step():
    """max_template_step_deg is the search's trust region: a frame rotated 1.5 deg in
    plane from the prediction moves the estimate by at most the step, accepted."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i)
                       for i, z in enumerate(S_CAL)])
    tr = PaperTracker(max_template_step_deg=0.6, **DOG)
    tr.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    from scenes import euler_zyx_to_matrix as ezyx
    R0 = ezyx(12.0, 0.0, 0.0)
    t0 = world_t(T_CAL_XY, -0.5)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(R0, t0, seed=2),
                          stage_z=-0.5))
    for i in range(3):
        e = tr.estimate(render(R0, t0, -0.5, seed=950 + i))
    R_prev = e.R
    R1 = ezyx(13.5, 0.0, 0.0)
    e = tr.estimate(render(R1, t0, -0.5, seed=960))
    move = symmetric_geodesic_deg(e.R, R_prev, GEAR.symmetries)
    assert e.extra["template_accepted"] and e.extra["template_searched"]
    assert 0.2 < move <= 0.6 + 0.05
    assert symmetric_geodesic_deg(e.R, R1, GEAR.symmetries) < \
        symmetric_geodesic_deg(R_prev, R1, GEAR.symmetries)


@pytest.mark.slow
def test_contour_bias_from_the_clicks_at_reset():
    """A contour that sits beside the object by a constant offset (as the defocused
    image of a tilted gear slides along its tilt): ``contour_bias="reset"`` (the
    default) measures the offset against the clicks at the first frame and takes it
    off every later centroid, through the template placement and through the
    position-only update (templates rejected); the calibration puts its windows at
    the clicked position. Without it the track carries the offset."""
    shift = lambda img: np.roll(img, 3, axis=1)      # every image 3 px right of the object
    frames = np.stack([shift(render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i, absorb=0.0))
                       for i, z in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    s, poses = sequence(10)
    seq = [shift(render(R, t, s[i], seed=500 + i, absorb=0.0)) for i, (R, t) in enumerate(poses)]
    uv_true = np.array([project(np.zeros((1, 3)), R, t, MIC)[0] for R, t in poses])
    err, cal_off = {}, {}
    for bias in ("reset", None):
        for min_score in (0.9, 1.01):        # 1.01: every template rejected, position only
            tr = PaperTracker(contour_bias=bias, min_template_score=min_score, position="contour")
            tr.calibrate(run)
            cal_off[bias, min_score] = np.hypot(*(tr.calibration_pose[1][:2] - T_CAL_XY)) * MIC.K[0, 0]
            tr.reset(InitialGuess(microscope=MIC, model=GEAR,
                                  clicks=clicks_for(*poses[0], seed=2), stage_z=float(s[0])))
            ests = [tr.estimate(f) for f in seq]
            assert all(e.valid for e in ests)
            accepted = [e.extra["template_accepted"] for e in ests]
            assert all(accepted) if min_score < 1 else not any(accepted)
            err[bias, min_score] = np.linalg.norm(np.array([e.uv for e in ests]) - uv_true, axis=1)
            if bias == "reset":
                assert tr.last_reset["contour_bias_px"][0] == pytest.approx(3.0, abs=0.7)
    for m in (0.9, 1.01):
        assert err["reset", m][3:].max() < 1.0, (m, err["reset", m])
        assert np.median(err[None, m][3:]) > 2.0, (m, err[None, m])
    assert cal_off["reset", 0.9] < 0.8 and cal_off[None, 0.9] > 2.0     # the template's place
    with pytest.raises(ConfigError, match="contour_bias"):
        PaperTracker(contour_bias="always")


@pytest.fixture(scope="module")
def sliding_scene():
    """Phase-object frames whose image slides with the stage (each frame rolled by
    a stage-dependent amount, 5 px at -0.9 um, 1 px at -0.2 um), as the defocused
    image of a tilted gear does: (dx, calibration run, stage, poses, frames, true uv)."""
    dx = lambda z: int(np.clip(round(-6.0 * z), 0, 6))     # noqa: E731
    frames = np.stack([np.roll(render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i, absorb=0.0),
                               dx(z), axis=1) for i, z in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    s, poses = sequence(30)
    seq = [np.roll(render(R, t, s[i], seed=500 + i, absorb=0.0), dx(s[i]), axis=1)
           for i, (R, t) in enumerate(poses)]
    uv_true = np.array([project(np.zeros((1, 3)), R, t, MIC)[0] for R, t in poses])
    return dx, run, s, poses, seq, uv_true


@pytest.mark.slow
def test_contour_bias_calibrated_follows_the_stage(sliding_scene):
    """A contour offset that changes with the stage position (as the halo of a
    tilted gear does with defocus): ``contour_bias="calibrated"`` (the default)
    measures it on every calibration frame against the clicks and takes the
    curve's value at the tracker's stage estimate off each centroid; a constant
    offset from the first frame ("reset") is wrong where the stage has moved.
    Away from the calibration's orientation the first frame's offset is used (the
    sequence turns 5-9 deg from it, its estimates up to 10: 15 deg allowed here, 5
    by default)."""
    dx, run, s, poses, seq, uv_true = sliding_scene
    far = np.array([abs(dx(z) - dx(s[0])) >= 3 for z in s])     # where a constant is wrong
    assert far.sum() >= 5
    err, src = {}, {}
    for bias, max_deg in (("calibrated", 15.0), ("reset", 15.0), ("calibrated", 0.0)):
        tr = PaperTracker(contour_bias=bias, contour_bias_window_um=0.45,
                          contour_bias_max_deg=max_deg, position="contour")
        info = tr.calibrate(run)
        if bias == "calibrated":
            assert info["contour_offset"]["reference"] == "clicks"
            assert tr.contour_offset_curve(-0.5) == pytest.approx([3.0, 0.0], abs=0.7)
            assert tr.contour_offset_curve(-0.2)[0] == pytest.approx(1.0, abs=0.7)
        tr.reset(InitialGuess(microscope=MIC, model=GEAR,
                              clicks=clicks_for(*poses[0], seed=2), stage_z=float(s[0])))
        ests = [tr.estimate(f) for f in seq]
        assert all(e.valid for e in ests)
        err[bias, max_deg] = np.linalg.norm(np.array([e.uv for e in ests]) - uv_true, axis=1)
        src[bias, max_deg] = {e.extra["contour_bias_source"] for e in ests[1:]}
        np.testing.assert_allclose(tr.state.contour_bias_px, ests[-1].extra["contour_bias_px"])
        # the record says where the curve was read: the start's stage, then the last
        # estimate, then the last two extrapolated; and the offset taken is the curve's there
        st = np.array([e.extra["offset_stage"] for e in ests])
        z = np.array([e.stage_z for e in ests])
        np.testing.assert_allclose(st, np.r_[s[0], z[0], 2 * z[1:-1] - z[:-2]], rtol=0, atol=1e-12)
        for e in ests:
            assert np.array_equal(e.extra["contour"].shape[1:], [2])
            if e.extra["contour_bias_source"] == "calibrated":
                np.testing.assert_allclose(e.extra["contour_bias_px"],
                                           tr.contour_offset_curve(e.extra["offset_stage"]), atol=1e-12)
    assert src["calibrated", 15.0] == {"calibrated"}
    assert src["reset", 15.0] <= {"first frame", "none"}
    assert src["calibrated", 0.0] <= {"first frame", "none"}       # the sequence's poses turn
    assert np.median(err["calibrated", 15.0][far]) < 1.0, err["calibrated", 15.0]
    assert np.median(err["reset", 15.0][far]) > 1.5, err["reset", 15.0]
    np.testing.assert_allclose(err["calibrated", 0.0], err["reset", 15.0], atol=1e-6)
    with pytest.raises(ConfigError, match="contour_bias_window_um"):
        PaperTracker(contour_bias_window_um=0)
    with pytest.raises(ConfigError, match="contour_bias_max_deg"):
        PaperTracker(contour_bias_max_deg=-1)


@pytest.mark.slow
def test_position_from_the_centre_of_symmetry(sliding_scene):
    """``position="symmetry"`` (default): the image's centre of 8-fold symmetry less
    its offset calibrated against the stage locates the object where the image
    slides with defocus (each frame rolled by a stage-dependent amount), better
    than the calibrated contour centroid; a frame whose asymmetry exceeds the
    calibration's falls back to the contour."""
    dx, run, s, poses, seq, uv_true = sliding_scene
    err, src, trs = {}, {}, {}
    for pos in ("symmetry", "contour"):
        tr = trs[pos] = PaperTracker(position=pos, contour_bias_window_um=0.45,
                                     symmetry_window_um=0.45, contour_bias_max_deg=15.0)
        info = tr.calibrate(run)
        if pos == "symmetry":
            so = info["symmetry_offset"]
            assert so["reference"] == "clicks" and "curve" in so and so["residual_max"] > 0
        tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                              stage_z=float(s[0])))
        ests = [tr.estimate(f) for f in seq]
        assert all(e.valid for e in ests)
        err[pos] = np.linalg.norm(np.array([e.uv for e in ests]) - uv_true, axis=1)
        src[pos] = [e.extra["position_source"] for e in ests]
    assert src["symmetry"].count("symmetry") >= 25 and set(src["contour"]) == {"contour"}
    assert np.median(err["symmetry"]) < 0.5 and np.median(err["symmetry"]) < 0.7 * np.median(err["contour"])
    # an asymmetric frame (a blob beside the gear) is not taken for a symmetric one
    R, t = poses[-1]
    img = seq[-1].astype(float)
    uv = uv_true[-1]
    v, u = np.mgrid[:img.shape[0], :img.shape[1]]
    img += 300.0 * np.exp(-((u - uv[0] - 150) ** 2 + (v - uv[1]) ** 2) / (2 * 6.0 ** 2))
    e = trs["symmetry"].estimate(img)
    assert e.valid, e.reason
    assert e.extra["position_source"] == "contour" and "asymmetry" in e.extra["symmetry_note"]
    # the level took the first frame's clicks into account (or says why not)
    tr = trs["symmetry"]
    assert tr.last_reset["symmetry_level"].startswith(("moved", "kept"))
    # without a start stage the first frame has no stage to read the curve at
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2)))
    e0 = tr.estimate(seq[0])
    assert e0.extra["position_source"] == "contour" and "trustworthy" in e0.extra["symmetry_note"]
    assert tr.last_reset["symmetry_level"] == "not used"
    with pytest.raises(ConfigError, match="position"):
        PaperTracker(position="centre")


@pytest.mark.slow
def test_calibration_survives_a_bad_frame():
    """A calibration frame with a NaN pixel costs that frame's contour offset, not
    the calibration (the contour refuses the frame; the offset curve skips it)."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i, absorb=0.0)
                       for i, s in enumerate(S_CAL)])
    frames = frames.astype(np.float64)         # (render gives uint16)
    frames[10, 5, 5] = np.nan
    tr = PaperTracker()
    info = tr.calibrate(CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                       clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    co = info["contour_offset"]
    assert len(co["skipped"]) == 1 and co["skipped"][0].startswith("frame 10:")
    assert co["measured_px"][10] == [None, None] and tr.contour_offset_curve is not None


@pytest.mark.slow
def test_spin_from_the_tooth_harmonic_when_templates_are_rejected():
    """Every template rejected (min_template_score above 1, as a defocused phase
    mask is on rendered frames): with ``spin_cue`` (default) the rotation about
    the optical axis comes from the teeth's angular harmonic and follows the
    gear's spin (0.3 deg per frame); without it the orientation stays where the
    clicks put it and the spin error grows with the frames."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i, absorb=0.0)
                       for i, s in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    s, poses = sequence(30)
    seq = [render(R, t, s[i], seed=500 + i, absorb=0.0) for i, (R, t) in enumerate(poses)]

    def spin_error(Re, Rt):          # the in-plane angle, modulo the 45 deg symmetry
        d = np.degrees(np.arctan2(Re[1, 0], Re[0, 0]) - np.arctan2(Rt[1, 0], Rt[0, 0]))
        return abs((d + 22.5) % 45.0 - 22.5)

    err, used = {}, {}
    for cue in (True, False):
        tr = PaperTracker(min_template_score=1.01, spin_cue=cue)
        tr.calibrate(run)
        tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                              stage_z=float(s[0])))
        ests = [tr.estimate(f) for f in seq]
        assert all(e.valid and not e.extra["template_accepted"] for e in ests)
        err[cue] = np.array([spin_error(e.R, R) for e, (R, _) in zip(ests, poses)])
        used[cue] = np.array([e.extra["spin_used"] for e in ests])
        if cue:
            assert all("spin from the tooth harmonic" in e.reason for e, u in zip(ests, used[cue]) if u)
            assert all(np.isfinite(e.extra["spin_sigma_deg"]) for e in ests)
    assert used[True].mean() > 0.9 and not used[False].any()
    assert err[True][10:].max() < 1.0, err[True]
    assert err[False][-5:].min() > 4.0, err[False]
    with pytest.raises(ConfigError, match="spin_max_step_deg"):
        PaperTracker(spin_max_step_deg=0)


@pytest.fixture(scope="module")
def phase_run():
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i, absorb=0.0)
                       for i, s in enumerate(S_CAL)])
    return CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                          clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))


@pytest.mark.slow
def test_plumbing_tilt_cue_picks_the_cap_near_focus_and_reports_what_it_did(phase_run):
    """``tilt_cue``: the cap nearer to the focal plane follows the stage (each cap in
    focus at s0 - h_cap / k, the other one when the object is upside down); the cue
    runs where the templates are rejected and reports its near cap, twin ratio and
    use; a model without two flat faces is refused. (These synthetic frames are a
    weak phase object under the transport-of-intensity equation, a regime the cue's
    geometric-optics model does not describe: it is accepted on some of them and
    moves the tilt the wrong way, one reason it is off by default. Its accuracy is the
    rotate-translate experiment's and results/ablations/tracker-tilt-cue, on rendered
    frames; here only its plumbing.)"""
    import trimesh
    from scenes.model import ObjectModel
    tr = PaperTracker(min_template_score=1.01, tilt_cue=True)
    tr.calibrate(phase_run)
    k = MIC.optics.axial_scale
    b = np.asarray(tr.local_calibration_stage.b, float)
    s0 = float(np.median(b + tr._heights(tr.calibration_pose[0]) / k))
    h = tr._tilt.height_um
    for stage, near in ((s0 + h / k, "bottom"), (s0 - h / k, "top"),
                        (s0 + 0.1, "bottom"), (s0 - 0.1, "top")):
        tr._stage_z = stage
        assert tr._near_cap(np.eye(3)) == near, (stage, s0)
        # upside down, the other cap is the lower one
        assert tr._near_cap(np.diag([1.0, -1.0, -1.0])) == ("top" if near == "bottom" else "bottom")
    s, poses = sequence(12)
    seq = [render(R, t, s[i], seed=500 + i, absorb=0.0) for i, (R, t) in enumerate(poses)]
    tr = PaperTracker(min_template_score=1.01, tilt_cue=True)
    tr.calibrate(phase_run)
    tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                          stage_z=float(s[0])))
    ests = [tr.estimate(f) for f in seq]
    assert all(e.valid for e in ests)
    # the sequence's stage stays on one side of s0 (-0.9 to -0.4 um): one cap is the
    # near one throughout
    assert {e.extra["tilt_near"] for e in ests[1:]} == {"top"}
    assert all(np.isfinite(e.extra["tilt_twin_ratio"]) for e in ests[1:])
    used = [e.extra["tilt_used"] for e in ests]
    assert any(used) and not all(used)
    assert all(("tilt from the two faces" in e.reason) == u for e, u in zip(ests, used))
    assert all("tilt" in e.extra["timings"] for e in ests[1:])
    ball = ObjectModel(mesh=trimesh.creation.icosphere(subdivisions=2, radius=5.0),
                       feature_names=["c_top"], feature_points=np.zeros((1, 3)))
    run_ball = CalibrationRun(frames=phase_run.frames, stage_z=S_CAL, microscope=MIC, model=ball,
                              clicks=phase_run.clicks)
    with pytest.raises(ConfigError, match="tilt_cue"):
        PaperTracker(tilt_cue=True).calibrate(run_ball)
    with pytest.raises(ConfigError, match="tilt_sigma_deg"):
        PaperTracker(tilt_sigma_deg=0.0)


@pytest.mark.slow
def test_local_guess_settles_a_start_at_the_peak():
    """``global_side_cue="local_guess"`` (default): a sequence starting inside the
    global peak zone has a guessed branch; the first frame whose window-mean cue
    measures the local side decides it from the local depths, once. Here the frames
    (a DoG rim, even in depth) give no cue of their own: a stub cue that always says
    "beyond focus" stands in for the rendered frames' window means."""
    frames = np.stack([render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i)
                       for i, z in enumerate(S_CAL)])
    run = CalibrationRun(frames=frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                         clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    out = {}
    for cue in ("local_guess", None):
        tr = PaperTracker(global_side_cue=cue, global_cue_min_gap=0.5, **DOG)
        assert PaperTracker().global_side_cue == "local_guess"
        tr.calibrate(run)

        class Beyond:                      # the local side, as the cue would measure it
            def side_hint(self, d, means):
                return 1, None
        tr.window_cue = Beyond()
        z_s = tr.global_calibration.z_s
        s = z_s + np.linspace(0.0, 3.0, 16)          # from the peak, up (branch 2)
        tr.reset(InitialGuess(microscope=MIC, model=GEAR,
                              clicks=clicks_for(R_CAL, world_t(T_CAL_XY, s[0]), seed=2),
                              stage_z=float(s[0])))
        ests = [tr.estimate(render(R_CAL, world_t(T_CAL_XY, q), q, seed=700 + i))
                for i, q in enumerate(s)]
        out[cue] = (np.array([e.stage_z for e in ests]) - s,
                    [e.extra["global_branch_measured"] for e in ests])
    err, measured = out["local_guess"]
    assert measured.count(2) == 1 and set(measured) == {None, 2}   # once, then the rules
    k = measured.index(2)          # the first frame the cue's side is taken (|d| >= 1 um)
    assert k < 12 and np.sqrt(np.mean(err[k:] ** 2)) < 0.3
    err0, measured0 = out[None]
    assert set(measured0) == {None} and np.sqrt(np.mean(err0[k:] ** 2)) > 1.0
