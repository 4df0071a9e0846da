"""Paired comparison of two runs of an estimator on the same frames.

A regression check asks whether a change made an estimator worse *on these
frames*. Both runs see the very same frames and clicks, so each frame's error
under the baseline is paired with its error under the candidate: what is
compared is the change of a summary (the RMSE of an error series, the share of
frames flagged invalid) with an interval from resampling the frames, paired.

Errors along a trajectory are correlated over a few frames (a tracker carries
its state, a filter smooths), so frames are resampled in blocks: the circular
moving-block bootstrap (Kuensch 1989; Politis and Romano 1992) with blocks of
about sqrt(N) frames, the same blocks for both runs and for every run of a
scene (the click seeds), so that the pairing is kept. The resampled changes
give the change's standard error; the interval is that error times a
Student-t quantile, widened for the few blocks a short sequence has: with k
blocks, ``t(k-1) * sqrt(k / (k-1))``, the small-sample correction of
Hesterberg's expanded percentile interval ("What teachers should know about
the bootstrap", The American Statistician 69, 2015) with the blocks as the
sample. A plain percentile interval from 7 blocks covered 82 % where it
claimed 90 % (300 pairs of independent series of 2 x 40 errors; this form
91 %, and tests/simbench/test_regression_paired.py bounds its rate); the
t form also needs no tail quantile beyond what 10^4 resamples resolve, which
the small false-alarm rate of each of a table's comparisons would ask.

A verdict needs both: the interval excludes no change, *and* the change is at
least the metric's minimum effect in its own unit. Frames rendered on another
CPU differ in their last bits, and an estimator's errors move with them by
amounts far below any minimum effect; one frame on which a tracker takes
another branch moves the RMSE, but in a resample that leaves it out the
change vanishes, so that the interval keeps zero.

Pure functions on arrays: :func:`block_weights` (the resamples),
:func:`paired_change` (a change with its interval), :func:`verdict`.
"""
from __future__ import annotations

import math

import numpy as np

from scenes.errors import ConfigError

__all__ = ["STATISTICS", "block_length", "block_weights", "paired_change", "verdict",
           "BETTER", "SAME", "WORSE"]

BETTER, SAME, WORSE = "better", "same", "worse"

#: how a summary is made of per-entry values: the RMSE of errors, the mean of 0/1 flags
STATISTICS = ("rmse", "mean")


def block_length(n_frames: int) -> int:
    """Blocks of about sqrt(N) frames (at least 1): long enough to keep the correlation of a
    tracker's errors over a few frames inside a block, short enough to leave many blocks."""
    return max(1, int(round(math.sqrt(max(int(n_frames), 1)))))


