"""Run an estimator on a suite's scenes and keep what a comparison needs.

:func:`record` renders (or reuses from the cache) each scene's calibration and
sequence, runs the estimator once per click seed (a fresh estimator each run,
calibrated on the scan with that seed's clicks, then one ``estimate`` per
frame) and keeps, per scene, every run's per-frame errors of the metrics in
:data:`simbench.regression.suite.METRICS`, its invalid flags and its headline
scores. :func:`write_baseline` stores that as a small JSON file meant to be
committed; :func:`read_baseline` reads it back and refuses one from another
suite; :func:`check_frames` refuses one recorded on other frames (another
renderer, another Mitsuba) before anything runs.
"""
from __future__ import annotations

import datetime
import json
import math
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError

from .suite import METRICS, Suite

__all__ = ["FORMAT", "estimator_label", "scene_scenarios", "frame_versions", "check_frames", "record",
           "write_baseline", "read_baseline"]

#: the format tag of a baseline file
FORMAT = "simbench-baseline/1"


def estimator_label(estimator) -> str:
    """``package.module:Class`` of an estimator given as an import path or a class/factory."""
    if isinstance(estimator, str):
        return estimator
    return f"{getattr(estimator, '__module__', '?')}:{getattr(estimator, '__qualname__', repr(estimator))}"


def scene_scenarios(scene):
    """(calibration, sequence) scenarios of a suite scene."""
    from ..experiments import scenario_from_spec
    return scenario_from_spec(scene.calibration), scenario_from_spec(scene.sequence)


def frame_versions(suite: Suite) -> dict:
    """Per scene, the dataset names (scenario and renderer key) its frames have on this
    machine, found without rendering anything."""
    from ..experiments import dataset_name
    out = {}
    for s in suite.scenes:
        cal, seq = scene_scenarios(s)
        out[s.name] = {"calibration": dataset_name(cal), "sequence": dataset_name(seq)}
    return out


def check_frames(baseline: dict, suite: Suite) -> None:
    """Refuse (one line) a baseline whose frames are not the ones this suite renders here."""
    now = frame_versions(suite)
    for name, want in now.items():
        rec = (baseline.get("scenes") or {}).get(name)
        if rec is None:
            raise ConfigError("baseline", baseline.get("path", "?"), f"has no scene {name!r} of suite "
                              f"{suite.name!r}: record a new baseline")
        for part in ("calibration", "sequence"):
            if rec.get(f"{part}_dataset") != want[part]:
                raise ConfigError(
                    "baseline", baseline.get("path", "?"),
                    f"scene {name!r} was recorded on {part} frames {rec.get(f'{part}_dataset')}, this "
                    f"machine renders {want[part]} (another scenario, frame-shaping code or Mitsuba "
                    "version): record a new baseline with simbench baseline")


def _factory(estimator, options: dict, scene):
    from estimators.protocol import load_estimator
    label = estimator_label(estimator)
    opts = {**scene.options_for(label), **(options or {})}
    if isinstance(estimator, str):
        return (lambda: load_estimator(estimator, **opts)), opts
    if not callable(estimator):
        raise ConfigError("estimator", estimator, "must be an import path 'package.module:Class' or a "
                          "class or factory that makes a fresh estimator")
    return (lambda: estimator(**opts)), opts


def _run_scene(make, scene, cal_ds, seq_sc, seq_ds, click_seeds: int, progress: bool) -> dict:
    from estimators.protocol import NotCalibrated
    from .. import harness
    from ..experiments import scored_run
    from ..runs import frame_errors, headline
    cal_run = harness.calibration_run(cal_ds)
    series = {k: [] for k in METRICS}
    rows = []
    for c in range(click_seeds):
        try:
            result, scores, errors = scored_run(
                make(), cal_run, cal_ds, seq_sc, seq_ds, c,
                relative_feature_depth=scene.relative_feature_depth, progress=progress)
        except (ConfigError, NotCalibrated) as exc:
            return {"failed": f"click seed {c}: {' '.join(str(exc).split())}"}
        rows.append(headline(scores))
        for k in METRICS:
            e = (~result.valid).astype(float) if k == "invalid_fraction" else frame_errors(errors, k)
            series[k].append(None if e is None else e)
    out = {}
    for k, runs in series.items():
        if any(r is None for r in runs):
            continue
        a = np.asarray(runs, float)
        if np.isfinite(a).any():
            out[k] = a
    return {"failed": None, "errors": out, "headlines": rows}


