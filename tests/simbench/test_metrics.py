"""Tests of simbench.metrics: exact truth scores zero, known offsets give known errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scenes.camera import Camera, Microscope, project
from scenes.errors import ConfigError
from scenes.gear import GearSpec, build_gear
from scenes.geometry import axis_angle_to_matrix, euler_zyx_to_matrix, rot_x, rot_z
from simbench import metrics as M


@pytest.fixture(scope="module")
def gear():
    return build_gear()


@pytest.fixture(scope="module")
def scope():
    return Microscope()


@pytest.fixture(scope="module")
def traj():
    """A 120-frame trajectory with tilts and motion (fixed seed)."""
    rng = np.random.default_rng(7)
    n = 120
    R = np.stack([euler_zyx_to_matrix(*rng.uniform(-25, 25, 3)) for _ in range(n)])
    t = np.column_stack([rng.normal(0, 4, n), rng.normal(0, 4, n),
                         3 * np.sin(2 * np.pi * np.arange(n) / 40)])
    return R, t


def _gt_dict(gear, scope, R, t):
    n = len(R)
    uv = np.stack([project(np.zeros((1, 3)), R[i], t[i], scope)[0] for i in range(n)])
    fz = np.stack([gear.feature_points @ R[i].T[:, 2] + t[i, 2] for i in range(n)])
    return {"z": t[:, 2].copy(), "uv": uv, "R": R, "t": t, "feature_z": fz}


# --------------------------------------------------------------------------- truth scores zero

def _numbers(d, path=""):
    """(path, value) for every number in a nested score dict."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        yield path, d


def test_truth_as_estimate_scores_exactly_zero(gear, scope, traj):
    R, t = traj
    gt = _gt_dict(gear, scope, R, t)
    s = M.score_trajectory(gt, gt, gear, scope, period_frames=40)
    for sec in ("depth", "xy", "rotation", "translation", "pose", "feature_depth"):
        assert sec in s, sec
    error_keys = ("rmse", "mae", "max_abs", "bias", "mean", "median", "max",
                  "bias_uv_px", "bias_xyz_um", "rmse_xyz_um", "rmse_min", "rmse_max",
                  "rmse_std", "rmse_mean", "n_invalid", "invalid_fraction")
    checked = 0
    for path, v in _numbers(s):
        leaf = path.split(".")[-1].split("[")[0]
        if leaf in error_keys:
            assert v == 0.0, path
            checked += 1
        if leaf in ("recall", "average_recall"):
            assert v == 1.0, path
    assert checked > 50
    assert s["skipped"] == [] and s["ignored"] == []
    assert s["depth"]["per_cycle"]["n_complete"] == 3


def test_each_error_function_is_zero_on_truth(gear, scope, traj):
    R, t = traj
    V, S = gear.mesh.vertices, gear.symmetries
    for e in (M.rotation_error_deg(R, R), M.rotation_error_sym_deg(R, R, S),
              M.translation_error(t, t), M.mssd(R, t, R, t, V, S),
              M.mspd(R, t, R, t, V, S, scope), M.add(R, t, R, t, V),
              M.add_sym(R, t, R, t, V, S), M.adi(R, t, R, t, V)):
        assert e.shape == (len(R),)
        assert np.all(e == 0.0)


# --------------------------------------------------------------------------- depth

def test_one_um_depth_bias():
    zg = np.linspace(-5, 5, 101)
    ze = zg + 1.0
    assert M.depth_rmse(ze, zg) == pytest.approx(1.0, abs=1e-12)
    assert M.depth_bias(ze, zg) == pytest.approx(1.0, abs=1e-12)
    assert M.depth_mae(ze, zg) == pytest.approx(1.0, abs=1e-12)
    assert M.depth_max_abs(ze, zg) == pytest.approx(1.0, abs=1e-12)
    assert M.depth_bias(zg - 1.0, zg) == pytest.approx(-1.0, abs=1e-12)


def test_depth_errors_known_residuals():
    zg = np.array([0.0, 1.0])
    ze = np.array([3.0, -3.0])          # residuals 3, -4
    d = M.depth_errors(ze, zg)
    assert d["rmse"] == pytest.approx(np.sqrt(12.5))
    assert d["mae"] == pytest.approx(3.5)
    assert d["max_abs"] == pytest.approx(4.0)
    assert d["bias"] == pytest.approx(-0.5)


