"""The harness: run any estimator on a dataset and score it against ground truth.

Stages, each rerunnable on its own (BOP style):

1. :func:`track`    calibrate on a calibration dataset, reset with simulated
                    operator clicks, one ``estimate`` call per frame (timed);
                    :func:`write_estimates` -> ``estimates.csv``.
2. :func:`score`    estimates + ground truth -> ``errors.json`` (per frame)
                    and ``scores.json`` (summaries) via :mod:`simbench.metrics`.

The estimator sees only what a real set-up gives it (see
:mod:`estimators.protocol`): frames, camera, model, the calibration run's stage
log, and clicks simulated from the ground truth plus click noise. Ground truth
is read here, for the clicks and for scoring, never handed over.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimators.protocol import CalibrationRun, Clicks, Estimate, InitialGuess, load_estimator
from scenes.camera import project
from scenes.errors import ConfigError

from . import metrics
from .dataset import Dataset

__all__ = ["simulate_clicks", "calibration_run", "TrackResult", "track", "run_estimator", "write_estimates",
           "read_estimates", "ground_truth_fields", "score", "score_with_errors", "DEFAULT_CLICK_FEATURES",
           "invalid_summary", "NO_FINITE_PIXEL", "estimator_range"]

#: Features an operator clicks by default: tooth-tip corners of both faces.
#: Corners of one face alone are coplanar: under parallel projection the
#: registration then cannot tell a tilt from its mirror image, and the model
#: origin (mid-height) projects several pixels off for a 2 deg tilt.
DEFAULT_CLICK_FEATURES = "*_tip_*"


def simulate_clicks(ds: Dataset, frame: int = 0, pattern: str = DEFAULT_CLICK_FEATURES,
                    sigma_px: float = 1.0, seed: int = 0, max_points: int | None = 8) -> Clicks:
    """The operator's manual clicks on ``frame``: true positions plus noise.

    ``pattern`` selects features (``*`` separated parts all in the name);
    only features visible in that frame are clicked, at most ``max_points``
    of them, spread over the list.
    """
    model = ds.model
    names = model.select(pattern)
    if not names:
        raise ConfigError("clicks.pattern", pattern, "selects no model feature")
    gt = ds.frame_truth(frame)
    idx = model.feature_index(names)
    idx = idx[gt.feature_visible[idx]]
    if len(idx) < 4:
        raise ConfigError("clicks.pattern", pattern, f"only {len(idx)} selected features are visible in "
                          f"frame {frame}; registration needs at least 4")
    if max_points is not None and len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).round().astype(int)]
    rng = np.random.default_rng([int(seed), int(frame), 7])
    uv = gt.feature_uv[idx] + rng.normal(0.0, sigma_px, size=(len(idx), 2))
    return Clicks(names=[model.feature_names[i] for i in idx], uv=uv)


def calibration_run(ds: Dataset, clicks: Clicks | None = None) -> CalibrationRun:
    """What an experimenter has of a calibration dataset (no ground truth)."""
    frames = np.stack([ds.frame(i) for i in range(len(ds))])
    return CalibrationRun(frames=frames, stage_z=np.asarray(ds.stage_log.stage_z, float),
                          microscope=ds.microscope, model=ds.model, clicks=clicks)


@dataclass
class TrackResult:
    """Per-frame estimates of a sequence, as arrays (NaN where not estimated)."""

    stage_z: np.ndarray          # (N,)
    uv: np.ndarray               # (N, 2)
    R: np.ndarray                # (N, 3, 3)
    t: np.ndarray                # (N, 3)
    feature_depth: np.ndarray    # (N, F)
    valid: np.ndarray            # (N,) bool
    reason: list                 # (N,) str
    seconds: np.ndarray          # (N,)
    feature_names: list
    calibration: dict
    extra: list | None = None    # (N,) per-frame diagnostics dicts (not written to CSV)

    @classmethod
    def from_estimates(cls, ests: list[Estimate], feature_names: list, calibration: dict | None = None):
        F = len(feature_names)
        fd = np.full((len(ests), F), np.nan)
        for i, e in enumerate(ests):
            d = np.asarray(e.feature_depth, float)
            if d.size == F:
                fd[i] = d
            elif d.size not in (0,):
                raise ConfigError(f"estimate[{i}].feature_depth", d.shape,
                                  f"must hold one depth per model feature ({F}) or be empty")
        return cls(stage_z=np.array([float(e.stage_z) for e in ests]),
                   uv=np.array([np.asarray(e.uv, float).reshape(2) for e in ests]),
                   R=np.array([np.asarray(e.R, float).reshape(3, 3) for e in ests]),
                   t=np.array([np.asarray(e.t, float).reshape(3) for e in ests]),
                   feature_depth=fd, valid=np.array([bool(e.valid) for e in ests]),
                   reason=[str(e.reason) for e in ests], seconds=np.array([e.seconds for e in ests]),
                   feature_names=list(feature_names), calibration=calibration or {},
                   extra=[dict(e.extra) for e in ests])


def track(estimator, dataset: Dataset, calibration: Dataset | None = None, *,
          estimator_options: dict | None = None, click_sigma_px: float = 1.0, seed: int = 0,
          progress: bool = False) -> TrackResult:
    """Calibrate (if a calibration dataset is given), reset, estimate every frame.

    ``estimator`` is an object implementing the protocol or an import path
    ``"package.module:Class"``.
    """
    if isinstance(estimator, str):
        estimator = load_estimator(estimator, **(estimator_options or {}))
    cal_info = {}
    if calibration is not None:
        cal_clicks = simulate_clicks(calibration, 0, sigma_px=click_sigma_px, seed=seed + 1)
        cal_info = estimator.calibrate(calibration_run(calibration, cal_clicks)) or {}
    clicks = simulate_clicks(dataset, 0, sigma_px=click_sigma_px, seed=seed)
    guess = InitialGuess(microscope=dataset.microscope, model=dataset.model, clicks=clicks,
                         stage_z=float(dataset.stage_log.stage_z[0]))
    frames = (dataset.frame(i) for i in range(len(dataset)))
    return run_estimator(estimator, guess, frames, dataset.model.feature_names, cal_info,
                         progress=progress, total=len(dataset))


def run_estimator(estimator, guess: InitialGuess, frames, feature_names, calibration: dict | None = None,
                  *, progress: bool = False, total: int | None = None) -> TrackResult:
    """Reset ``estimator`` with ``guess`` and estimate every frame of ``frames`` (an
    iterable of (H, W) arrays), each timed; the loop of :func:`track` for any frames.

    A frame without a single finite pixel (a dropped camera frame read as NaN)
    is not handed to the estimator: it stays in the result as an invalid
    estimate with the reason :data:`NO_FINITE_PIXEL`, so that frame numbers
    keep their meaning. Ctrl-C raises :class:`simbench.interrupt.Stopped`
    saying how far it got.
    """
    estimator.reset(guess)
    ests = []
    from tqdm import tqdm
    if total is None and hasattr(frames, "__len__"):
        total = len(frames)
    try:
        for frame in tqdm(frames, desc="track", unit="frame", disable=not progress, total=total):
            t0 = time.perf_counter()
            a = np.asarray(frame)
            if a.dtype.kind == "f" and not np.isfinite(a).any():
                e = Estimate(valid=False, reason=NO_FINITE_PIXEL)
            else:
                e = estimator.estimate(frame)
            e.seconds = time.perf_counter() - t0
            ests.append(e)
    except KeyboardInterrupt:
        from .interrupt import Stopped
        raise Stopped(f"stopped after {len(ests)} of {total if total is not None else '?'} "
                      "frames; nothing written: rerun the same command") from None
    return TrackResult.from_estimates(ests, feature_names, calibration or {})


#: the reason of a frame the harness did not hand to the estimator
NO_FINITE_PIXEL = "frame has no finite pixel (not estimated)"


def invalid_summary(result: "TrackResult") -> str:
    """One line: how many frames are invalid and why (the reasons counted), or ''."""
    from collections import Counter
    bad = Counter(r or "no reason given" for r, ok in zip(result.reason, result.valid) if not ok)
    if not bad:
        return ""
    n = sum(bad.values())
    why = "; ".join(f"{k} ({v})" for k, v in bad.most_common(4))
    more = f"; {len(bad) - 4} other reasons" if len(bad) > 4 else ""
    return f"{n} invalid: {why}{more}"


_POSE_COLS = ["stage_z", "u", "v"] + [f"R{i}{j}" for i in range(3) for j in range(3)] + ["tx", "ty", "tz"]


def write_estimates(result: TrackResult, path: str | Path) -> Path:
    """``estimates.csv``: one row per frame; feature depths as ``fd:<name>`` columns."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "valid", "reason", "seconds"] + _POSE_COLS
                   + [f"fd:{n}" for n in result.feature_names])
        for i in range(len(result.valid)):
            row = [i, int(result.valid[i]), result.reason[i], f"{result.seconds[i]:.6g}",
                   result.stage_z[i], *result.uv[i], *result.R[i].ravel(), *result.t[i],
                   *result.feature_depth[i]]
            w.writerow([f"{x:.9g}" if isinstance(x, float) else x for x in row])
    tmp.replace(path)
    return path


