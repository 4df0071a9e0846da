"""The paired comparison behind simbench regress: its false-alarm rate, its power, its blocks."""
import numpy as np
import pytest

from scenes.errors import ConfigError
from simbench.regression.paired import (BETTER, SAME, WORSE, block_length, block_weights,
                                        paired_change, verdict)


def _ar1(rng, shape, rho, scale):
    """|AR(1)| errors along the frames (last axis): a tracker's correlated errors."""
    e = rng.normal(0.0, scale, shape)
    for j in range(1, shape[-1]):
        e[..., j] = rho * e[..., j - 1] + np.sqrt(1 - rho ** 2) * e[..., j]
    return np.abs(e)


def test_block_resamples_have_n_frames_in_runs_of_the_block_length():
    """Each resample holds N frames, and (away from the wrap) frames enter in runs of the
    block's length: the correlation inside a block is kept."""
    w = block_weights(40, 500, 6, seed=3)
    assert w.shape == (500, 40)
    np.testing.assert_array_equal(w.sum(axis=1), 40)
    # every frame has the same chance to enter: the mean count is 1 (500 resamples: the
    # count's standard error is about sqrt(6/500) = 0.11, so 0.35 is 3 standard errors)
    assert np.abs(w.mean(axis=0) - 1).max() < 0.35
    # block length 1 resamples frames one by one: consecutive frames enter independently
    w1 = block_weights(40, 4000, 1, seed=3)
    r1 = np.corrcoef(w1[:, 10], w1[:, 11])[0, 1]
    r6 = np.corrcoef(block_weights(40, 4000, 6, seed=3)[:, 10],
                     block_weights(40, 4000, 6, seed=3)[:, 11])[0, 1]
    assert abs(r1) < 0.1 and r6 > 0.3     # 4000 resamples: the correlations' SE ~0.016
    assert block_length(40) == 6 and block_length(1) == 1 and block_length(100) == 10


def test_identical_runs_change_nothing_and_are_the_same():
    rng = np.random.default_rng(0)
    e = _ar1(rng, (2, 40), 0.5, 0.05)
    ch = paired_change(e, e.copy())
    assert ch["change"] == 0.0 and ch["low"] == 0.0 and ch["high"] == 0.0
    assert verdict(ch, 0.0) == SAME


def test_rmse_and_its_change_are_over_the_entries_paired_on_both_sides():
    b = np.array([[3.0, 4.0, np.nan, 1.0]])
    c = np.array([[0.0, 0.0, 5.0, np.nan]])
    ch = paired_change(b, c, n_boot=200)
    assert ch["n"] == 2
    assert ch["base"] == pytest.approx(np.sqrt(12.5)) and ch["cand"] == 0.0
    assert ch["change"] == pytest.approx(-np.sqrt(12.5))
    m = paired_change(np.array([0, 1, 1, 0.0]), np.array([1, 1, 1, 1.0]), statistic="mean", n_boot=200)
    assert m["change"] == pytest.approx(0.5)


def test_a_depth_bias_is_worse_and_its_removal_better():
    """|errors| of 0.05 um: a 0.2 um bias moves the RMSE by ~0.15 um, far above a 0.01 um
    minimum effect and far outside the interval's width."""
    rng = np.random.default_rng(1)
    signed = rng.normal(0.0, 0.05, (2, 40))
    base, biased = np.abs(signed), np.abs(signed + 0.2)
    assert verdict(paired_change(base, biased, level=0.99), 0.01) == WORSE
    assert verdict(paired_change(biased, base, level=0.99), 0.01) == BETTER


def test_a_change_below_the_minimum_effect_is_the_same():
    """Last bits: every error moved by 1e-7 um. The interval excludes zero, but the change is
    five orders below the minimum effect: the same. With no minimum effect it would be worse:
    the minimum effect is what absorbs it."""
    rng = np.random.default_rng(2)
    base = _ar1(rng, (2, 40), 0.5, 0.05)
    ch = paired_change(base, base + 1e-7, level=0.99)
    assert ch["low"] > 0
    assert verdict(ch, 0.01) == SAME
    assert verdict(ch, 0.0) == WORSE


def test_one_frame_on_another_branch_is_not_a_regression():
    """One frame of 40 whose error jumps (a tracker took another branch on frames differing in
    their last bits): the RMSE moves, but resamples without that frame change nothing, so the
    interval keeps zero."""
    rng = np.random.default_rng(3)
    base = _ar1(rng, (2, 40), 0.5, 0.05)
    cand = base.copy()
    cand[:, 17] += 1.0
    ch = paired_change(base, cand, level=0.99)
    assert ch["change"] > 0.05 and ch["low"] <= 0
    assert verdict(ch, 0.01) == SAME


@pytest.mark.parametrize("rho", [0.0, 0.7])
def test_the_false_alarm_rate_holds_on_exchangeable_runs(rho):
    """Baseline and candidate errors drawn from the same law (independent, |AR(1)| along the
    frames), no minimum effect: a verdict other than "same" is a false alarm. At a 90 %
    two-sided interval the rate is at most 10 %; over 300 trials its standard error is 1.7 %,
    so the bound checked, 15 %, is 3 standard errors above it. The blocks matter for the
    correlated case: with blocks of one frame its rate is checked above 15 % in the next test."""
    rng = np.random.default_rng(4)
    alarms = 0
    for t in range(300):
        b = _ar1(rng, (2, 40), rho, 0.05)
        c = _ar1(rng, (2, 40), rho, 0.05)
        alarms += verdict(paired_change(b, c, level=0.90, n_boot=1000, seed=t), 0.0) != SAME
    assert alarms / 300 <= 0.15


def test_without_blocks_correlated_errors_alarm_too_often():
    """The planted bug: resampling frame by frame (block 1) on errors correlated over ~10
    frames (rho 0.9) treats 40 frames as 40 independent ones; the interval is too narrow and
    the false-alarm rate at a 90 % interval rises well above 10 % (measured about 35-45 %;
    checked above 15 %, 3 standard errors of 300 trials above the nominal rate)."""
    rng = np.random.default_rng(5)
    alarms = 0
    for t in range(300):
        b = _ar1(rng, (2, 40), 0.9, 0.05)
        c = _ar1(rng, (2, 40), 0.9, 0.05)
        alarms += verdict(paired_change(b, c, level=0.90, n_boot=1000, block=1, seed=t), 0.0) != SAME
    assert alarms / 300 > 0.15


def test_bad_arguments_are_named():
    with pytest.raises(ConfigError, match="statistic"):
        paired_change([1.0], [1.0], statistic="median")
    with pytest.raises(ConfigError, match="level"):
        paired_change([1.0], [1.0], level=1.0)
    with pytest.raises(ConfigError, match="baseline's shape"):
        paired_change(np.ones((2, 3)), np.ones((2, 4)))
    with pytest.raises(ConfigError, match="min_effect"):
        verdict({"change": 1.0, "low": 1.0, "high": 1.0}, -0.1)
    with pytest.raises(ConfigError, match="bootstrap"):
        block_weights(0, 10, 1)
    # nothing paired: no change, the same
    ch = paired_change([np.nan, 1.0], [1.0, np.nan])
    assert ch["n"] == 0 and ch["change"] is None and verdict(ch, 0.0) == SAME