def test_depth_nan_is_refused_or_counted_never_silently_dropped():
    zg = np.arange(10.0)
    ze = zg + 2.0
    ze[[1, 4, 7]] = np.nan
    with pytest.raises(ConfigError, match="z_est.*3 of 10"):
        M.depth_rmse(ze, zg)
    assert M.depth_rmse(ze, zg, nan_policy="omit") == pytest.approx(2.0)
    d = M.depth_errors(ze, zg)
    assert (d["n_frames"], d["n_valid"], d["n_invalid"]) == (10, 7, 3)
    assert d["invalid_fraction"] == pytest.approx(0.3)
    assert d["rmse"] == pytest.approx(2.0)
    allnan = M.depth_errors(np.full(4, np.nan), np.zeros(4))
    assert np.isnan(allnan["rmse"]) and allnan["invalid_fraction"] == 1.0
    with pytest.raises(ConfigError, match="nan_policy"):
        M.depth_mae(ze, zg, nan_policy="ignore")


def test_depth_bad_inputs():
    with pytest.raises(ConfigError, match="z_est.*must have as many frames"):
        M.depth_errors(np.zeros(4), np.zeros(5))
    with pytest.raises(ConfigError, match=r"z_est.*\(N,\)"):
        M.depth_rmse(np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(ConfigError, match="z_gt.*finite"):
        M.depth_errors(np.zeros(3), np.array([0.0, np.nan, 1.0]))


def test_per_cycle_breakdown_period_and_phase():
    n, period = 250, 100                 # two complete cycles and half a third
    i = np.arange(n)
    zg = 4 * np.sin(2 * np.pi * i / period)
    err = np.where(i < 100, 0.5, np.where(i < 200, 1.5, 3.0))
    ze = zg + err
    ze[150] = np.nan
    d = M.depth_errors_per_cycle(ze, zg, period_frames=period)
    assert d["n_cycles"] == 3 and d["n_complete"] == 2
    c0, c1, c2 = d["cycles"]
    assert (c0["first_frame"], c0["last_frame"], c0["complete"]) == (0, 99, True)
    assert c1["rmse"] == pytest.approx(1.5) and c1["n_invalid"] == 1
    assert c2["complete"] is False and c2["n_frames"] == 50 and c2["rmse"] == pytest.approx(3.0)
    assert d["rmse_min"] == pytest.approx(0.5) and d["rmse_max"] == pytest.approx(1.5)
    assert d["rmse_std"] == pytest.approx(0.5)

    phase = 2 * np.pi * i / period       # unwrapped phase, same cycles
    p = M.depth_errors_per_cycle(ze, zg, phase=phase)
    assert [c["n_frames"] for c in p["cycles"]] == [c["n_frames"] for c in d["cycles"]]
    assert [c["complete"] for c in p["cycles"]] == [True, True, False]
    assert p["rmse_max"] == pytest.approx(1.5)

    with pytest.raises(ConfigError, match="phase.*unwrapped"):
        M.depth_errors_per_cycle(ze, zg, phase=np.mod(phase, 2 * np.pi))
    with pytest.raises(ConfigError, match="exactly one"):
        M.depth_errors_per_cycle(ze, zg, period_frames=100, phase=phase)
    with pytest.raises(ConfigError, match="period_frames"):
        M.depth_errors_per_cycle(ze, zg, period_frames=-3)


def test_cycle_index_fractional_period():
    c = M.cycle_index(10, period_frames=2.5)
    assert c.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 3, 3]


# --------------------------------------------------------------------------- xy, rotation, t

def test_xy_error_px_and_um(scope):
    g = np.array([[100.0, 200.0], [320.0, 240.0]])
    e = g + [3.0, 4.0]
    assert np.allclose(M.xy_error_px(e, g), 5.0)
    assert np.allclose(M.xy_error_um(e, g, scope), 5.0 * scope.um_per_px)
    assert M.xy_error_um(e[0], g[0], 0.1) == pytest.approx(0.5)
    e[1] = np.nan
    assert np.isnan(M.xy_error_px(e, g)[1])
    with pytest.raises(ConfigError, match="uv_est"):
        M.xy_error_px(np.zeros((2, 3)), g)
    with pytest.raises(ConfigError, match="um_per_px"):
        M.xy_error_um(e, g, -1.0)