def read_estimates(path: str | Path, n_frames: int | None = None) -> TrackResult:
    """Read ``estimates.csv`` back, one row per frame ``0 .. N-1``.

    ``n_frames`` (e.g. the dataset's length) is the number of frames the file
    must hold. A row with another number of fields than the header (a
    half-written last row), a field that is not a number, and duplicated or
    missing frames are errors naming the file, the line and the frames.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"estimates {path}: no such file")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ConfigError(str(path), "empty", "not an estimates.csv (no header)")
    head, body = rows[0], rows[1:]
    col = {h: k for k, h in enumerate(head)}
    for c in ["frame", "valid", "reason", "seconds"] + _POSE_COLS:
        if c not in col:
            raise ConfigError(f"{path}", c, "column missing: not an estimates.csv")
    fnames = [h[3:] for h in head if h.startswith("fd:")]
    numeric = ["seconds"] + _POSE_COLS + ["fd:" + n for n in fnames]
    frames, values = [], []
    for line, r in enumerate(body, start=2):
        if len(r) != len(head):
            raise ConfigError(f"{path} line {line}", ",".join(r)[:60],
                              f"{len(r)} fields, the header has {len(head)}: a half-written row? "
                              "rerun the track that wrote it")
        try:
            frames.append(int(r[col["frame"]]))
            values.append([float(r[col[c]]) for c in numeric])
        except ValueError as exc:
            raise ConfigError(f"{path} line {line}", ",".join(r)[:60], f"not a number: {exc}") from None
    frames = np.asarray(frames, int)
    uniq, counts = np.unique(frames, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1]
        lines = [int(i) + 2 for i in np.flatnonzero(np.isin(frames, dup))]
        raise ConfigError(f"{path}", f"frames {_spans(dup)}",
                          f"appear more than once (lines {_spans(lines)})")
    n = int(n_frames) if n_frames is not None else (int(frames.max()) + 1 if len(frames) else 0)
    extra = uniq[(uniq < 0) | (uniq >= n)]
    if len(extra):
        raise ConfigError(f"{path}", f"frames {_spans(extra)}", f"outside 0..{n - 1} (the dataset "
                          f"has {n} frames)")
    missing = np.setdiff1d(np.arange(n), uniq)
    if len(missing):
        raise ConfigError(f"{path}", f"frames {_spans(missing)}", f"missing (of 0..{n - 1})")
    order = np.argsort(frames)
    A = np.asarray(values, float).reshape(len(body), len(numeric))[order]
    body = [body[i] for i in order]
    P = len(_POSE_COLS)
    return TrackResult(stage_z=A[:, 1], uv=A[:, 2:4], R=A[:, 4:13].reshape(-1, 3, 3), t=A[:, 13:16],
                       feature_depth=A[:, 1 + P:], valid=np.array([r[col["valid"]] == "1" for r in body]),
                       reason=[r[col["reason"]] for r in body], seconds=A[:, 0],
                       feature_names=fnames, calibration={})


def _spans(ints, limit: int = 8) -> str:
    """``0-3, 7, 9-10`` for a sorted list of integers (at most ``limit`` spans)."""
    ints = sorted(int(i) for i in ints)
    spans, start = [], None
    for k, i in enumerate(ints):
        if start is None:
            start = i
        if k + 1 == len(ints) or ints[k + 1] != i + 1:
            spans.append(f"{start}" if start == i else f"{start}-{i}")
            start = None
    return ", ".join(spans[:limit]) + (f", ... ({len(spans) - limit} more)" if len(spans) > limit else "")


def ground_truth_fields(ds: Dataset) -> dict:
    """Ground truth in the fields :func:`simbench.metrics.score_trajectory` reads."""
    if not ds.has_ground_truth:
        raise ConfigError("dataset", str(ds.root), "has no ground truth to score against")
    gt = ds.ground_truth
    uv = np.stack([project(np.zeros((1, 3)), gt.R[i], gt.t[i], ds.microscope)[0] for i in range(len(gt.R))])
    return {"z": gt.stage_z, "uv": uv, "R": gt.R, "t": gt.t, "feature_z": gt.feature_depth}


def _estimated_fields(r: TrackResult) -> dict:
    """The fields an estimator filled (finite somewhere), invalid frames as NaN."""
    out = {}
    bad = ~r.valid
    for key, arr in (("z", r.stage_z), ("uv", r.uv), ("R", r.R), ("t", r.t), ("feature_z", r.feature_depth)):
        a = np.array(arr, dtype=float, copy=True)
        if a.size == 0 or not np.isfinite(a).any():
            continue
        a[bad] = np.nan
        out[key] = a
    # standard errors the estimator recorded (extra["stage_z_se"], extra["uv_se"])
    for key, name, width in (("z_se", "stage_z_se", None), ("uv_se", "uv_se", 2)):
        vals = [(e or {}).get(name) for e in (r.extra or [])]
        if not any(v is not None for v in vals):
            continue
        blank = np.nan if width is None else [np.nan] * width
        a = np.array([blank if v is None else v for v in vals], dtype=float)
        a[bad] = np.nan
        out[key] = a
    return out


def relative_to_first(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature depth change since each feature's first fresh estimate.

    The paper scores local depth as the change relative to the initial
    position (Fig. 7): an estimator whose sharpness peak is not exactly at
    geometric focus (a phase object has least contrast in focus) is offset,
    not wrong. (N, F) arrays; entries before the reference frame are NaN.
    """
    est = np.array(est, float, copy=True)
    gt = np.array(gt, float, copy=True)
    N, F = est.shape
    for j in range(F):
        ok = np.flatnonzero(np.isfinite(est[:, j]))
        if not len(ok):
            continue
        i0 = ok[0]
        e0, g0 = est[i0, j], gt[i0, j]
        est[:, j] -= e0
        gt[:, j] -= g0
        est[:i0, j] = np.nan
    return est, gt


