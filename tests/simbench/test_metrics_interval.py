"""Interval coverage: the estimator's own standard errors against the truth."""
import math

import numpy as np
import pytest

from scenes.camera import Microscope
from scenes.errors import ConfigError
from scenes.gear import build_gear
from simbench import metrics as M


def test_coverage_counts_the_intervals_that_hold_the_truth():
    # |err| / se = 0.5, 1.0, 1.9 inside 1.96; 2.5 outside; NaN entries are not counted
    err = np.array([0.05, -0.2, 0.38, 0.5, np.nan, 0.1])
    se = np.array([0.1, 0.2, 0.2, 0.2, 0.1, np.nan])
    c = M.interval_coverage(err, se)
    assert c["n"] == 4 and c["coverage"] == pytest.approx(0.75)
    assert c["rms_normalised"] == pytest.approx(math.sqrt((0.25 + 1 + 1.9 ** 2 + 2.5 ** 2) / 4))
    assert c["median_se"] == pytest.approx(0.2)
    assert M.interval_coverage(err, se, level=0.5)["coverage"] == pytest.approx(0.25)   # z = 0.674
    assert math.isnan(M.interval_coverage([np.nan], [0.1])["coverage"])


def test_coverage_of_honest_errors_is_the_level():
    """4000 normal errors with their true standard errors: coverage within 0.93-0.97 (its
    binomial sd is 0.34 %, the window 6 of them) and rms of err / se within 0.96-1.04."""
    rng = np.random.default_rng(0)
    se = rng.uniform(0.01, 0.1, 4000)
    c = M.interval_coverage(rng.normal(0, se), se)
    assert 0.93 < c["coverage"] < 0.97 and 0.96 < c["rms_normalised"] < 1.04
    half = M.interval_coverage(rng.normal(0, se), se / 2)     # standard errors too small by 2
    assert half["coverage"] < 0.75


def test_coverage_refuses_bad_arguments():
    with pytest.raises(ConfigError, match="level"):
        M.interval_coverage([0.1], [0.1], level=1.0)
    with pytest.raises(ConfigError, match="match"):
        M.interval_coverage([0.1, 0.2], [0.1])
    with pytest.raises(ConfigError, match="> 0"):
        M.interval_coverage([0.1], [0.0])


def test_score_trajectory_reports_coverage_where_the_estimator_gave_standard_errors():
    n = 50
    rng = np.random.default_rng(1)
    zg = np.linspace(-3, 3, n)
    uvg = np.tile([320.0, 240.0], (n, 1))
    est = {"z": zg + 0.01 * rng.standard_normal(n), "z_se": np.full(n, 0.01),
           "uv": uvg + 0.1 * rng.standard_normal((n, 2)), "uv_se": np.full((n, 2), 0.1)}
    s = M.score_trajectory(est, {"z": zg, "uv": uvg}, build_gear(), Microscope())
    assert s["depth"]["interval"]["n"] == n and s["xy"]["interval"]["n"] == 2 * n
    assert s["depth"]["interval"]["coverage"] > 0.8 and s["xy"]["interval"]["coverage"] > 0.8
    assert not s["ignored"]
    bare = M.score_trajectory({"z": est["z"]}, {"z": zg}, build_gear(), Microscope())
    assert "interval" not in bare["depth"]