def test_rotation_error_known_angles(traj):
    R, _ = traj
    for axis in ([0, 0, 1], [1, 0, 0], [1, 1, 1]):
        k = np.array(axis, float) / np.linalg.norm(axis)
        Re = R @ axis_angle_to_matrix(np.radians(5.0) * k)
        assert np.allclose(M.rotation_error_deg(Re, R), 5.0, atol=1e-9)
    assert M.rotation_error_deg(rot_z(np.radians(5.0)), np.eye(3)) == pytest.approx(5.0)
    assert M.rotation_error_deg(rot_x(np.pi), np.eye(3)) == pytest.approx(180.0)
    # small angles stay accurate (arccos alone would give ~1e-6 deg noise)
    tiny = M.rotation_error_deg(rot_z(np.radians(1e-7)), np.eye(3))
    assert tiny == pytest.approx(1e-7, rel=1e-6)


def test_rotation_error_symmetry_aware(gear, traj):
    R, _ = traj
    S = gear.symmetries
    R45 = R @ rot_z(np.pi / 4)                        # one tooth pitch of the 8-tooth gear
    assert np.allclose(M.rotation_error_deg(R45, R), 45.0)
    assert np.all(M.rotation_error_sym_deg(R45, R, S) < 1e-9)
    Rflip = R @ rot_x(np.pi)                          # half-turn about tooth 0's centre line
    assert np.all(M.rotation_error_sym_deg(Rflip, R, S) < 1e-9)
    R5 = R @ rot_z(np.radians(5.0))                   # not a symmetry: nearest is 5 deg
    assert np.allclose(M.rotation_error_sym_deg(R5, R, S), 5.0)
    R25 = R @ rot_z(np.radians(25.0))                 # nearest symmetry is 45: 20 deg
    assert np.allclose(M.rotation_error_sym_deg(R25, R, S), 20.0)
    # identity-only symmetry set reduces to the plain error
    assert np.allclose(M.rotation_error_sym_deg(R25, R, np.eye(4)), 25.0)


def test_rotation_bad_inputs(traj):
    R, _ = traj
    with pytest.raises(ConfigError, match=r"R_est.*\(N, 3, 3\)"):
        M.rotation_error_deg(np.zeros((5, 3)), R[:5])
    with pytest.raises(ConfigError, match="R_est.*frames"):
        M.rotation_error_deg(R[:4], R[:5])
    bad = R[:3].copy()
    bad[1] *= 1.01
    with pytest.raises(ConfigError, match=r"R_est\[1\].*proper rotation"):
        M.rotation_error_deg(bad, R[:3])
    with pytest.raises(ConfigError, match=r"R_est\[0\]"):
        M.rotation_error_deg(-R[:1], R[:1])        # det -1
    with pytest.raises(ConfigError, match="symmetries"):
        M.rotation_error_sym_deg(R, R, np.eye(3))
    nan = R[:3].copy()
    nan[2] = np.nan
    e = M.rotation_error_deg(nan, R[:3])
    assert np.isnan(e[2]) and np.all(e[:2] == 0)


def test_translation_error(traj):
    _, t = traj
    assert np.allclose(M.translation_error(t + [1.0, 2.0, 2.0], t), 3.0)
    assert M.translation_error([0, 0, 1.0], [0, 0, 0.0]) == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="t_est"):
        M.translation_error(t[:, :2], t)


# --------------------------------------------------------------------------- 6-DoF (BOP)

def _bop_reference(R_e, t_e, R_g, t_g, pts, syms, proj=None):
    """Straight transcription of BOP's single-pose mssd/mspd loops."""
    pe = pts @ R_e.T + t_e
    es = []
    for S in syms:
        Rs, ts = R_g @ S[:3, :3], R_g @ S[:3, 3] + t_g
        pg = pts @ Rs.T + ts
        if proj is None:
            es.append(np.linalg.norm(pe - pg, axis=1).max())
        else:
            es.append(np.linalg.norm(proj(pe) - proj(pg), axis=1).max())
    return min(es)


def test_mssd_mspd_match_bop_definition_per_frame(gear, scope, traj):
    R, t = traj
    rng = np.random.default_rng(3)
    Re = np.stack([r @ euler_zyx_to_matrix(*rng.normal(0, 8, 3)) for r in R])
    te = t + rng.normal(0, 0.5, t.shape)
    V, S = gear.mesh.vertices, gear.symmetries
    e_mssd = M.mssd(Re, te, R, t, V, S)
    e_mspd = M.mspd(Re, te, R, t, V, S, scope)
    from scenes.camera import project_points
    for i in range(0, len(R), 17):
        ref = _bop_reference(Re[i], te[i], R[i], t[i], V, S)
        refp = _bop_reference(Re[i], te[i], R[i], t[i], V, S, lambda X: project_points(X, scope))
        assert e_mssd[i] == pytest.approx(ref, rel=1e-9)
        assert e_mspd[i] == pytest.approx(refp, rel=1e-9)
        assert M.mssd(Re[i], te[i], R[i], t[i], V, S) == pytest.approx(ref, rel=1e-9)


