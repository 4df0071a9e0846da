"""The scoring's output as an interface: every section, key and per-frame series of
score_trajectory on a trajectory small enough to compute by hand, and the summaries,
cycles, recalls, thresholds and per-feature depth errors it is built from (tests
written against mutmut's survivors, results/mutation/metrics.md)."""
import math

import numpy as np
import pytest

from scenes.camera import Microscope
from scenes.errors import ConfigError
from scenes.gear import build_gear
from scenes.geometry import rot_x, rot_z
from simbench import metrics as M

GEAR = build_gear()
MIC = Microscope()


def _traj():
    """Four frames: truth, and an estimate with known errors (frame 2 invalid)."""
    Rg = np.stack([rot_z(0.1 * i) for i in range(4)])
    tg = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [0.0, 1.0, 3.0], [1.0, 1.0, 4.0]])
    Re = np.stack([rot_x(math.radians(2.0)) @ R for R in Rg])
    te = tg + [0.3, -0.4, 0.5]
    Re[2], te[2] = np.nan, np.nan
    zg = np.array([0.0, 1.0, 2.0, 3.0])
    ze = zg + [0.1, -0.2, np.nan, 0.3]
    uvg = np.array([[10.0, 20.0], [11.0, 21.0], [12.0, 22.0], [13.0, 23.0]])
    uve = uvg + [[3.0, 4.0], [0.0, 1.0], [np.nan, np.nan], [-1.0, 0.0]]
    F = len(GEAR.feature_names)
    fg = np.zeros((4, F))
    fe = fg + 0.25
    fe[1, :3] = np.nan
    est = {"z": ze, "uv": uve, "R": Re, "t": te, "feature_z": fe, "foo": 1}
    gt = {"z": zg, "uv": uvg, "R": Rg, "t": tg, "feature_z": fg, "bar": 2}
    return est, gt


def test_score_trajectory_sections_keys_and_series():
    est, gt = _traj()
    s = M.score_trajectory(est, gt, GEAR, MIC, period_frames=2.0, per_frame=True)
    assert s["n_frames"] == 4
    assert s["fields"] == sorted(f"{side}.{k}" for side in ("est", "gt")
                                 for k in ("z", "uv", "R", "t", "feature_z"))
    assert s["skipped"] == [] and s["ignored"] == ["est.foo", "gt.bar"]
    assert s["notes"] == ["MSPD uses the parallel (telecentric) projection: it ignores t_z by "
                          "construction; depth is scored by depth, te and MSSD"]
    # depth
    d = s["depth"]
    assert d["n_frames"] == 4 and d["n_valid"] == 3 and d["n_invalid"] == 1
    assert d["rmse"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09) / 3))
    assert d["bias"] == pytest.approx((0.1 - 0.2 + 0.3) / 3)
    assert d["per_cycle"]["n_cycles"] == 2 and d["per_cycle"]["n_complete"] == 2
    # xy: uv against uv, its bias over the valid frames
    xy = s["xy"]
    assert xy["source"] == {"est": "est.uv", "gt": "gt.uv"}
    assert xy["px"]["max"] == pytest.approx(5.0) and xy["px"]["n_invalid"] == 1
    assert xy["um"]["max"] == pytest.approx(5.0 * MIC.um_per_px)
    np.testing.assert_allclose(xy["bias_uv_px"], [2.0 / 3, 5.0 / 3])
    # rotation: 2 deg about x for every valid frame
    rot = s["rotation"]
    assert rot["n_symmetries"] == len(GEAR.symmetries)
    assert rot["geodesic_deg"]["mean"] == pytest.approx(2.0, abs=1e-9)
    assert rot["geodesic_sym_deg"]["max"] == pytest.approx(2.0, abs=1e-9)
    assert rot["spin_sym_deg"]["max"] == pytest.approx(0.0, abs=1e-9)       # a tilt: no spin
    # translation
    tr = s["translation"]
    assert tr["te_um"]["mean"] == pytest.approx(math.sqrt(0.09 + 0.16 + 0.25))
    np.testing.assert_allclose(tr["bias_xyz_um"], [0.3, -0.4, 0.5])
    np.testing.assert_allclose(tr["rmse_xyz_um"], [0.3, 0.4, 0.5])
    # pose
    pose = s["pose"]
    assert pose["diameter_um"] == pytest.approx(GEAR.diameter)
    assert pose["n_points"] == len(GEAR.mesh.vertices)
    assert pose["n_symmetries"] == len(GEAR.symmetries)
    for k in ("mssd_um", "mspd_px", "add_um", "add_sym_um", "adi_um"):
        assert pose[k]["n_valid"] == 3 and pose[k]["n_invalid"] == 1, k
    rec = pose["recall"]
    assert set(rec) == {"mssd", "mspd", "add", "add_sym", "adi"}
    assert rec["mssd"]["unit"] == "um" and rec["mspd"]["unit"] == "px"
    np.testing.assert_allclose(rec["mssd"]["thresholds"], M.MSSD_THRESHOLDS_REL * GEAR.diameter)
    np.testing.assert_allclose(rec["mspd"]["thresholds"], M.MSPD_THRESHOLDS_PX)      # 640 px wide
    np.testing.assert_allclose(rec["add"]["thresholds"], [0.1 * GEAR.diameter])
    assert rec["mssd"]["thresholds_rel"] == pytest.approx(list(M.MSSD_THRESHOLDS_REL))
    assert "thresholds_rel" not in rec["mspd"]
    assert rec["add"]["average_recall"] == pytest.approx(np.mean(rec["add"]["recall"]))
    # per-feature depth
    fd = s["feature_depth"]["overall"]
    assert fd["n_nan"] == 3 and fd["bias"] == pytest.approx(0.25)
    # the per-frame series, exactly
    pf = s["per_frame"]
    assert set(pf) == {"depth_error_um", "xy_error_px", "rotation_error_deg",
                       "rotation_error_sym_deg", "spin_error_sym_deg", "te_um", "mssd_um", "mspd_px", "add_um",
                       "add_sym_um", "adi_um", "feature_depth_error_um"}
    np.testing.assert_allclose(np.array(pf["depth_error_um"], dtype=float),
                               [0.1, -0.2, np.nan, 0.3], equal_nan=True)
    np.testing.assert_allclose(np.array(pf["xy_error_px"], dtype=float), [5.0, 1.0, np.nan, 1.0],
                               equal_nan=True)
    assert pf["te_um"][2] is None and pf["rotation_error_deg"][0] == pytest.approx(2.0)
    assert "per_frame" not in M.score_trajectory(est, gt, GEAR, MIC)