def block_weights(n_frames: int, n_boot: int, block: int, seed: int = 0) -> np.ndarray:
    """(n_boot, N) counts: how often each frame enters each circular moving-block resample.

    Each resample strings together ceil(N / block) blocks of ``block`` consecutive frames
    (wrapping round the end) from random starts and keeps the first N frames, so that
    every resample has N frames and every frame the same chance to enter.
    """
    n, b = int(n_frames), int(block)
    if n < 1 or b < 1 or n_boot < 1:
        raise ConfigError("bootstrap", (n, b, n_boot), "frames, block length and resamples must be >= 1")
    rng = np.random.default_rng([int(seed), n, b, 11])
    k = -(-n // b)
    starts = rng.integers(0, n, size=(n_boot, k))
    idx = ((starts[:, :, None] + np.arange(b)[None, None, :]) % n).reshape(n_boot, k * b)[:, :n]
    w = np.zeros((n_boot, n))
    np.add.at(w, (np.repeat(np.arange(n_boot), n), idx.ravel()), 1.0)
    return w


def _summary(total, count, statistic):
    with np.errstate(invalid="ignore", divide="ignore"):
        m = total / count
    return np.sqrt(m) if statistic == "rmse" else m


def paired_change(base, cand, *, statistic: str = "rmse", level: float = 0.95, n_boot: int = 10000,
                  block: int | None = None, seed: int = 0) -> dict:
    """The change of a summary from ``base`` to ``cand``, with its paired bootstrap interval.

    Parameters
    ----------
    base, cand : array_like, (R, N) or (N,)
        Per-entry values of the two runs on the same frames: R runs (one per click seed)
        by N frames. ``rmse`` takes absolute errors (NaN where there is none), ``mean``
        0/1 flags. Only entries finite in both are compared.
    statistic : {"rmse", "mean"}
        The summary: root mean square or mean over the paired entries.
    level : float
        Two-sided level of the interval, in (0, 1).
    n_boot : int
        Resamples. The interval's tails hold ``n_boot * (1 - level) / 2`` of them each.
    block : int, optional
        Block length in frames (default :func:`block_length` of N).
    seed : int
        Seed of the resamples: the same seed gives the same interval.

    Returns
    -------
    dict
        ``n`` (paired entries), ``base`` and ``cand`` (their summaries), ``change``
        (cand - base), ``se`` (its bootstrap standard error), ``low`` and ``high`` (the
        interval of the change), ``level``, ``block``, ``blocks`` (k, the sample the
        t quantile counts). The summaries and the change are None where no entry pairs.
    """
    if statistic not in STATISTICS:
        raise ConfigError("statistic", statistic, f"must be one of {', '.join(STATISTICS)}")
    if not 0.0 < float(level) < 1.0:
        raise ConfigError("level", level, "must lie in (0, 1)")
    b = np.atleast_2d(np.asarray(base, float))
    c = np.atleast_2d(np.asarray(cand, float))
    if b.shape != c.shape:
        raise ConfigError("cand", c.shape, f"must have the baseline's shape {b.shape} (runs x frames)")
    n_frames = b.shape[1]
    block = block_length(n_frames) if block is None else int(block)
    k = -(-n_frames // block)
    out = {"n": 0, "base": None, "cand": None, "change": None, "se": None, "low": None, "high": None,
           "level": float(level), "block": block, "blocks": k}
    ok = np.isfinite(b) & np.isfinite(c)
    if not ok.any():
        return out
    p = (lambda x: np.where(ok, x, 0.0) ** 2) if statistic == "rmse" else (lambda x: np.where(ok, x, 0.0))
    count = ok.sum(axis=0).astype(float)                 # paired entries per frame (over runs)
    tb, tc = p(b).sum(axis=0), p(c).sum(axis=0)
    sb, sc = _summary(tb.sum(), count.sum(), statistic), _summary(tc.sum(), count.sum(), statistic)
    w = block_weights(n_frames, n_boot, block, seed)
    nb = w @ count
    keep = nb > 0
    d = _summary(w @ tc, nb, statistic)[keep] - _summary(w @ tb, nb, statistic)[keep]
    se = float(np.std(d, ddof=1)) if d.size > 1 else 0.0
    half = 0.0 if se == 0.0 else se * _t_factor(k, level)
    change = float(sc - sb)
    out.update(n=int(ok.sum()), base=float(sb), cand=float(sc), change=change, se=se,
               low=change - half, high=change + half)
    return out


def _t_factor(k: int, level: float) -> float:
    """The interval's half-width in standard errors: Student's t with k-1 degrees of freedom
    at the two-sided ``level``, times sqrt(k / (k-1)) (k >= 2; one block: no interval)."""
    from scipy.stats import t
    if k < 2:
        return math.inf
    return float(t.ppf(0.5 + 0.5 * float(level), k - 1) * math.sqrt(k / (k - 1)))


def verdict(change: dict, min_effect: float) -> str:
    """:data:`WORSE`, :data:`BETTER` or :data:`SAME` for a :func:`paired_change` of a
    quantity where larger is worse.

    Worse: the interval lies above zero and the change is at least ``min_effect`` (the
    metric's unit); better: below zero and at most ``-min_effect``; otherwise the same
    (no change the frames can tell from noise, or one too small to matter).
    """
    if min_effect < 0 or not math.isfinite(min_effect):
        raise ConfigError("min_effect", min_effect, "must be a finite number >= 0")
    if change.get("change") is None:
        return SAME
    if change["low"] > 0 and change["change"] >= min_effect:
        return WORSE
    if change["high"] < 0 and change["change"] <= -min_effect:
        return BETTER
    return SAME