def estimator_range(estimator, result: TrackResult):
    """Where the estimator says its per-feature depths are in its calibrated range.

    An estimator may offer ``in_range(depth) -> (..., F) bool``
    (:class:`estimators.protocol.FeatureRange`); it is asked about its *own*
    estimates (``result.feature_depth``), so that a scored subset is chosen
    by what the estimator knows, never by the truth. None where the
    estimator offers no range (every finite entry is scored).
    """
    from estimators.protocol import FeatureRange
    return np.asarray(estimator.in_range(result.feature_depth), bool) \
        if isinstance(estimator, FeatureRange) else None


def score(result: TrackResult, ds: Dataset, out_dir: str | Path | None = None, *,
          period_frames: float | None = None, feature_in_range=None,
          feature_depth_relative: bool = False) -> dict:
    """Score estimates against the dataset's ground truth; write the JSON files.

    ``feature_depth_relative`` scores per-feature depths as changes since each
    feature's first fresh estimate (:func:`relative_to_first`), the paper's
    Fig. 7 measure. Returns the scores dict (``scores.json``);
    ``errors.json`` holds the per-frame error series
    (:func:`score_with_errors` returns both).
    """
    return score_with_errors(result, ds, out_dir, period_frames=period_frames,
                             feature_in_range=feature_in_range,
                             feature_depth_relative=feature_depth_relative)[0]