def test_what_one_side_lacks_is_skipped_and_a_t_stands_in_for_uv():
    est, gt = _traj()
    e = {"z": est["z"], "t": est["t"]}
    g = {"uv": gt["uv"], "R": gt["R"], "t": gt["t"]}
    s = M.score_trajectory(e, g, GEAR, MIC)
    assert s["skipped"] == ["z: not in gt", "R: not in est",      # uv: the projection of t
                            "pose (MSSD/MSPD/ADD/ADI): needs both R and t in est and gt"]
    assert s["xy"]["source"] == {"est": "est.t", "gt": "gt.uv"}
    assert s["notes"] == ["xy error of est.t against gt.uv; a t is taken as the projection "
                          "of the model origin"]
    assert "depth" not in s and "rotation" not in s and "translation" in s
    with pytest.raises(ConfigError, match="no known fields"):
        M.score_trajectory({"foo": [1]}, {"bar": [1]}, GEAR, MIC)
    with pytest.raises(ConfigError, match=r"^est.z = .*one row per frame"):
        M.score_trajectory({"z": 1.0}, {"z": [1.0]}, GEAR, MIC)
    with pytest.raises(ConfigError, match="^microscope = 'str'"):
        M.score_trajectory(est, gt, GEAR, "scope")


def test_summaries_count_and_skip_the_invalid_frames():
    s = M.summarize_errors([1.0, np.nan, 3.0, 2.0])
    assert s == {"mean": 2.0, "median": 2.0, "rmse": pytest.approx(math.sqrt(14 / 3)), "max": 3.0,
                 "n_frames": 4, "n_valid": 3, "n_invalid": 1, "invalid_fraction": 0.25}
    empty = M.summarize_errors([np.nan, np.nan])
    assert math.isnan(empty["mean"]) and math.isnan(empty["max"]) and empty["n_invalid"] == 2
    assert math.isnan(M.summarize_errors([])["invalid_fraction"])
    d = M.depth_errors([1.0, np.nan, 2.5], [0.5, 0.0, 3.0])
    assert d["max_abs"] == pytest.approx(0.5) and d["mae"] == pytest.approx(0.5)
    assert d["n_valid"] == 2 and d["invalid_fraction"] == pytest.approx(1 / 3)


