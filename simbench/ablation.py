"""Ablations: a grid over estimator settings and scenario (render) settings.

A spec is a TOML file::

    name = "local-focus-window"
    experiment = "local"                 # whose datasets and estimator
    metric = "feature_depth.overall.rmse"   # dotted path into scores.json
    [grid]
    "estimator.focus" = "all"            # "all" = every registered focus measure
    "estimator.window" = [9, 15, 21]
    # "scenario.render.spp" = [16, 64]   # render variants (cached per variant)
    # "scenario.camera.read_noise_e" = [2.0, 12.0]

For every scenario variant the experiment's calibration and sequence
datasets are rendered (or reused from the cache); the sequence is placed as
the experiment places it (its placement estimator, or its own estimator with
the experiment's options), so every estimator setting is scored on
the very same frames (where the default cannot calibrate on a variant's
frames, the preset's own placement is kept). Estimator settings then run in parallel processes,
each once per click seed of the experiment (the simulated clicks), and the
table gives the median over those runs with its min and max.
Output in ``<out>/<name>/``: ``ablation.csv``, ``ablation.md`` and a heat map
per pair of the first two axes.
"""
from __future__ import annotations

import csv
import itertools
import multiprocessing as mp
import tomllib
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError

__all__ = ["load_spec", "run_ablation"]

_KEYS = {"name", "experiment", "metric", "grid", "description"}


def load_spec(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError("ablation", str(p), "file not found")
    try:
        spec = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("ablation", str(p), f"invalid TOML: {exc}") from exc
    for k in spec:
        if k not in _KEYS:
            raise ConfigError(k, spec[k], f"unknown key; allowed: {', '.join(sorted(_KEYS))}")
    from .experiments import EXPERIMENTS
    for k in ("name", "experiment", "grid"):
        if k not in spec:
            raise ConfigError(k, None, "is required")
    if spec["experiment"] not in EXPERIMENTS:
        raise ConfigError("experiment", spec["experiment"], f"unknown; known: {', '.join(sorted(EXPERIMENTS))}")
    grid = spec["grid"]
    if not isinstance(grid, dict) or not grid:
        raise ConfigError("grid", grid, "must be a non-empty table of axes")
    from estimators.focus import codes
    axes = {}
    for axis, vals in grid.items():
        if not (axis.startswith("estimator.") or axis.startswith("scenario.")):
            raise ConfigError(f"grid.{axis}", vals, "an axis is 'estimator.<option>' or 'scenario.<table>.<key>'")
        if vals == "all" and axis == "estimator.focus":
            vals = codes()
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"grid.{axis}", vals, "must be a non-empty list (or \"all\" for estimator.focus)")
        axes[axis] = vals
    spec["axes"] = axes
    spec.setdefault("metric", "depth.rmse")
    sections = {"depth", "xy", "rotation", "translation", "pose", "feature_depth", "timing"}
    m = spec["metric"]
    if not isinstance(m, str) or m.split(".")[0] not in sections or m.count(".") < 1:
        raise ConfigError("metric", m, f"unknown metric; a dotted path into scores.json starting with one "
                          f"of {', '.join(sorted(sections))}, e.g. depth.rmse or feature_depth.overall.rmse")
    return spec


def _dig(d, path):
    for part in path.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


_CTX: dict = {}


def _init(cal_root, seq_root, ex):
    from .dataset import Dataset
    from .interrupt import ignore_sigint
    ignore_sigint()
    _CTX.update(cal=Dataset(cal_root), seq=Dataset(seq_root), ex=ex)


def _run_one(args):
    """One setting over the click seeds: (opts, per-seed metric or None, per-seed ms, error)."""
    opts, metric, seeds = args
    from . import harness
    from estimators.protocol import load_estimator
    ex, cal, seq = _CTX["ex"], _CTX["cal"], _CTX["seq"]
    values, ms = [], []
    try:
        for seed in seeds:
            est = load_estimator(ex.estimator, **{**ex.estimator_options, **opts})
            r = harness.track(est, seq, calibration=cal, seed=seed)
            in_range = harness.estimator_range(est, r)
            s = harness.score(r, seq, feature_in_range=in_range,
                              feature_depth_relative=ex.relative_feature_depth)
            v = _dig(s, metric)
            values.append(None if v is None else float(v))
            ms.append((s.get("timing") or {}).get("ms_per_frame_mean"))
        return opts, values, ms, ""
    except Exception as exc:  # a setting that cannot calibrate is a result, not a crash
        return opts, None, None, f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"


def _spread(values) -> tuple:
    """(median, min, max) of the finite values, or Nones where a seed gave none."""
    if not values or any(v is None or not np.isfinite(v) for v in values):
        return None, None, None
    return float(np.median(values)), float(min(values)), float(max(values))