def test_chunking_does_not_change_results(gear, traj, monkeypatch):
    R, t = traj
    Re = R @ rot_z(np.radians(3.0))
    V, S = gear.mesh.vertices, gear.symmetries
    full = M.mssd(Re, t, R, t, V, S)
    monkeypatch.setattr(M, "_CHUNK_POINTS", 1000)
    assert np.array_equal(M.mssd(Re, t, R, t, V, S), full)


def test_symmetric_rotation_scores_zero_mssd_but_not_add(gear, scope, traj):
    R, t = traj
    V, S = gear.mesh.vertices, gear.symmetries
    R45 = R @ rot_z(np.pi / 4)
    assert np.all(M.mssd(R45, t, R, t, V, S) < 1e-9)
    assert np.all(M.mspd(R45, t, R, t, V, S, scope) < 1e-7)
    assert np.all(M.add_sym(R45, t, R, t, V, S) < 1e-9)
    assert np.all(M.adi(R45, t, R, t, V) < 1e-9)
    assert np.all(M.add(R45, t, R, t, V) > 1.0)        # ADD knows no symmetry
    assert np.all(M.mssd(R45, t, R, t, V, np.eye(4)) > 1.0)


def test_mssd_known_value_small_rotation(gear):
    # rotating by theta about the axis moves a point at radius r by 2 r sin(theta/2);
    # the largest radius of the gear's vertices is its tip radius
    spec = GearSpec()
    th = np.radians(5.0)
    e = M.mssd(rot_z(th), np.zeros(3), np.eye(3), np.zeros(3), gear.mesh.vertices, gear.symmetries)
    assert e == pytest.approx(2 * spec.tip_radius * np.sin(th / 2), rel=1e-9)


def test_mspd_ignores_z_offset_but_mssd_does_not(gear, scope, traj):
    R, t = traj
    V, S = gear.mesh.vertices, gear.symmetries
    tz = t + [0.0, 0.0, 3.0]
    assert np.all(M.mspd(R, tz, R, t, V, S, scope) == 0.0)
    assert np.allclose(M.mssd(R, tz, R, t, V, S), 3.0)
    assert np.allclose(M.translation_error(tz, t), 3.0)
    tx = t + [1.0, 0.0, 0.0]                                   # 1 um in x -> 1/um_per_px px
    assert np.allclose(M.mspd(R, tx, R, t, V, S, scope), 1.0 / scope.um_per_px)
    assert np.allclose(M.add(R, tx, R, t, V), 1.0)


def test_adi_le_add_sym_le_add(gear, traj):
    R, t = traj
    rng = np.random.default_rng(11)
    Re = np.stack([r @ euler_zyx_to_matrix(*rng.normal(0, 15, 3)) for r in R[:30]])
    te = t[:30] + rng.normal(0, 1.0, (30, 3))
    V, S = gear.mesh.vertices, gear.symmetries
    a, b, c = M.adi(Re, te, R[:30], t[:30], V), M.add_sym(Re, te, R[:30], t[:30], V, S), \
        M.add(Re, te, R[:30], t[:30], V)
    assert np.all(a <= b + 1e-12) and np.all(b <= c + 1e-12)
    assert np.all(b <= M.mssd(Re, te, R[:30], t[:30], V, S) + 1e-12)   # mean <= max


def test_pose_errors_nan_frames_and_bad_shapes(gear, scope, traj):
    R, t = traj
    V, S = gear.mesh.vertices, gear.symmetries
    te = t.copy()
    te[5] = np.nan
    for e in (M.mssd(R, te, R, t, V, S), M.mspd(R, te, R, t, V, S, scope),
              M.add(R, te, R, t, V), M.adi(R, te, R, t, V)):
        assert np.isnan(e[5]) and np.all(e[np.arange(len(e)) != 5] == 0)
    with pytest.raises(ConfigError, match="pts"):
        M.mssd(R, t, R, t, V[:, :2], S)
    with pytest.raises(ConfigError, match="mixed"):
        M.mssd(R[0], t, R[0], t[0], V, S)
    with pytest.raises(ConfigError, match="t_est.*frames"):
        M.add(R, t[:-1], R, t, V)
    with pytest.raises(ConfigError, match="microscope"):
        M.mspd(R, t, R, t, V, S, 0.074)
    with pytest.raises(ConfigError, match="t_gt.*finite"):
        M.mssd(R, t, R, te, V, S)