def score_with_errors(result: TrackResult, ds: Dataset, out_dir: str | Path | None = None, *,
                      period_frames: float | None = None, feature_in_range=None,
                      feature_depth_relative: bool = False) -> tuple[dict, dict]:
    """:func:`score`'s scores and the per-frame error series (``errors.json``)."""
    gt = ground_truth_fields(ds)
    est = _estimated_fields(result)
    if feature_depth_relative and "feature_z" in est:
        est["feature_z"], gt["feature_z"] = relative_to_first(est["feature_z"], gt["feature_z"])
    if not est:
        raise ConfigError("estimates", "all NaN", "the estimator filled no field to score")
    if len(result.valid) != len(ds):
        raise ConfigError("estimates", f"{len(result.valid)} frames",
                          f"the dataset has {len(ds)} frames")
    full = metrics.score_trajectory(est, gt, ds.model, ds.microscope, period_frames=period_frames,
                                    feature_in_range=feature_in_range, per_frame=True)
    per_frame = full.pop("per_frame", None)
    secs = result.seconds[np.isfinite(result.seconds)]
    full["timing"] = {"ms_per_frame_mean": float(secs.mean() * 1e3) if secs.size else None,
                      "ms_per_frame_median": float(np.median(secs) * 1e3) if secs.size else None,
                      "frames_per_second": float(1.0 / secs.mean()) if secs.size and secs.mean() > 0 else None}
    full["valid_fraction"] = float(result.valid.mean()) if result.valid.size else None
    full["feature_depth_relative"] = bool(feature_depth_relative)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "errors.json").write_text(json.dumps(per_frame, indent=1, allow_nan=False))
        (out_dir / "scores.json").write_text(json.dumps(full, indent=1, allow_nan=False))
    return full, per_frame
