"""An experiment's headline over runs (simbench.runs): pure functions on score dicts."""
import numpy as np
import pytest

from simbench.runs import (DIVERGENCE_FACTOR, MAX_INVALID_FRACTION, RunId, divergences, floors_met,
                           frame_errors, headline, summarise)


def scores(depth, xy=None):
    s = {"depth": {"rmse": depth}, "timing": {"ms_per_frame_mean": 2.0}}
    if xy is not None:
        s["xy"] = {"px": {"rmse": xy}}
    return s


def test_headline_reads_the_scores_and_leaves_out_what_was_not_scored():
    h = headline(scores(0.3, 0.4))
    assert h["depth_rmse_um"] == 0.3 and h["xy_px"] == 0.4 and h["ms_per_frame"] == 2.0
    assert h["rotation_deg"] is None and h["feature_depth_rmse_um"] is None
    assert headline({"depth": {"rmse": float("nan")}})["depth_rmse_um"] is None


def test_summary_is_median_min_max_and_a_floor_needs_every_run():
    rows = [headline(scores(v)) for v in (0.2, 0.45, 0.3, 0.7, 0.25)]
    m = summarise(rows)["depth_rmse_um"]
    assert (m["median"], m["min"], m["max"], m["n"]) == (0.3, 0.2, 0.7, 5)
    f = floors_met(rows, {"depth_rmse_um": 0.5})["depth_rmse_um"]
    assert f == {"floor": 0.5, "runs_met": 4, "runs": 5, "met": False}
    assert floors_met(rows[:3], {"depth_rmse_um": 0.5})["depth_rmse_um"]["met"]
    # a run that scored nothing does not meet a floor
    assert not floors_met([headline({})], {"depth_rmse_um": 0.5})["depth_rmse_um"]["met"]
    assert "xy_px" not in summarise(rows)


def test_a_run_that_flags_most_frames_meets_no_floor():
    """Scores are over the valid frames: a run with 0.009 um over 4 valid frames of 60
    (93 % flagged) does not meet 0.5 um; 10 % flagged (the limit) still may."""
    assert MAX_INVALID_FRACTION == 0.1
    few = scores(0.009)
    few["depth"]["invalid_fraction"] = 56 / 60
    h = headline(few)
    assert h["invalid_fraction"] == pytest.approx(56 / 60)
    assert floors_met([h], {"depth_rmse_um": 0.5})["depth_rmse_um"]["runs_met"] == 0
    some = scores(0.3)
    some["depth"]["invalid_fraction"] = 0.1
    assert floors_met([headline(some)], {"depth_rmse_um": 0.5})["depth_rmse_um"]["met"]


def test_divergences_are_the_frames_beyond_twice_the_floor_as_spans():
    e = {"depth_error_um": [0.1, -1.2, 1.5, 0.2, None, 1.01, 3.0],
         "xy_error_px": [0.1] * 7}
    d = divergences(e, {"depth_rmse_um": 0.5, "xy_px": 0.5, "rotation_deg": 1.0})
    assert DIVERGENCE_FACTOR == 2.0
    assert d == {"depth_rmse_um": {"spans": [[1, 2], [5, 6]], "worst": 3.0, "frames": 4}}


def test_per_feature_errors_are_a_frames_root_mean_square():
    e = {"feature_depth_error_um": [[3.0, 4.0], [None, None], [1.0, None]]}
    f = frame_errors(e, "feature_depth_rmse_um")
    np.testing.assert_allclose(f, [np.sqrt(12.5), np.nan, 1.0])
    assert frame_errors(e, "depth_rmse_um") is None and frame_errors(e, "ms_per_frame") is None


def test_run_ids_read_as_render_and_click_seed():
    assert str(RunId(1, 3)) == "r1-c3" and RunId(0, 2) == (0, 2)