def record(estimator, suite: Suite, *, options: dict | None = None, cache: str | Path = "cache",
           workers: int | None = None, progress: bool = False, expect: dict | None = None) -> dict:
    """Run ``estimator`` on every scene of ``suite``; the per-frame record of the runs.

    Parameters
    ----------
    estimator : str or callable
        ``"package.module:Class"``, or a class or factory making a fresh estimator
        from keyword options.
    suite : Suite
        The scenes (:func:`simbench.regression.suite.load_suite`).
    options : dict, optional
        Estimator options, on top of those a scene gives this estimator.
    cache : path
        The dataset cache: frames render once and are reused.
    workers : int, optional
        Render processes (default: the scenarios').
    progress : bool
        Progress bars.
    expect : dict, optional
        A baseline: its frames are checked first (:func:`check_frames`), before any
        render or run.

    Returns
    -------
    dict
        The baseline's body: ``suite``, ``suite_runs_sha256``, ``estimator``,
        ``options``, ``scenes`` (per scene: the dataset names, ``n_frames``,
        ``failed`` (None or why the estimator could not run it), ``errors`` (metric ->
        (runs, frames) array) and ``headlines`` (per run)).
    """
    from .. import __version__
    from ..experiments import cached_dataset
    if expect is not None:
        check_frames(expect, suite)
    out = {"format": FORMAT, "suite": suite.name, "suite_runs_sha256": suite.runs_sha256,
           "estimator": estimator_label(estimator), "options": dict(options or {}),
           "simbench": __version__, "scenes": {}}
    for scene in suite.scenes:
        cal_sc, seq_sc = scene_scenarios(scene)
        cal_ds = cached_dataset(cal_sc, Path(cache), workers, progress)
        seq_ds = cached_dataset(seq_sc, Path(cache), workers, progress)
        make, opts = _factory(estimator, options, scene)
        rec = _run_scene(make, scene, cal_ds, seq_sc, seq_ds, suite.click_seeds, progress)
        out["scenes"][scene.name] = {"calibration_dataset": cal_ds.root.name,
                                     "sequence_dataset": seq_ds.root.name, "n_frames": len(seq_ds),
                                     "estimator_options": opts, **rec}
    return out


def _plain(x):
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float):
        return float(f"{x:.9g}") if math.isfinite(x) else None
    return x


def write_baseline(record_: dict, path: str | Path) -> Path:
    """Write a :func:`record` as a baseline file (JSON; NaN as null, 9 significant digits)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {**record_, "recorded": datetime.date.today().isoformat()}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_plain(body), indent=1, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def _arrays(scenes: dict) -> dict:
    for rec in scenes.values():
        rec["errors"] = {k: np.array([[np.nan if v is None else v for v in run] for run in runs], float)
                         for k, runs in (rec.get("errors") or {}).items()}
    return scenes


def read_baseline(path: str | Path, suite: Suite | None = None) -> dict:
    """A baseline file, its errors as arrays; refused (one line) if it is not one, or is
    of another suite than ``suite`` (another name, or other scenes or click seeds)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"baseline {path}: no such file")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError("baseline", str(path), f"not JSON: {exc}") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ConfigError("baseline", str(path), f"not a baseline file (format {FORMAT!r} expected)")
    d["path"] = str(path)
    if suite is not None:
        if d.get("suite") != suite.name:
            raise ConfigError("baseline", str(path), f"was recorded on suite {d.get('suite')!r}, not "
                              f"{suite.name!r}")
        if d.get("suite_runs_sha256") != suite.runs_sha256:
            raise ConfigError("baseline", str(path), f"was recorded on another version of suite "
                              f"{suite.name!r} (its scenes or click seeds changed): record a new baseline")
    d["scenes"] = _arrays(d.get("scenes") or {})
    return d