# --------------------------------------------------------------------------- recall

def test_recall_thresholds_strict_and_nan_is_miss():
    e = np.array([0.5, 1.0, 2.0, np.nan])
    r = M.recall(e, [1.0, 2.5])
    assert r.tolist() == [0.25, 0.75]          # 1.0 is not < 1.0; NaN never counts
    assert M.average_recall(e, [1.0, 2.5]) == pytest.approx(0.5)


def test_bop_thresholds(gear):
    assert np.allclose(M.MSSD_THRESHOLDS_REL, np.arange(1, 11) * 0.05)
    assert np.allclose(M.MSPD_THRESHOLDS_PX, np.arange(1, 11) * 5.0)
    assert np.allclose(M.mssd_thresholds(gear.diameter), M.MSSD_THRESHOLDS_REL * gear.diameter)
    assert np.allclose(M.mspd_thresholds(1280), 2 * M.MSPD_THRESHOLDS_PX)
    assert np.allclose(M.add_thresholds(20.0), [2.0])
    with pytest.raises(ConfigError, match="diameter"):
        M.mssd_thresholds(0.0)


# --------------------------------------------------------------------------- local depth

def test_feature_depth_errors_mask_and_counts(gear):
    n, F = 20, len(gear.feature_names)
    zg = np.tile(np.linspace(-4, 4, F), (n, 1))
    ze = zg + 0.5
    ze[:, 0] += 1.5                     # feature 0 is off by 2
    in_range = np.ones((n, F), bool)
    in_range[:10, 1] = False            # feature 1 out of range in the first 10 frames
    ze[:10, 1] += 100.0                 # ...where its estimate is garbage
    ze[3, 2] = np.nan
    d = M.feature_depth_errors(ze, zg, in_range, gear.feature_names)
    f0, f1, f2 = (d["per_feature"][gear.feature_names[j]] for j in range(3))
    assert f0["rmse"] == pytest.approx(2.0) and f0["bias"] == pytest.approx(2.0)
    assert f1["rmse"] == pytest.approx(0.5) and f1["n_out_of_range"] == 10 and f1["n_used"] == 10
    assert f2["n_nan"] == 1 and f2["invalid_fraction"] == pytest.approx(1 / n)
    ov = d["overall"]
    assert ov["n_used"] + ov["n_nan"] + ov["n_out_of_range"] == ov["n_entries"] == n * F
    assert ov["max_abs"] == pytest.approx(2.0)
    assert d["overall_all_finite"]["max_abs"] == pytest.approx(100.5)
    # a per-feature (F,) mask broadcasts over frames
    m = np.ones(F, bool)
    m[0] = False
    assert M.feature_depth_errors(ze, zg, m)["per_feature"]["f00"]["n_used"] == 0
    with pytest.raises(ConfigError, match="feature_in_range"):
        M.feature_depth_errors(ze, zg, np.ones((n, F + 1), bool))
    with pytest.raises(ConfigError, match="feature_z_est"):
        M.feature_depth_errors(ze[:, :3], zg)
    with pytest.raises(ConfigError, match="feature_names"):
        M.feature_depth_errors(ze, zg, None, ["a"])


# --------------------------------------------------------------------------- score_trajectory

