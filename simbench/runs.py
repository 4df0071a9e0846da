"""An experiment's headline figures over several runs: seeds of the clicks and of the renders.

One run decides nothing: the simulated operator's clicks, the Monte Carlo
and camera noise of the frames, and the last bits of a render on another CPU
all move an estimator's score, and a tracker can turn a tiny change into
another branch. An experiment therefore runs its estimator over
``render_seeds`` x ``click_seeds`` runs and reports, per headline metric,
the median and the spread (min, max) over the runs; a floor counts as met
only where every run meets it. Frames where a run's error leaves the floor
far behind are listed as that run's divergences.

Pure functions on score dicts (``scores.json``) and per-frame error series
(``errors.json``): :func:`headline` picks a run's figures, :func:`summarise`
the spread, :func:`floors_met` the verdicts, :func:`divergences` the frames.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["HEADLINES", "ERROR_SERIES", "frame_errors", "RunId", "headline", "summarise", "floors_met", "divergences",
           "DIVERGENCE_FACTOR", "MAX_INVALID_FRACTION"]

#: headline metric -> (path in scores.json, label, unit); the floors use these keys
HEADLINES = {
    "depth_rmse_um": (("depth", "rmse"), "stage z RMSE", "um"),
    "feature_depth_rmse_um": (("feature_depth", "overall", "rmse"),
                              "per-feature depth RMSE in the estimator's range", "um"),
    "feature_depth_rmse_all_um": (("feature_depth", "overall_all_finite", "rmse"),
                                  "per-feature depth RMSE over every estimate", "um"),
    "rotation_deg": (("rotation", "geodesic_sym_deg", "mean"), "mean rotation error", "deg"),
    "xy_px": (("xy", "px", "rmse"), "2-D position RMSE", "px"),
    "ms_per_frame": (("timing", "ms_per_frame_mean"), "time per frame", "ms"),
    # the scores above are over the frames the estimator left valid
    "invalid_fraction": (("depth", "invalid_fraction"), "share of frames the estimator flagged "
                         "invalid (the scores are over the others)", "of 1"),
    # where the estimator records standard errors: how often its 95 % intervals hold the truth
    "depth_interval_coverage": (("depth", "interval", "coverage"),
                                "stage z: share of its 95 % intervals holding the truth", "of 1"),
    "xy_interval_coverage": (("xy", "interval", "coverage"),
                             "2-D position: share of its 95 % intervals holding the truth", "of 1"),
}

#: a frame has diverged where its error exceeds the floor this many times
DIVERGENCE_FACTOR = 2.0

#: a run meets no floor where the estimator flagged more than this share of its frames
#: invalid: its scores are over the valid frames only, and a floor met on a few says little
MAX_INVALID_FRACTION = 0.1

#: per-frame error series of errors.json behind each floor (absolute values taken; the
#: per-feature depths, (N, F), as the root mean square over a frame's features)
ERROR_SERIES = {"depth_rmse_um": "depth_error_um", "xy_px": "xy_error_px",
                "rotation_deg": "rotation_error_sym_deg",
                "feature_depth_rmse_um": "feature_depth_error_um"}


def frame_errors(errors: dict, key: str):
    """(N,) absolute per-frame error behind headline ``key`` (NaN where none), or None."""
    name = ERROR_SERIES.get(key)
    if name is None or name not in errors:
        return None
    e = np.asarray([[np.nan if v is None else v for v in np.atleast_1d(row)]
                    for row in errors[name]], float)
    if e.ndim == 2 and e.shape[1] > 1:
        with np.errstate(invalid="ignore"):
            n = np.isfinite(e).sum(axis=1)
            ms = np.nansum(e ** 2, axis=1) / np.maximum(n, 1)
        return np.where(n > 0, np.sqrt(ms), np.nan)
    return np.abs(e.reshape(len(e)))


class RunId(tuple):
    """(render seed index, click seed), printed ``r0-c3``."""

    def __new__(cls, render: int, clicks: int):
        return super().__new__(cls, (int(render), int(clicks)))

    def __str__(self) -> str:
        return f"r{self[0]}-c{self[1]}"


def _dig(d, path):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return None if d is None or (isinstance(d, float) and not math.isfinite(d)) else float(d)


def headline(scores: dict) -> dict:
    """The headline metrics of one run's scores (None where not scored)."""
    return {key: _dig(scores, path) for key, (path, _, _) in HEADLINES.items()}


def summarise(rows: list[dict]) -> dict:
    """Per metric over the runs: median, min, max, n (runs that scored it) and values."""
    out = {}
    for key in HEADLINES:
        vals = [r[key] for r in rows if r.get(key) is not None]
        if vals:
            out[key] = {"median": float(np.median(vals)), "min": float(np.min(vals)),
                        "max": float(np.max(vals)), "n": len(vals), "values": vals}
    return out


def floors_met(rows: list[dict], floors: dict) -> dict:
    """Per floor: how many runs meet it, of how many, and whether all do (``met``). A run
    that flagged more than :data:`MAX_INVALID_FRACTION` of its frames meets none."""
    out = {}
    for key, floor in floors.items():
        vals = [r.get(key) for r in rows]
        ok = [v is not None and v < floor and (r.get("invalid_fraction") or 0.0) <= MAX_INVALID_FRACTION
              for v, r in zip(vals, rows)]
        out[key] = {"floor": float(floor), "runs_met": int(sum(ok)), "runs": len(vals),
                    "met": bool(vals) and all(ok)}
    return out


def _spans(idx) -> list[tuple[int, int]]:
    spans = []
    for i in idx:
        if spans and i == spans[-1][1] + 1:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    return [(a, b) for a, b in spans]


def divergences(errors: dict, floors: dict, factor: float = DIVERGENCE_FACTOR) -> dict:
    """Frames where a run's per-frame error exceeds ``factor`` times a floor.

    Parameters
    ----------
    errors : dict
        The run's per-frame error series (``errors.json``).
    floors : dict
        The experiment's floors (keys of :data:`HEADLINES`).

    Returns
    -------
    dict
        Per floor with a per-frame series: ``spans`` ([first, last] frames),
        ``worst`` (the largest error) and ``frames`` (how many).
    """
    out = {}
    for key, floor in floors.items():
        e = frame_errors(errors, key)
        if e is None:
            continue
        bad = np.flatnonzero(np.isfinite(e) & (e > factor * floor))
        if len(bad):
            out[key] = {"spans": [list(s) for s in _spans(bad.tolist())],
                        "worst": float(np.nanmax(e[bad])), "frames": int(len(bad))}
    return out