def test_recall_is_strictly_below_with_invalid_frames_missing():
    r = M.recall([1.0, 2.0, np.nan, 0.5], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(r, [0.25, 0.5, 0.75])
    assert M.average_recall([1.0, 2.0, np.nan, 0.5], [1.0, 2.0, 3.0]) == pytest.approx(0.5)
    assert np.isnan(M.recall([], [1.0, 2.0])).all() and len(M.recall([], [1.0, 2.0])) == 2
    with pytest.raises(ConfigError, match="^thresholds"):
        M.recall([1.0], [np.inf])


def test_thresholds_scale_with_the_object_and_the_image():
    np.testing.assert_allclose(M.mssd_thresholds(20.0), M.MSSD_THRESHOLDS_REL * 20.0)
    np.testing.assert_allclose(M.mssd_thresholds(20.0, rel=[0.1, 0.2]), [2.0, 4.0])
    np.testing.assert_allclose(M.mspd_thresholds(320.0), M.MSPD_THRESHOLDS_PX / 2)
    np.testing.assert_allclose(M.mspd_thresholds(1280.0, px=[5.0]), [10.0])
    np.testing.assert_allclose(M.add_thresholds(20.0), [2.0])
    np.testing.assert_allclose(M.add_thresholds(20.0, 0.2), [4.0])
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ConfigError, match="^diameter"):
            M.mssd_thresholds(bad)
        with pytest.raises(ConfigError, match="^image_width_px"):
            M.mspd_thresholds(bad)