def run_ablation(spec_path, out="results/ablations", cache="cache", workers: int = 2,
                 progress: bool = True, click_seeds: int | None = None) -> Path:
    """Run an ablation spec; returns the path of its Markdown table.

    Every setting runs on the experiment's frames at render seed 0, once per
    click seed (``click_seeds``, default the experiment's): the table gives the
    metric's median over those runs and its range, so that a difference
    between two settings can be read against the spread of one.
    """
    from .experiments import EXPERIMENTS, experiment_datasets, with_dotted
    from tqdm import tqdm
    spec = load_spec(spec_path)
    ex = EXPERIMENTS[spec["experiment"]]
    axes = spec["axes"]
    est_axes = [a for a in axes if a.startswith("estimator.")]
    sc_axes = [a for a in axes if a.startswith("scenario.")]
    n_seeds = ex.click_seeds if click_seeds is None else int(click_seeds)
    if n_seeds < 1:
        raise ConfigError("click_seeds", n_seeds, "must be >= 1")
    seeds = list(range(n_seeds))
    outdir = Path(out) / spec["name"]
    outdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for sc_vals in itertools.product(*[axes[a] for a in sc_axes]):
        cal_spec, seq_spec = dict(ex.calibration), dict(ex.sequence)
        for a, v in zip(sc_axes, sc_vals):
            cal_spec = with_dotted(cal_spec, a[len("scenario."):], v, field="grid")
            seq_spec = with_dotted(seq_spec, a[len("scenario."):], v, field="grid")
        _, cal_ds, _, seq_ds = experiment_datasets(ex, Path(cache), None, progress,
                                                   cal_spec=cal_spec, seq_spec=seq_spec)
        jobs = [({a[len("estimator."):]: v for a, v in zip(est_axes, ev)}, spec["metric"], seeds)
                for ev in itertools.product(*[axes[a] for a in est_axes])]
        ctx = mp.get_context("spawn")
        try:
            with ctx.Pool(max(1, workers), initializer=_init,
                          initargs=(str(cal_ds.root), str(seq_ds.root), ex)) as pool:
                for opts, v, ms, err in tqdm(pool.imap(_run_one, jobs), total=len(jobs),
                                             desc=spec["name"], disable=not progress):
                    row = {a: opts[a[len("estimator."):]] for a in est_axes}
                    row.update({a: v2 for a, v2 in zip(sc_axes, sc_vals)})
                    med, lo, hi = _spread(v)
                    ms_ok = [m for m in (ms or []) if m is not None]
                    row.update({spec["metric"]: med, "min": lo, "max": hi, "runs": len(v or []),
                                "ms_per_frame": float(np.median(ms_ok)) if ms_ok else None,
                                "error": err})
                    rows.append(row)
        except KeyboardInterrupt:
            from .interrupt import Stopped
            raise Stopped(f"stopped after {len(rows)} settings of {spec['name']}; nothing written "
                          f"to {outdir} (its renders are cached: rerun the same command)") from None
    cols = est_axes + sc_axes + [spec["metric"], "min", "max", "runs", "ms_per_frame", "error"]
    with open(outdir / "ablation.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    md = [f"# Ablation `{spec['name']}`", "", spec.get("description", ""), "",
          f"Experiment `{spec['experiment']}` (estimator `{ex.estimator}`), metric `{spec['metric']}` "
          f"(lower is better; empty where the setting failed, reason in the CSV): the median over "
          f"{n_seeds} runs, one per click seed (simulated clicks) on the frames of render seed 0, "
          "with their min and max. ms_per_frame: "
          f"inside one of {max(1, workers)} worker processes sharing the machine's cores, so "
          "compare it within a table only; the benchmarks time the estimators alone.", "",
          "| " + " | ".join(c.split(".", 1)[-1] for c in cols[:-1]) + " |",
          "|" + "---|" * (len(cols) - 1)]
    for r in sorted(rows, key=lambda r: (np.inf if r[spec["metric"]] is None else r[spec["metric"]])):
        md.append("| " + " | ".join("" if r[c] is None else (f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]))
                                    for c in cols[:-1]) + " |")
    path = outdir / "ablation.md"
    all_axes = est_axes + sc_axes
    if len(all_axes) >= 2:
        # rows: every combination of all axes but the last; columns: the last axis
        from .plots import heatmap_figure
        row_axes, ca = all_axes[:-1], all_axes[-1]
        rv = list(itertools.product(*[axes[a] for a in row_axes]))
        cv = axes[ca]
        V = np.full((len(rv), len(cv)), np.nan)
        for r in rows:
            if r[spec["metric"]] is not None:
                V[rv.index(tuple(r[a] for a in row_axes)), cv.index(r[ca])] = r[spec["metric"]]
        labels = [" / ".join(str(x) for x in key) for key in rv]
        fig = heatmap_figure(outdir / "ablation_heatmap.png", V, labels, cv,
                             spec["name"], spec["metric"].split(".")[-1])
        md[4:4] = [f"![heat map]({fig.name})", "",
                   f"Heat map rows: {' / '.join(a.split('.', 1)[-1] for a in row_axes)}; "
                   f"columns: {ca.split('.', 1)[-1]}.", ""]
    path.write_text("\n".join(md) + "\n")
    return path