def test_score_trajectory_known_offsets_and_json(gear, scope, traj):
    R, t = traj
    gt = _gt_dict(gear, scope, R, t)
    est = {k: np.array(v, copy=True) for k, v in gt.items()}
    est["z"] = est["z"] + 1.0
    est["z"][[3, 9]] = np.nan
    est["t"] = est["t"] + [0.0, 0.0, 2.0]
    est["R"] = est["R"] @ rot_z(np.pi / 4)
    est["uv"] = est["uv"] + [3.0, 4.0]
    est["frame"] = np.arange(len(R))    # unknown field: listed, not used
    s = M.score_trajectory(est, gt, gear, scope, per_frame=True)
    json.dumps(s, allow_nan=False)      # strict JSON
    assert s["depth"]["rmse"] == pytest.approx(1.0) and s["depth"]["bias"] == pytest.approx(1.0)
    assert s["depth"]["n_invalid"] == 2
    assert s["per_frame"]["depth_error_um"][3] is None
    assert s["xy"]["px"]["mean"] == pytest.approx(5.0)
    assert s["xy"]["um"]["mean"] == pytest.approx(5.0 * scope.um_per_px)
    assert s["rotation"]["geodesic_deg"]["mean"] == pytest.approx(45.0)
    assert s["rotation"]["geodesic_sym_deg"]["max"] < 1e-9
    assert s["translation"]["te_um"]["mean"] == pytest.approx(2.0)
    assert s["translation"]["bias_xyz_um"] == pytest.approx([0.0, 0.0, 2.0])
    assert s["pose"]["mssd_um"]["mean"] == pytest.approx(2.0)
    assert s["pose"]["mspd_px"]["max"] < 1e-7
    assert s["pose"]["recall"]["mspd"]["average_recall"] == 1.0
    # 2 um of t_z error vs thresholds 0.05..0.5 of 21.2 um: misses only the first (1.06 um)
    assert s["pose"]["recall"]["mssd"]["recall"][0] == 0.0
    assert s["pose"]["recall"]["mssd"]["recall"][1] == 1.0
    assert s["ignored"] == ["est.frame"]
    assert any("t_z" in n for n in s["notes"])


def test_score_trajectory_partial_fields_and_errors(gear, scope, traj):
    R, t = traj
    gt = _gt_dict(gear, scope, R, t)
    s = M.score_trajectory({"z": gt["z"], "R": gt["R"]}, gt, gear, scope,
                           phase=2 * np.pi * np.arange(len(R)) / 40)
    assert set(s) >= {"depth", "rotation"} and "pose" not in s and "xy" not in s
    assert s["depth"]["per_cycle"]["n_cycles"] == 3
    assert any("pose" in k for k in s["skipped"])
    # xy from the translations when no uv is given
    s2 = M.score_trajectory({"t": t + [0.074, 0.0, 0.0]}, {"t": t}, gear, scope)
    assert s2["xy"]["source"] == {"est": "est.t", "gt": "gt.t"} and s2["xy"]["px"]["mean"] == pytest.approx(1.0)
    # an estimator's image position against the renderer's pose
    s3 = M.score_trajectory({"uv": gt["uv"] + [3.0, 4.0]}, {"t": t}, gear, scope)
    assert s3["xy"]["source"] == {"est": "est.uv", "gt": "gt.t"}
    assert s3["xy"]["px"]["max"] == pytest.approx(5.0)
    assert not any(k.startswith("uv") for k in s3["skipped"])
    assert "t: not in est" in s3["skipped"]
    with pytest.raises(ConfigError, match="est.z.*frames"):
        M.score_trajectory({"z": gt["z"][:-1]}, gt, gear, scope)
    with pytest.raises(ConfigError, match="no known fields"):
        M.score_trajectory({"depth": gt["z"]}, {"depth": gt["z"]}, gear, scope)
    with pytest.raises(ConfigError, match="microscope"):
        M.score_trajectory(gt, gt, gear, None)


def test_score_trajectory_feature_mask_from_gt(gear, scope, traj):
    R, t = traj
    gt = _gt_dict(gear, scope, R, t)
    est = dict(gt, feature_z=gt["feature_z"] + 0.25)
    gt = dict(gt, feature_in_range=np.abs(gt["feature_z"]) < 5.0)
    s = M.score_trajectory(est, gt, gear, scope)
    fd = s["feature_depth"]
    assert set(fd["per_feature"]) == set(gear.feature_names)
    assert fd["overall"]["rmse"] == pytest.approx(0.25)
    assert fd["overall"]["n_out_of_range"] == int((~gt["feature_in_range"]).sum()) > 0


def test_camera_width_scales_mspd_thresholds(gear):
    wide = Microscope(camera=Camera(width=1280, height=960))
    R = np.eye(3)[None].repeat(3, 0)
    t = np.zeros((3, 3))
    s = M.score_trajectory({"R": R, "t": t}, {"R": R, "t": t}, gear, wide)
    assert s["pose"]["recall"]["mspd"]["thresholds"] == pytest.approx((2 * M.MSPD_THRESHOLDS_PX).tolist())