def test_cycles_by_period_with_a_start_and_by_phase():
    np.testing.assert_array_equal(M.cycle_index(7, period_frames=2.5), [0, 0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(M.cycle_index(5, period_frames=2.0, start_frame=1.0),
                                  [-1, 0, 0, 1, 1])
    ph = np.array([0.0, 3.0, 6.3, 9.0, 12.6])
    np.testing.assert_array_equal(M.cycle_index(5, phase=ph), [0, 0, 1, 1, 2])
    for kw, field in (({}, "period_frames/phase"), ({"period_frames": 2.0, "phase": ph},
                                                    "period_frames/phase"),
                      ({"period_frames": 0.0}, "period_frames"),
                      ({"period_frames": np.inf}, "period_frames"),
                      ({"phase": ph[:4]}, "phase"), ({"phase": ph[::-1]}, "phase"),
                      ({"phase": np.r_[ph[:4], np.nan]}, "phase")):
        with pytest.raises(ConfigError) as exc:
            M.cycle_index(5, **kw)
        assert exc.value.field == field, kw


def test_per_cycle_errors_say_which_cycles_are_complete():
    zg = np.arange(10, dtype=float)
    ze = zg + np.r_[np.full(4, 0.1), np.full(4, 0.3), np.full(2, 1.0)]
    c = M.depth_errors_per_cycle(ze, zg, period_frames=4.0)
    assert [x["cycle"] for x in c["cycles"]] == [0, 1, 2]
    assert [x["complete"] for x in c["cycles"]] == [True, True, False]
    assert [(x["first_frame"], x["last_frame"]) for x in c["cycles"]] == [(0, 3), (4, 7), (8, 9)]
    assert c["n_cycles"] == 3 and c["n_complete"] == 2
    assert c["rmse_min"] == pytest.approx(0.1) and c["rmse_max"] == pytest.approx(0.3)
    assert c["rmse_mean"] == pytest.approx(0.2) and c["rmse_std"] == pytest.approx(0.1)
    # by phase: a cycle is complete where its frames reach within one step of both ends
    # (the last frame, at exactly 4 pi, starts a third cycle it cannot complete)
    ph = np.linspace(0, 4 * np.pi, 9)
    cp = M.depth_errors_per_cycle(ze[:9], zg[:9], phase=ph)
    assert [x["complete"] for x in cp["cycles"]] == [True, True, False]
    part = M.depth_errors_per_cycle(ze[:6], zg[:6], phase=ph[:6])
    assert [x["complete"] for x in part["cycles"]] == [True, False]
    none = M.depth_errors_per_cycle(ze[:3], zg[:3], period_frames=4.0)
    assert none["n_complete"] == 0 and math.isnan(none["rmse_min"]) and math.isnan(none["rmse_std"])


def test_per_feature_depth_errors_count_every_entry():
    ze = np.array([[0.1, np.nan, 0.5], [0.2, 0.4, np.nan], [np.nan, 0.0, 1.5]])
    zg = np.zeros((3, 3))
    mask = np.array([[True, True, True], [True, False, True], [False, True, True]])
    d = M.feature_depth_errors(ze, zg, mask, ["a", "b", "c"])
    assert list(d["per_feature"]) == ["a", "b", "c"] and d["n_frames"] == 3 and d["n_features"] == 3
    a, b, c = (d["per_feature"][k] for k in "abc")
    assert (a["n_entries"], a["n_used"], a["n_nan"], a["n_out_of_range"]) == (3, 2, 1, 0)
    assert (b["n_used"], b["n_nan"], b["n_out_of_range"]) == (1, 1, 1)
    assert a["rmse"] == pytest.approx(math.sqrt((0.01 + 0.04) / 2))
    assert a["invalid_fraction"] == pytest.approx(1 / 3)
    assert c["max_abs"] == pytest.approx(1.5)
    ov = d["overall"]
    assert ov["n_used"] + ov["n_nan"] + ov["n_out_of_range"] == ov["n_entries"] == 9
    assert d["overall_all_finite"]["max_abs"] == pytest.approx(1.5)
    assert d["overall_all_finite"]["rmse"] == pytest.approx(
        math.sqrt((0.01 + 0.25 + 0.04 + 0.16 + 0.0 + 2.25) / 6))
    # a (F,) mask broadcasts over frames; 0/1 works; default names f00..; bad masks named
    d2 = M.feature_depth_errors(ze, zg, np.array([1, 0, 1]))
    assert list(d2["per_feature"]) == ["f00", "f01", "f02"]
    assert d2["per_feature"]["f01"]["n_used"] == 0
    for bad, words in ((np.array([0.5, 1, 1]), "boolean"), (np.ones((2, 3), bool), "shape")):
        with pytest.raises(ConfigError, match=words) as exc:
            M.feature_depth_errors(ze, zg, bad)
        assert exc.value.field == "feature_in_range"
    with pytest.raises(ConfigError) as exc:
        M.feature_depth_errors(ze, zg, None, ["a"])
    assert exc.value.field == "feature_names"
    with pytest.raises(ConfigError) as exc:
        M.feature_depth_errors(ze[:2], zg)
    assert exc.value.field == "feature_z_est"
    with pytest.raises(ConfigError) as exc:
        M.feature_depth_errors(ze, np.full((3, 3), np.nan))
    assert exc.value.field == "feature_z_gt"


@pytest.mark.parametrize("args,field", [
    ((np.eye(3)[None], np.zeros((1, 3)), np.eye(3)[None], np.zeros((2, 3))), "t_gt"),
    ((np.eye(3), np.zeros(3), np.eye(3)[None], np.zeros((1, 3))), "R_est/t_est/R_gt/t_gt"),
    ((np.eye(3)[None], np.zeros((1, 3)), np.full((1, 3, 3), np.nan), np.zeros((1, 3))), "R_gt"),
    ((np.eye(3)[None], np.zeros((1, 3)), np.eye(3)[None], np.full((1, 3), np.nan)), "t_gt"),
    ((np.eye(3)[None], np.zeros((1, 3)), 2 * np.eye(3)[None], np.zeros((1, 3))), "R_gt[0]"),
    ((2 * np.eye(3)[None], np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3))), "R_est[0]"),
    ((np.eye(3)[None], np.zeros((1, 2)), np.eye(3)[None], np.zeros((1, 3))), "t_est"),
])
def test_pose_errors_name_the_input_at_fault(args, field):
    with pytest.raises(ConfigError) as exc:
        M.add(*args, GEAR.mesh.vertices)
    assert exc.value.field == field


def test_pose_errors_of_one_frame_are_a_number_and_an_invalid_estimate_is_nan():
    R, t = rot_z(0.3), np.array([1.0, 2.0, 3.0])
    v = M.add(R, t + [0.0, 0.0, 0.5], R, t, GEAR.mesh.vertices)
    assert isinstance(v, float) and v == pytest.approx(0.5)
    assert M.mssd(R, t, R, t, GEAR.mesh.vertices, GEAR.symmetries) == pytest.approx(0.0, abs=1e-12)
    many = M.adi(np.stack([R, np.full((3, 3), np.nan)]), np.stack([t, t]), np.stack([R, R]),
                 np.stack([t, t]), GEAR.mesh.vertices)
    assert many[0] == pytest.approx(0.0, abs=1e-12) and np.isnan(many[1])
    with pytest.raises(ConfigError) as exc:
        M.add(R, t, R, t, np.zeros((0, 3)))
    assert exc.value.field == "pts"
    with pytest.raises(ConfigError) as exc:
        M.mssd(R, t, R, t, GEAR.mesh.vertices, np.eye(3))
    assert exc.value.field == "symmetries"
