"""The comparison table of simbench regress, on records made by hand (no render)."""
import json

import numpy as np
import pytest

from scenes.errors import ConfigError
from simbench.regression import compare, exit_status, to_markdown
from simbench.regression.record import FORMAT, read_baseline, write_baseline
from simbench.regression.suite import suite_from_dict


def _suite(**over):
    d = {"name": "t", "click_seeds": 2, "scene": [
        {"name": "flat", "calibration": {"preset": "calibration"}, "sequence": {"preset": "global-triangle"},
         "floors": {"depth_rmse_um": 0.5, "xy_px": 0.5}},
        {"name": "tilted", "calibration": {"preset": "calibration"}, "sequence": {"preset": "local-sine-tilted"}}]}
    d.update(over)
    return suite_from_dict(d)


def _record(suite, errors: dict, failed=None, estimator="m:E"):
    """A record as record() makes it: per scene the (runs, frames) error arrays and the runs'
    headline scores (each run's RMSE over its valid frames)."""
    scenes = {}
    for s in suite.scenes:
        e = errors.get(s.name, {})
        heads = []
        for r in range(suite.click_seeds):
            h = {k: float(np.sqrt(np.nanmean(a[r] ** 2))) for k, a in e.items() if k != "invalid_fraction"}
            h["invalid_fraction"] = float(e["invalid_fraction"][r].mean()) if "invalid_fraction" in e else 0.0
            heads.append(h)
        scenes[s.name] = {"calibration_dataset": "c", "sequence_dataset": "s", "n_frames": 40,
                          "failed": (failed or {}).get(s.name), "errors": e, "headlines": heads}
    return {"format": FORMAT, "suite": suite.name, "suite_runs_sha256": suite.runs_sha256,
            "estimator": estimator, "options": {}, "scenes": scenes}


def _errors(seed=0, scale=0.05):
    rng = np.random.default_rng(seed)
    return {"flat": {"depth_rmse_um": np.abs(rng.normal(0, scale, (2, 40))),
                     "invalid_fraction": np.zeros((2, 40))},
            "tilted": {"depth_rmse_um": np.abs(rng.normal(0, scale, (2, 40))),
                       "xy_px": np.abs(rng.normal(0, 0.1, (2, 40))),
                       "invalid_fraction": np.zeros((2, 40))}}


def _row(report, scene, metric):
    (r,) = [r for r in report["rows"] if r["scene"] == scene and r["metric"] == metric]
    return r


def test_the_same_errors_are_the_same_everywhere_and_pass():
    s = _suite()
    b = _record(s, _errors())
    rep = compare(b, _record(s, _errors()), s)
    assert {r["verdict"] for r in rep["rows"]} == {"same"}
    assert exit_status(rep) == 0 and rep["regressions"] == 0
    # five comparisons share the false-alarm rate (Bonferroni)
    assert rep["comparisons"] == 5 and rep["level"] == pytest.approx(1 - 0.05 / 5)


def test_a_bias_on_one_scene_is_worse_there_only_and_fails():
    s = _suite()
    base = _errors()
    cand = _errors()
    cand["tilted"]["depth_rmse_um"] = cand["tilted"]["depth_rmse_um"] + 0.2
    rep = compare(_record(s, base), _record(s, cand), s)
    assert _row(rep, "tilted", "depth_rmse_um")["verdict"] == "worse"
    assert _row(rep, "flat", "depth_rmse_um")["verdict"] == "same"
    assert _row(rep, "tilted", "xy_px")["verdict"] == "same"
    assert exit_status(rep) == 1 and rep["regressions"] == 1
    md = to_markdown(rep)
    assert "| tilted | depth_rmse_um |" in md and "**worse**" in md


def test_an_improvement_is_better_and_passes():
    s = _suite()
    base = _errors()
    cand = _errors()
    cand["tilted"]["xy_px"] = cand["tilted"]["xy_px"] * 0.3
    rep = compare(_record(s, base), _record(s, cand), s)
    assert _row(rep, "tilted", "xy_px")["verdict"] == "better"
    assert exit_status(rep) == 0 and rep["improvements"] == 1


def test_more_frames_flagged_invalid_is_worse():
    """An estimator that flags its hard frames lowers its RMSE; the invalid share catches it:
    8 frames of 40 spread over the sequence, in both runs. (Eight consecutive ones fall into
    one or two of the seven blocks: at this table's level that is within what blocks of
    correlated errors do by chance, and the verdict is "same".)"""
    s = _suite()
    cand = _errors()
    cand["flat"]["invalid_fraction"][:, ::5] = 1.0
    rep = compare(_record(s, _errors()), _record(s, cand), s)
    assert _row(rep, "flat", "invalid_fraction")["verdict"] == "worse"


def test_a_metric_no_longer_estimated_or_a_scene_that_fails_is_a_regression():
    s = _suite()
    cand = _errors()
    del cand["tilted"]["xy_px"]
    rep = compare(_record(s, _errors()), _record(s, cand), s)
    assert _row(rep, "tilted", "xy_px")["verdict"] == "no longer estimated" and exit_status(rep) == 1
    # a metric the baseline lacked is new, not a regression
    rep = compare(_record(s, cand), _record(s, _errors()), s)
    assert _row(rep, "tilted", "xy_px")["verdict"] == "new" and exit_status(rep) == 0
    rep = compare(_record(s, _errors()), _record(s, _errors(), failed={"flat": "ConfigError: x"}), s)
    assert _row(rep, "flat", "runs")["verdict"] == "worse" and exit_status(rep) == 1
    rep = compare(_record(s, _errors(), failed={"flat": "x"}), _record(s, _errors(), failed={"flat": "x"}), s)
    assert _row(rep, "flat", "runs")["verdict"] == "same"


def test_a_missed_floor_fails_and_a_floor_on_an_unscored_metric_is_not_checked():
    """flat's floors: depth 0.5 um (scored: met at 0.05 um, missed at 0.8 um) and xy 0.5 px
    (not scored on flat: not checked)."""
    s = _suite()
    rep = compare(_record(s, _errors()), _record(s, _errors()), s)
    assert [(f["scene"], f["metric"], f["met"]) for f in rep["floors"]] == [("flat", "depth_rmse_um", True)]
    cand = _errors()
    cand["flat"]["depth_rmse_um"] = cand["flat"]["depth_rmse_um"] + 0.8
    base = _errors()
    base["flat"]["depth_rmse_um"] = base["flat"]["depth_rmse_um"] + 0.8
    rep = compare(_record(s, base), _record(s, cand), s)
    assert rep["regressions"] == 0 and rep["floors_missed"] == 1 and exit_status(rep) == 1
    assert "depth_rmse_um < 0.5 | 0 of 2 | **no**" in to_markdown(rep)


def test_a_baseline_round_trips_and_another_suite_is_refused(tmp_path):
    s = _suite()
    rec = _record(s, _errors())
    rec["scenes"]["flat"]["errors"]["depth_rmse_um"][0, 3] = np.nan
    p = write_baseline(rec, tmp_path / "b.json")
    back = read_baseline(p, s)
    np.testing.assert_allclose(back["scenes"]["flat"]["errors"]["depth_rmse_um"],
                               rec["scenes"]["flat"]["errors"]["depth_rmse_um"], rtol=1e-8)
    assert compare(back, rec, s)["regressions"] == 0
    other = _suite(name="u")
    with pytest.raises(ConfigError, match="recorded on suite 't', not 'u'"):
        read_baseline(p, other)
    changed = _suite(click_seeds=3)
    with pytest.raises(ConfigError, match="another version of suite"):
        read_baseline(p, changed)
    (tmp_path / "x.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ConfigError, match="not a baseline file"):
        read_baseline(tmp_path / "x.json", s)
    with pytest.raises(FileNotFoundError):
        read_baseline(tmp_path / "none.json", s)
