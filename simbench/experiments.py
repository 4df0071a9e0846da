"""Named experiments: the paper's, end to end (render, calibrate, track, score, report).

Each experiment renders (or reuses from the cache) its calibration and
sequence datasets, runs an estimator through :mod:`simbench.harness`, scores
it, draws figures like the paper's and writes ``<out>/<name>/``:
``report.md``, ``scores.json``, ``errors.json``, ``estimates.csv``,
``calibration.json`` and the PNG figures.

Datasets are cached under ``<cache>/datasets/<scenario>-<sha12>/``, keyed by
the resolved scenario, so an experiment rerun or an ablation reuses them.

Experiments:

- ``global``: the global sharpness model (paper II-C, Figs. 1, 2, 5, 6) on
  the ``calibration`` scan and a triangular trajectory of 10 um range centred
  in the calibration's invertible (monotone) range around the split depth
  z_s, as an experimenter places the trajectory where the calibration holds.
- ``smoke``: the same at 320x240 and few frames, one render seed: the
  README's main job (``simbench main`` writes it to ``runs/smoke/``).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError
from scenes.scenario import Scenario, load_scenario, scenario_from_dict

# the paper calibrates the static gear where it lies, then tracks it: the local
# and orientation experiments calibrate on the gear tilted as in eq. (9), the
# pose of their sequence (a flat calibration's window sharpness peaks ~30 %
# lower than the tilted gear's: eq. 7 then clips a quarter of the estimates)
_TILTED_CALIBRATION = {"preset": "calibration",
                       "sample": {"orientation_deg": [-2.2081, 2.1893, -0.6422]}}

__all__ = ["EXPERIMENTS", "Experiment", "run_experiment", "cached_dataset", "list_experiments",
           "report_run", "experiment_datasets", "RENDER_SEED_STRIDE", "merge_tables", "with_dotted",
           "scenario_from_spec", "dataset_name", "scored_run"]


def cached_dataset(scenario: Scenario, cache: Path, workers: int | None = None, progress: bool = True):
    """The dataset of ``scenario`` from the cache, rendered (or resumed) if needed.

    The cache key is the resolved scenario and the renderer that makes its
    frames (:func:`simbench.provenance.dataset_key`): a change to the
    frame-shaping code or to Mitsuba's version renders anew. A scenario
    whose faults are the lamp's and the camera's alone is exposed from the
    kept radiance of its clean twin (:func:`simbench.render.radiance_source`,
    cached and rendered once), bit for bit the frames a render gives.
    """
    from .dataset import Dataset, DatasetError, field_differences
    from .provenance import process_renderer
    from .render import expose_dataset, radiance_source, render_dataset
    if scenario.render.engine == "wave":
        from .wave.dataset import cached_wave_dataset, scenario_settings
        return cached_wave_dataset(scenario, cache, scenario_settings(scenario), progress)
    renderer = process_renderer()
    root = Path(cache) / "datasets" / dataset_name(scenario)
    if (root / "manifest.json").is_file():
        try:
            ds = Dataset(root)
        except Exception:
            ds = None           # unreadable: the writer below resumes or refuses it
        if ds is not None and ds.manifest.get("renderer") != renderer:
            raise DatasetError(
                f"{root}: its frames were rendered by another renderer than its key says ("
                f"{', '.join(field_differences(ds.manifest.get('renderer'), renderer, 'renderer'))}"
                "): delete the folder to render it anew")
        if ds is not None and ds.is_complete and not ds.verify():
            return ds
    src = radiance_source(scenario)
    if src is not None:
        # the lamp's and the camera's faults alone: expose the clean scene's kept radiance
        return expose_dataset(scenario, cached_dataset(src, cache, workers, progress), root, progress)
    return render_dataset(scenario, root, workers=workers, progress=progress)


@dataclass
class Experiment:
    """A named experiment: how to build its scenarios and which estimator to run."""

    name: str
    description: str
    estimator: str
    calibration: dict                       # scenario dict (or {"preset": name, overrides})
    sequence: dict                          # idem; may be completed after calibration
    estimator_options: dict = field(default_factory=dict)
    floors: dict = field(default_factory=dict)
    relative_feature_depth: bool = False     # score depth changes since the first estimate
    placement: str | None = None             # estimator whose working range places the sequence
    click_seeds: int = 5                     # runs per render seed: seeds of the simulated clicks
    render_seeds: int = 2                    # renders of the datasets: seeds of their noise


def merge_tables(base: dict, over: dict) -> dict:
    """``over`` on ``base``, tables merged at every depth (values replace)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def with_dotted(table: dict, dotted: str, value, field: str = "key") -> dict:
    """A copy of ``table`` with the value at the dotted path set (tables made as needed),
    e.g. ``render.integrator_options.split_min_r``; a path through a value is refused,
    naming ``field``."""
    out = json.loads(json.dumps(table))
    *tables, key = dotted.split(".")
    node = out
    for i, t in enumerate(tables):
        nxt = node.setdefault(t, {})
        if not isinstance(nxt, dict):
            raise ConfigError(field, dotted, f"{'.'.join(tables[:i + 1])} is a value, not a table")
        node = nxt
    node[key] = value
    return out


def scenario_from_spec(spec: dict) -> Scenario:
    """The scenario of a spec: a whole scenario table, or ``{"preset": name, ...}`` with
    overrides merged onto the preset's tables (:func:`merge_tables`)."""
    spec = dict(spec)
    if "preset" in spec:
        sc = load_scenario(spec.pop("preset"))
        return scenario_from_dict(merge_tables(sc.source, spec), base_dir=sc.base_dir)
    return scenario_from_dict(spec)


def dataset_name(scenario: Scenario) -> str:
    """The cache folder name of ``scenario``'s dataset: its name and its key
    (:func:`simbench.provenance.dataset_key`, the scenario and the renderer)."""
    from .provenance import dataset_key, process_renderer
    if scenario.render.engine == "wave":
        from .wave.dataset import scenario_settings, wave_dataset_name
        return wave_dataset_name(scenario, scenario_settings(scenario))
    return f"{scenario.name}-{dataset_key(scenario.to_dict(), process_renderer())}"


_SMALL = {"camera": {"width": 320, "height": 240}, "optics": {"magnification": 50.0}}

EXPERIMENTS: dict[str, Experiment] = {
    "global": Experiment(
        name="global",
        description="Global sharpness-model depth (paper II-C): calibration scan, sum-of-Gaussians "
                    "model and its inverses, a triangular trajectory over 10 um reconstructed by the "
                    "switching rules of eqs. (5)-(6).",
        estimator="estimators.paper:GlobalDepthEstimator",
        calibration={"preset": "calibration"},
        sequence={"preset": "global-triangle"},
        floors={"depth_rmse_um": 0.5}),
    "local": Experiment(
        name="local",
        description="Local sharpness-model depth (paper II-D): GLVN in 15x15 px windows around the "
                    "projected tooth-tip corners of the top face, one Gaussian per feature, eq. (7) per "
                    "frame, on a sine stage trajectory of the gear tilted as in eq. (9).",
        estimator="estimators.paper:LocalDepthEstimator",
        calibration=_TILTED_CALIBRATION,
        sequence={"preset": "local-sine-tilted"},
        floors={"feature_depth_rmse_um": 0.5}, relative_feature_depth=True),
    "orientation": Experiment(
        name="orientation",
        description="2-D position and 3-D orientation (paper II-E, Fig. 8, eq. 9-10): registration from "
                    "simulated clicks, online model-based templates matched to the filled contour, Kalman "
                    "filter, on the tilted gear of the local experiment (the paper's tracker, all parts).",
        estimator="estimators.tracker:PaperTracker",
        calibration=_TILTED_CALIBRATION,
        sequence={"preset": "local-sine-tilted"},
        placement="estimators.paper:LocalDepthEstimator",
        floors={"rotation_deg": 1.0, "xy_px": 0.5, "depth_rmse_um": 0.5}, relative_feature_depth=True),
    "rotate-translate": Experiment(
        name="rotate-translate",
        description="The case the paper names but does not test: a trapped gear (no slide) translating "
                    "along z while rotating in 3-D; the global measure alone cannot tell defocus by "
                    "rotation from translation, the full tracker is scored on both.",
        estimator="estimators.tracker:PaperTracker",
        calibration={"preset": "calibration", "frames": 53, "sample": {"substrate": False}},
        sequence={"preset": "rotate-and-translate", "frames": 60},
        placement="estimators.paper:GlobalDepthEstimator",
        # the two-face tilt cue (off by default): the gear's tilt, up to 9 deg here,
        # is what neither the templates nor the spin cue measure on these frames
        estimator_options={"tilt_cue": True},
        floors={"rotation_deg": 1.0, "xy_px": 0.5, "depth_rmse_um": 0.5}, relative_feature_depth=True),
    "smoke": Experiment(
        name="smoke",
        description="The global experiment in miniature: renders the calibration scan (53 frames) and "
                    "the global-triangle trajectory (40 frames) at 320x240 and 16 spp, one render seed, "
                    "five click seeds: the README's main job (simbench main).",
        estimator="estimators.paper:GlobalDepthEstimator",
        calibration={"preset": "calibration", "frames": 53, **_SMALL, "render": {"spp": 16}},
        sequence={"preset": "global-triangle", "frames": 40, "fps": 8.0, **_SMALL, "render": {"spp": 16}},
        floors={"depth_rmse_um": 0.5}, render_seeds=1),     # the main job: about a minute
}


def _on_frames_of(base: Experiment, name: str, estimator: str, description: str,
                  floors: dict) -> Experiment:
    """Another estimator on ``base``'s very frames: its scenarios, and its sequence placed
    as ``base`` places it (its placement estimator, or its own at its options)."""
    return replace(base, name=name, description=description, estimator=estimator,
                   estimator_options={}, floors=floors, relative_feature_depth=False,
                   placement=base.placement or base.estimator)


EXPERIMENTS["stack-global"] = _on_frames_of(
    EXPERIMENTS["global"], "stack-global", "estimators.stack:StackEstimator",
    "The global experiment's frames matched against the calibration scan (ours, estimators.stack, "
    "issue 13): stage z and 2-D position of each frame alone, with standard errors scored as "
    "interval coverage.", floors={"depth_rmse_um": 0.5, "xy_px": 0.5})
EXPERIMENTS["stack-rotate-translate"] = _on_frames_of(
    EXPERIMENTS["rotate-translate"], "stack-rotate-translate", "estimators.stack:StackEstimator",
    "The rotate-translate experiment's frames (a trapped gear translating, spinning up to 20 deg "
    "and tilting up to 8 deg) matched against its calibration scan by estimators.stack (ours, issue "
    "13): stage z, 2-D position and the spin about the optical axis of each frame alone; the tilt "
    "is not modelled (its frames cost beyond the noise and are flagged).",
    floors={"rotation_deg": 1.0, "xy_px": 0.5, "depth_rmse_um": 0.5})
EXPERIMENTS["stack-orientation"] = _on_frames_of(
    EXPERIMENTS["orientation"], "stack-orientation", "estimators.stack:StackEstimator",
    "The orientation experiment's frames (the tilted gear, a sine stage trajectory) matched against "
    "its calibration scan by estimators.stack (ours, issue 13): stage z and 2-D position of each "
    "frame alone, with standard errors.", floors={"depth_rmse_um": 0.5, "xy_px": 0.5})


def _interval_rows(iv, unit: str) -> list[str]:
    """Table rows of the estimator's own intervals (``metrics.interval_coverage``), if any."""
    if not iv or not iv.get("n"):
        return []
    return [f"| its 95 % intervals holding the truth | {100 * iv['coverage']:.0f} % of {iv['n']} |",
            f"| its median standard error | {_fmt(iv.get('median_se'), ' ' + unit)} |",
            f"| rms of error / standard error (1 if honest) | {iv['rms_normalised']:.2f} |"]


def list_experiments() -> list[str]:
    return sorted(EXPERIMENTS)


def _centre_sequence_on(spec: dict, z_centre: float) -> dict:
    """Centre the sequence's stage program on ``z_centre`` (rounded to 0.1 um)."""
    spec = dict(spec)
    stage = dict(spec.get("stage") or load_scenario(spec["preset"]).stage)
    stage["center"] = round(float(z_centre), 1)
    spec["stage"] = stage
    return spec


#: render seed index r renders a scenario with its seed + r * RENDER_SEED_STRIDE
RENDER_SEED_STRIDE = 1000


def _with_render_seed(sc: Scenario, render: int) -> Scenario:
    return sc if render == 0 else sc.with_overrides(seed=sc.seed + RENDER_SEED_STRIDE * int(render))


def experiment_datasets(ex: Experiment, cache: Path, workers=None, progress: bool = True, *,
                        render: int = 0, cal_spec: dict | None = None, seq_spec: dict | None = None,
                        click_seed: int = 0):
    """The calibration and sequence datasets of ``ex`` at render seed index ``render``.

    The sequence is placed as an experimenter places it: inside the range the
    calibration holds, by the working range of the experiment's placement
    estimator (or its own, at its options) calibrated with the clicks of
    ``click_seed``; where that calibration fails, the preset's centre is kept.
    ``cal_spec``/``seq_spec`` replace the experiment's (an ablation's variants).

    Returns
    -------
    (cal_sc, cal_ds, seq_sc, seq_ds)
    """
    from . import harness
    from estimators.protocol import load_estimator
    cal_sc = _with_render_seed(scenario_from_spec(cal_spec or ex.calibration), render)
    cal_ds = cached_dataset(cal_sc, Path(cache), workers, progress)
    spec = seq_spec or ex.sequence
    placer = load_estimator(ex.placement or ex.estimator,
                            **({} if ex.placement else ex.estimator_options))
    from estimators.protocol import WorkingRange
    if isinstance(placer, WorkingRange):
        try:
            placer.calibrate(harness.calibration_run(
                cal_ds, harness.simulate_clicks(cal_ds, 0, seed=click_seed + 1)))
            lo, hi = placer.working_range()
            spec = _centre_sequence_on(spec, 0.5 * (lo + hi))
        except ConfigError:
            pass        # these frames defeat the placement estimator: keep the preset's centre
    seq_sc = _with_render_seed(scenario_from_spec(spec), render)
    seq_ds = cached_dataset(seq_sc, Path(cache), workers, progress)
    return cal_sc, cal_ds, seq_sc, seq_ds


@dataclass
class _Run:
    """One run of an experiment's estimator: what its figures and report read."""

    run: str
    est: object
    cal_info: dict
    result: object
    scores: dict
    errors: dict
    diag: dict


def scored_run(est, cal_run, cal_ds, seq_sc, seq_ds, click_seed: int, *,
               relative_feature_depth: bool = False, progress: bool = False):
    """One run of a fresh estimator ``est``: calibrate on ``cal_run`` with the clicks of
    ``click_seed + 1``, track ``seq_ds`` with those of ``click_seed``, score.

    A periodic stage program is scored per cycle; per-feature depths are scored in the
    range the estimator itself reports (:func:`simbench.harness.estimator_range`).
    Returns ``(result, scores, errors)``, the result's ``calibration`` set to what
    ``calibrate`` reported.
    """
    from dataclasses import replace
    from . import harness
    cal_info = est.calibrate(replace(cal_run, clicks=harness.simulate_clicks(
        cal_ds, 0, seed=click_seed + 1)))
    result = harness.track(est, seq_ds, calibration=None, seed=click_seed, progress=progress)
    result.calibration = cal_info
    st = seq_sc.stage
    period = st["period_s"] * seq_sc.fps if st.get("kind") in ("sine", "triangle") else None
    scores, errors = harness.score_with_errors(result, seq_ds, None, period_frames=period,
                                               feature_in_range=harness.estimator_range(est, result),
                                               feature_depth_relative=relative_feature_depth)
    return result, scores, errors


def _one_run(ex: Experiment, cal_run, cal_ds, seq_sc, seq_ds, click_seed: int, run: str,
             progress: bool) -> _Run:
    from estimators.protocol import load_estimator
    est = load_estimator(ex.estimator, **ex.estimator_options)
    result, scores, errors = scored_run(est, cal_run, cal_ds, seq_sc, seq_ds, click_seed,
                                        relative_feature_depth=ex.relative_feature_depth,
                                        progress=progress)
    cal_info = result.calibration
    diag = _diagnostics(result, seq_ds, cal_ds, est)
    scores["diagnostics"] = diag
    return _Run(run, est, cal_info, result, scores, errors, diag)


def run_experiment(name: str, out: str | Path = "runs", cache: str | Path = "cache",
                   workers: int | None = None, progress: bool = True, seed: int = 0,
                   click_seeds: int | None = None, render_seeds: int | None = None) -> Path:
    """Run experiment ``name`` end to end; returns the path of its report.

    The estimator runs ``render_seeds`` x ``click_seeds`` times (default: the
    experiment's): each render seed renders the calibration and the sequence
    anew (other Monte Carlo and camera noise), each click seed simulates the
    operator's clicks anew. The headline figures are the median and spread
    over the runs (:mod:`simbench.runs`); the figures, ``estimates.csv`` and
    ``errors.json`` are the first run's (render seed 0, click seed ``seed``);
    ``runs.csv`` lists every run.
    """
    if name not in EXPERIMENTS:
        raise ConfigError("experiment", name, f"unknown; known: {', '.join(list_experiments())}")
    ex = EXPERIMENTS[name]
    n_clicks = ex.click_seeds if click_seeds is None else int(click_seeds)
    n_renders = ex.render_seeds if render_seeds is None else int(render_seeds)
    if n_clicks < 1 or n_renders < 1:
        raise ConfigError("seeds", (n_renders, n_clicks), "need at least one render and one click seed")
    from . import harness, plots
    from .interrupt import Stopped
    from .runs import RunId, divergences, floors_met, headline, summarise
    outdir = Path(out) / name
    outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows, errors, first, worlds = [], {}, None, []
    try:
        for r in range(n_renders):
            cal_sc, cal_ds, seq_sc, seq_ds = experiment_datasets(ex, Path(cache), workers, progress,
                                                                 render=r, click_seed=seed)
            worlds.append((cal_sc, cal_ds, seq_sc, seq_ds))
            cal_run = harness.calibration_run(cal_ds)
            for c in range(seed, seed + n_clicks):
                run = _one_run(ex, cal_run, cal_ds, seq_sc, seq_ds, c, str(RunId(r, c)), progress)
                rows.append({"run": run.run, "render_seed": seq_sc.seed, "click_seed": c,
                             "calibration_dataset": cal_ds.root.name,
                             "sequence_dataset": seq_ds.root.name, **headline(run.scores),
                             "wrong_side_fraction": run.diag.get("wrong_side_fraction"),
                             "divergences": divergences(run.errors, ex.floors)})
                errors[run.run] = run.errors
                first = first or run
    except KeyboardInterrupt:
        raise Stopped(f"stopped after {len(rows)} of {n_renders * n_clicks} runs of {name}; "
                      f"nothing written to {outdir} (its renders are cached: rerun the same "
                      "command)") from None
    summary = {"n_runs": len(rows), "render_seeds": n_renders, "click_seeds": n_clicks,
               "metrics": summarise(rows), "floors": floors_met(rows, ex.floors),
               "runs": [{k: v for k, v in row.items()} for row in rows]}
    first.scores["runs"] = summary
    cal_sc, cal_ds, seq_sc, seq_ds = worlds[0]
    harness.write_estimates(first.result, outdir / "estimates.csv")
    (outdir / "errors.json").write_text(json.dumps(first.errors, indent=1, allow_nan=False))
    (outdir / "scores.json").write_text(json.dumps(first.scores, indent=1, allow_nan=False,
                                                   default=float))
    (outdir / "calibration.json").write_text(json.dumps(first.cal_info, indent=1, default=float))
    _write_runs_csv(outdir / "runs.csv", rows)
    figs = _figures(ex, first.est, cal_ds, first.cal_info, seq_ds, first.result, outdir, plots)
    runs_fig = _runs_figure(ex, errors, outdir, plots)
    if runs_fig is not None:
        figs.insert(0, runs_fig)
    return _report(ex, cal_sc, seq_sc, cal_ds, seq_ds, first.scores, figs, outdir,
                   time.perf_counter() - t0, first.diag, summary, worlds)


def _write_runs_csv(path: Path, rows: list[dict]) -> None:
    import csv
    from .runs import HEADLINES
    cols = ["run", "render_seed", "click_seed", *HEADLINES, "wrong_side_fraction", "diverged",
            "calibration_dataset", "sequence_dataset"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            div = "; ".join(f"{k}: frames {', '.join(f'{a}-{b}' if a != b else str(a) for a, b in v['spans'])}"
                            for k, v in r["divergences"].items())
            w.writerow([("" if r.get(c) is None else (f"{r[c]:.6g}" if isinstance(r.get(c), float)
                                                      else r[c])) if c != "diverged" else div
                        for c in cols])


def _runs_figure(ex, errors: dict, outdir: Path, plots):
    """fig_runs.png (or None where no floored metric has a per-frame series)."""
    from .runs import HEADLINES, frame_errors
    series = {key: {run: fe for run, e in errors.items()
                    if (fe := frame_errors(e, key)) is not None} for key in ex.floors}
    series = {k: v for k, v in series.items() if v}
    if not series:
        return None
    labels = {k: f"|error| ({HEADLINES[k][2]})" for k in series}
    p = plots.runs_errors_figure(outdir / "fig_runs.png", series, ex.floors, labels,
                                 title=f"{ex.name}: per-frame error of every run (bold: the first "
                                       "run, whose figures follow)")
    return (p.name, "Per-frame error of every run (render seed r, click seed c), against the floor "
                    "(dashed) and twice the floor (dotted), above which a frame counts as diverged.")


def _diagnostics(result, seq_ds, cal_ds=None, est=None) -> dict:
    """Numbers the assessment quotes: how often local depths sit on the wrong
    side of focus (eq. 7 has a solution either side of b); where the global
    model peaks against the sequence's stage range; how far the sequence's
    pose is from the calibration's; where the estimator ``est`` split the global
    model for the sequence, if not at its dominant peak."""
    out = {}
    g_cal = (result.calibration or {}).get("global") if isinstance(result.calibration, dict) else None
    if isinstance(g_cal, dict) and g_cal.get("z_s") is not None:
        out["global_z_s"] = float(g_cal["z_s"])
        fit = g_cal.get("global_fit") or {}
        if fit.get("b"):
            out["global_centres"] = [float(b) for b in fit["b"]]
    sz = seq_ds.ground_truth.stage_z
    out["seq_stage_range"] = (float(np.min(sz)), float(np.max(sz)))
    from estimators.protocol import ResetRecord
    split = ((est.last_reset if isinstance(est, ResetRecord) else None) or {}).get("global_split")
    if split is not None and abs(split - out.get("global_z_s", split)) > 1e-6:
        out["sequence_split"] = float(split)       # the estimator split the model elsewhere
        out["sequence_start_stage"] = float(sz[0])
    if cal_ds is not None:
        from estimators.pose import symmetric_geodesic_deg
        R0 = cal_ds.frame_truth(0).R
        sym = seq_ds.model.symmetries
        out["pose_change_deg"] = float(max(symmetric_geodesic_deg(R, R0, sym)
                                           for R in seq_ds.ground_truth.R))
    fd = result.feature_depth
    if np.isfinite(fd).any():
        gt = seq_ds.ground_truth.feature_depth
        m = np.isfinite(fd) & (fd != 0.0) & (np.abs(gt) > 1.0)    # exact 0: clipped at the peak
        if m.any():
            out["wrong_side_fraction"] = float(np.mean(np.sign(fd[m]) != np.sign(gt[m])))
            right = m & (np.sign(fd) == np.sign(gt))
            if right.any():
                out["rmse_right_side"] = float(np.sqrt(np.mean((fd[right] - gt[right]) ** 2)))
        out["peak_fraction"] = float(np.mean(fd[np.isfinite(fd)] == 0.0))
    tracked = [e for e in (result.extra or []) if "template_accepted" in e]
    if tracked:
        for key, field_ in (("template_accepted_fraction", "template_accepted"),
                            ("spin_used_fraction", "spin_used"), ("tilt_used_fraction", "tilt_used")):
            out[key] = float(np.mean([bool(e.get(field_)) for e in tracked]))
        out["symmetry_position_fraction"] = float(np.mean([e.get("position_source") == "symmetry"
                                                           for e in tracked]))
    if np.isfinite(result.uv).all(axis=1).sum() > 2:
        from scenes.camera import project
        g = seq_ds.ground_truth
        uv_gt = np.stack([project(np.zeros((1, 3)), g.R[i], g.t[i], seq_ds.microscope)[0]
                          for i in range(len(g.R))])
        ok = np.isfinite(result.uv).all(axis=1)
        err = np.linalg.norm(result.uv - uv_gt, axis=1)
        out["uv_first_error_px"] = float(err[np.flatnonzero(ok)[0]])
        steps = np.linalg.norm(np.diff(result.uv[ok] - uv_gt[ok], axis=0), axis=1)
        out["uv_jitter_px"] = float(np.sqrt(np.mean(steps ** 2)) / np.sqrt(2.0))
    return out


def _figures(ex, est, cal_ds, cal_info, seq_ds, result, outdir, plots) -> list[tuple[str, str]]:
    figs = []
    z_cal = np.asarray(cal_ds.stage_log.stage_z, float)
    if cal_info.get("method") == "global":
        phi = np.asarray(cal_info["phi"], float)
        n = len(cal_ds)
        idx = [0, n // 4, n // 2, 3 * n // 4]
        frames = [cal_ds.frame(i) for i in idx]
        fr = {i: f for i, f in zip(idx, frames)}
        p = plots.calibration_run_figure(outdir / "fig1_calibration.png", z_cal, phi, cal_info["focus"],
                                         frames=fr, frame_idx=idx)
        figs.append((p.name, "Calibration run: frames, sharpness per frame and stage z (paper Fig. 1)."))
        p = plots.global_model_figure(outdir / "fig2_global_model.png", est.calibration, z_cal, phi)
        figs.append((p.name, "Sum-of-Gaussians fit of the calibration, the data sets either side of "
                             "z_s with their one-sided fits, and the inverse models (paper Fig. 2)."))
        phis = np.array([e for e in (result_extra_phi(result))])
        if phis.size:
            p = plots.sharpness_series_figure(outdir / "fig5_sequence_sharpness.png", phis, cal_info["focus"],
                                              "Sharpness of the sequence's frames (cf. paper Fig. 5)")
            figs.append((p.name, "Global sharpness of every frame of the sequence (paper Fig. 5)."))
    gt = seq_ds.ground_truth
    if cal_info.get("method") == "local":
        names = cal_info["features"]
        idx = seq_ds.model.feature_index(names)
        from scenes.camera import project
        uv = project(seq_ds.model.feature_points[idx], result.R[0], result.t[0], seq_ds.microscope) \
            if np.isfinite(result.R[0]).all() else gt.feature_uv[0, idx]
        p = plots.frame_overlay_figure(outdir / "fig3_windows.png", seq_ds.frame(0), uv,
                                       labels=[n.replace("_tip", "") for n in names],
                                       size=cal_info["window"],
                                       title="Feature windows at the registered pose, first frame (cf. Fig. 3, left)")
        figs.append((p.name, "The 15x15 px windows around the projected top-face tooth-tip corners "
                             "(paper Fig. 3, left)."))
        phi = np.array([[np.nan if v is None else v for v in row] for row in cal_info["phi"]], float)
        k = cal_info["axial_scale"]
        zk = k * z_cal
        from estimators.depth import gaussian_sum
        fits = []
        for a, b, c, okf in zip(cal_info["a"], cal_info["b_depth"], cal_info["c"], cal_info["success"]):
            fits.append((lambda zz, a=a, b=b, c=c: gaussian_sum(zz, [a], [b], [c])) if okf else None)
        p = plots.local_calibration_figure(outdir / "fig3_local_gaussians.png", zk, phi, fits, names)
        figs.append((p.name, "Window sharpness (GLVN) of each feature over the calibration scan "
                             "(k x stage z, um) and its single Gaussian (paper Fig. 3, right)."))
        p = plots.local_tracks_figure(outdir / "fig7_local_tracks.png", gt.feature_depth[:, idx],
                                      result.feature_depth[:, idx], names,
                                      title="Per-feature depth relative to the focal plane: estimate "
                                            "(dots) and ground truth (cf. paper Fig. 7)")
        figs.append((p.name, "Estimated (fresh measurements only) and true depth of each feature "
                             "(paper Fig. 7)."))
    if np.isfinite(result.R).all(axis=(1, 2)).any() and ex.estimator.endswith("PaperTracker"):
        from estimators.pose import render_silhouette
        from scenes.geometry import matrix_to_euler_zyx
        i0 = int(np.flatnonzero(np.isfinite(result.R).all(axis=(1, 2)))[0])
        frame = seq_ds.frame(i0)
        contour = (result.extra[i0] if result.extra else {}).get("contour")   # what the tracker used
        t_xy = np.array([result.t[i0, 0], result.t[i0, 1], 0.0])
        mask = render_silhouette(seq_ds.model, result.R[i0], t_xy, seq_ds.microscope)
        rz, ry, rx = matrix_to_euler_zyx(result.R[i0])
        p = plots.template_overlay_figure(
            outdir / "fig8_template.png", frame, contour, mask,
            title=f"frame {i0}: contour (orange) and matched template (cyan); "
                  f"R = Rz({rz:.2f}) Ry({ry:.2f}) Rx({rx:.2f}) deg")
        figs.append((p.name, "The extracted contour and the matched template at the estimated pose "
                             "(paper Fig. 8)."))
        co = cal_info.get("contour_offset") or {}
        if co.get("curve"):
            p = _contour_offset_figure(outdir, co, seq_ds, result, plots)
            figs.append((p.name, "The contour centroid's offset from the object's silhouette "
                                 "centroid against the stage: calibration frames, the calibrated "
                                 "curve, the sequence's true offsets and what the tracker took off."))
        from .metrics import rotation_error_sym_deg
        err = rotation_error_sym_deg(result.R, gt.R, seq_ds.model.symmetries)
        p = plots.trajectory_figure(outdir / "fig_rotation_error.png", np.zeros(len(err)), err,
                                    "rotation error (deg)", "Orientation error per frame (symmetry-aware "
                                    "geodesic)", valid=result.valid, labels=("error", "zero"))
        figs.append((p.name, "Orientation error per frame."))
    if np.isfinite(result.stage_z).any():
        p = plots.trajectory_figure(outdir / "fig6_trajectory.png", gt.stage_z, result.stage_z,
                                    "stage z (um)", "Reconstructed (blue) and ground-truth (orange) "
                                    "stage trajectory (cf. paper Fig. 6)", valid=result.valid)
        figs.append((p.name, "Reconstructed against ground-truth trajectory, error below (paper Fig. 6)."))
    return figs


def _contour_offset_figure(outdir, co, seq_ds, result, plots):
    """fig_contour_offset.png: the tracker's calibrated contour offset, with the
    sequence's true offsets (its contour centroids less the true silhouette's)."""
    from estimators.pose import render_silhouette
    gt = seq_ds.ground_truth
    extra = result.extra or []
    true_off = np.full((len(extra), 2), np.nan)
    used = np.full((len(extra), 2), np.nan)
    used_stage = np.full(len(extra), np.nan)
    for i, e in enumerate(extra):
        if "contour_uv" not in e or "contour_bias_px" not in e:
            continue
        used_stage[i] = e["offset_stage"]
        sil = render_silhouette(seq_ds.model, gt.R[i], np.r_[gt.t[i, :2], 0.0], seq_ds.microscope,
                                fill_holes=True)
        v, u = np.nonzero(sil)
        if len(u):
            true_off[i] = np.asarray(e["contour_uv"], float) - [u.mean(), v.mean()]
        used[i] = e["contour_bias_px"]
    curve = co["curve"]
    return plots.contour_offset_figure(
        outdir / "fig_contour_offset.png", co["stage_z"], co["measured_px"], curve["stage_z"],
        curve["offset_px"], seq_stage=gt.stage_z, seq_offset=true_off,
        seq_used_stage=used_stage, seq_used=used,
        title=f"Contour offset (calibrated curve: running median over +-{curve['window_um']:g} um)")


def result_extra_phi(result):
    """Per-frame sharpness recorded by the estimator in its estimates (if any)."""
    ex = result.extra or []
    return [float(e.get("phi", np.nan)) for e in ex] if any("phi" in e for e in ex) else []


def _fmt(x, unit="", nd=3):
    return "n/a" if x is None else f"{x:.{nd}f}{unit}"


def _headline_lines(ex, summary: dict) -> list[str]:
    """The report's first section: every headline metric over the runs, the floors' verdicts,
    and the frames where a run diverged."""
    from .runs import HEADLINES
    n = summary["n_runs"]
    lines = [f"## Headline over {n} runs", "",
             f"{summary['render_seeds']} render seed(s) x {summary['click_seeds']} click seeds: "
             "each render seed renders the calibration and the sequence anew (other Monte Carlo "
             "and camera noise), each click seed simulates the operator's clicks anew. A floor is "
             "met only where every run meets it.", "",
             "| metric | median | min | max | runs | floor | met |", "|---|---:|---:|---:|---:|---:|---|"]
    for key, m in summary["metrics"].items():
        _, label, unit = HEADLINES[key]
        f = summary["floors"].get(key)
        verdict = "" if f is None else (f"**met** ({f['runs_met']} of {f['runs']})" if f["met"]
                                        else f"**not met** ({f['runs_met']} of {f['runs']} runs)")
        nd = 2 if unit in ("ms", "px") else 3
        lines.append(f"| {label} | {m['median']:.{nd}f} {unit} | {m['min']:.{nd}f} | "
                     f"{m['max']:.{nd}f} | {m['n']} | {'' if f is None else f['floor']} | {verdict} |")
    ws = [r["wrong_side_fraction"] for r in summary["runs"] if r.get("wrong_side_fraction") is not None]
    if ws:
        lines.append(f"| per-feature estimates on the wrong side of focus | {100 * np.median(ws):.0f} % "
                     f"| {100 * min(ws):.0f} % | {100 * max(ws):.0f} % | {len(ws)} | | |")
    lines.append("")
    div = [(r["run"], k, v) for r in summary["runs"] for k, v in r["divergences"].items()]
    if div:
        lines += ["Where runs diverged (a frame's error above twice the floor; every run's frames "
                  "in `runs.csv`, its per-frame errors in `fig_runs.png`):", ""]
        for key in HEADLINES:
            rows = sorted((v["worst"], run, v) for run, k, v in div if k == key)[::-1]
            if not rows:
                continue
            shown = "; ".join(f"`{run}` frames {', '.join(f'{a}-{b}' if a != b else f'{a}' for a, b in v['spans'])}"
                              f" (worst {w:.2f} {HEADLINES[key][2]})" for w, run, v in rows[:3])
            more = (f"; {len(rows) - 3} other run{'s' if len(rows) > 4 else ''}"
                    if len(rows) > 3 else "")
            lines.append(f"- {HEADLINES[key][1]}: {len(rows)} of {n} runs: {shown}{more}.")
        lines.append("")
    elif ex.floors:
        lines += ["No run diverged: no frame's error exceeded twice its floor.", ""]
    return lines


def _report(ex, cal_sc, seq_sc, cal_ds, seq_ds, scores, figs, outdir, seconds, diag=None,
            summary=None, worlds=()) -> Path:
    m = seq_sc.microscope
    d = scores.get("depth", {})
    keys = ", ".join(f"`{w[1].root.name}` and `{w[3].root.name}`" for w in worlds) or \
        f"`{cal_ds.root.name}` and `{seq_ds.root.name}`"
    renderer = (seq_ds.manifest.get("renderer") or {})
    lines = [f"# Experiment `{ex.name}`", "", ex.description, "",
             f"Estimator: `{ex.estimator}`. Calibration dataset: `{cal_sc.name}` ({cal_sc.frames} frames), "
             f"sequence: `{seq_sc.name}` ({seq_sc.frames} frames, stage program {json.dumps(seq_sc.stage)}). "
             f"Images {m.camera.width}x{m.camera.height} px at {m.um_per_px:.4f} um/px, NA "
             f"{m.optics.na_objective}, condenser NA {m.optics.na_condenser}, {seq_sc.render.spp} spp "
             f"({seq_sc.render.integrator}), camera noise {'on' if seq_sc.render.camera_noise else 'off'}. "
             f"Run time {seconds:.0f} s.", "",
             f"Frames (cache keys, calibration and sequence per render seed): {keys}; renderer "
             f"code `{renderer.get('code')}`, Mitsuba {renderer.get('mitsuba')}, Dr.Jit "
             f"{renderer.get('drjit')}, `{renderer.get('variant')}`.", ""]
    if summary is not None:
        lines += _headline_lines(ex, summary)
    first = summary["runs"][0]["run"] if summary else "the run"
    lines += [f"## The first run (`{first}`) in detail", "",
              "The scores, figures and diagnosis below are this run's; the headline above is "
              "over every run.", ""]
    if d:
        lines += ["| depth (stage z) | value |", "|---|---:|",
                  f"| RMSE | {_fmt(d.get('rmse'), ' um')} |", f"| MAE | {_fmt(d.get('mae'), ' um')} |",
                  f"| max abs | {_fmt(d.get('max_abs'), ' um')} |", f"| bias | {_fmt(d.get('bias'), ' um')} |",
                  f"| invalid frames | {d.get('n_invalid')} of {d.get('n_frames')} |"]
        lines += _interval_rows(d.get("interval"), "um") + [""]
        cyc = d.get("per_cycle") or scores.get("depth_per_cycle")
        if isinstance(cyc, dict) and cyc.get("cycles"):
            lines += ["Per period of the trajectory: " + ", ".join(
                f"cycle {c.get('cycle')}: RMSE {_fmt(c.get('rmse'), ' um')}" for c in cyc["cycles"]), ""]
    fd = scores.get("feature_depth") or {}
    pooled = fd.get("overall") or fd.get("pooled") or {}
    if pooled:
        every = fd.get("overall_all_finite") or {}
        what = ("per-feature depth change since its first estimate"
                if scores.get("feature_depth_relative") else "per-feature depth")
        lines += [f"| {what} | in the estimator's calibrated range | every estimate |",
                  "|---|---:|---:|",
                  f"| RMSE | {_fmt(pooled.get('rmse'), ' um')} | {_fmt(every.get('rmse'), ' um')} |",
                  f"| MAE | {_fmt(pooled.get('mae'), ' um')} | {_fmt(every.get('mae'), ' um')} |",
                  f"| bias | {_fmt(pooled.get('bias'), ' um')} | {_fmt(every.get('bias'), ' um')} |",
                  f"| entries used / NaN (no fresh estimate) / outside the range | {pooled.get('n_used')} / "
                  f"{pooled.get('n_nan')} / {pooled.get('n_out_of_range')} | |", "",
                  "The range is the estimator's own (its estimate within two widths of the "
                  "feature's calibrated focus), never the truth's.", ""]
    rot = (scores.get("rotation") or {}).get("geodesic_sym_deg") or {}
    if rot:
        spin = (scores.get("rotation") or {}).get("spin_sym_deg") or {}
        lines += [f"Orientation error (geodesic, symmetry-aware): mean {_fmt(rot.get('mean'), ' deg')}, "
                  f"max {_fmt(rot.get('max'), ' deg')}; of it, the spin about the optical axis: "
                  f"RMSE {_fmt(spin.get('rmse'), ' deg')}, max {_fmt(spin.get('max'), ' deg')}.", ""]
    xy = (scores.get("xy") or {}).get("px") or {}
    if xy:
        lines += [f"2-D position error: RMSE {_fmt(xy.get('rmse'), ' px')}, max {_fmt(xy.get('max'), ' px')}.", ""]
        iv = (scores.get("xy") or {}).get("interval") or {}
        if iv.get("n"):
            lines += [f"Its 95 % intervals of u and v hold the truth on {100 * iv['coverage']:.0f} % of "
                      f"{iv['n']} (median standard error {_fmt(iv.get('median_se'), ' px')}, rms of "
                      f"error / standard error {iv['rms_normalised']:.2f}).", ""]
    t = scores.get("timing", {})
    lines += [f"Speed: {_fmt(t.get('ms_per_frame_mean'), ' ms', 2)} per frame "
              f"({_fmt(t.get('frames_per_second'), ' fps', 1)}) on this machine.", ""]
    noise = seq_ds.manifest.get("noise") or {}
    if noise:
        lines += [f"Noise of the sequence's frames (fraction of background): Monte Carlo "
                  f"{_fmt(noise.get('mc_noise_object'), '', 4)} on the object, "
                  f"{_fmt(noise.get('mc_noise_background'), '', 4)} on the background; camera shot noise "
                  f"{_fmt(noise.get('camera_shot_noise_background'), '', 4)}; the floor is set by the "
                  f"{noise.get('noise_floor_set_by')}.", ""]
    lines += ["## Against the paper (the first run)", ""]
    lines += _assessment(ex, scores, noise, pooled, diag or {}) + ["", "## Figures", ""]
    for fname, cap in figs:
        lines += [f"![{cap}]({fname})", "", f"*{cap}*", ""]
    path = Path(outdir) / "report.md"
    path.write_text("\n".join(lines))
    return path


def _assessment(ex, scores, noise, pooled=None, diag=None) -> list[str]:
    """What matches the paper and what does not, derived from the numbers."""
    out = []
    diag = diag or {}
    if "wrong_side_fraction" in diag:
        f = diag["wrong_side_fraction"]
        tail = (f"; on the right side the absolute depth RMSE is {diag['rmse_right_side']:.2f} um (it "
                "includes the offset between the sharpness peak and geometric focus: a phase object "
                "has least contrast in focus)" if "rmse_right_side" in diag else "")
        if f > 0.05:
            out.append(f"- {100 * f:.0f} % of the fresh per-feature estimates more than 1 um from focus "
                       "lie on the wrong side of it: eq. (7) has a solution either side of each "
                       f"Gaussian's centre and the sharpness alone cannot tell them apart{tail}.")
        else:
            out.append(f"- {100 * f:.0f} % of the fresh per-feature estimates more than 1 um from focus "
                       "lie on the wrong side of it (eq. 7's two solutions are told apart by the "
                       f"estimator's side rule){tail}.")
    xy = ((scores.get("xy") or {}).get("px") or {})
    if "uv_jitter_px" in diag and xy.get("rmse") is not None and xy["rmse"] >= 0.5:
        fs = diag.get("symmetry_position_fraction", 0.0)
        out.append(f"- The 2-D position misses 0.5 px: {diag['uv_first_error_px']:.1f} px off on the first "
                   f"frame and a frame-to-frame jitter of {diag['uv_jitter_px']:.1f} px rms. On "
                   f"{100 * fs:.0f} % of the frames it came from the image's centre of symmetry less its "
                   "offset calibrated against the stage, whose level carries the calibration clicks' "
                   "error (sigma sqrt(2 / N), 0.5 px for 8 clicks of 1 px); elsewhere from the contour "
                   "centroid, which the rendered frames' asymmetric halos and Monte Carlo noise move; "
                   "the registration from the clicks alone is reported by the `local` experiment.")
    if "template_accepted_fraction" in diag:
        out.append(f"- The template orientation update was accepted on "
                   f"{100 * diag['template_accepted_fraction']:.0f} % of the frames (the tracker gates it by "
                   "the overlap of template and filled contour and by the step from the Kalman "
                   "prediction); on "
                   f"{100 * diag.get('spin_used_fraction', 0.0):.0f} % the rotation about the optical "
                   "axis came from the teeth's angular harmonic (spin cue)"
                   + (f", on {100 * diag['tilt_used_fraction']:.0f} % the tilt from the two faces' "
                      "outlines (tilt cue, results/benchmarks/tilt.md; elsewhere the tilt predicted: "
                      "the near face 3 um or more from focus blurs both outlines)"
                      if diag.get("tilt_used_fraction") else ", the tilt predicted")
                   + "; on the others the orientation is the prediction.")
    if diag.get("peak_fraction"):
        out.append(f"- {100 * diag['peak_fraction']:.0f} % of the fresh estimates sit exactly at a "
                   "feature's focus: the measured sharpness exceeded the fitted Gaussian's peak (the "
                   "single Gaussian is narrower and lower than the window's real focus curve, Fig. 3).")
    if ex.name == "local" and pooled:
        rmse = pooled.get("rmse")
        if rmse is not None and rmse < 0.5:
            out.append("- As in the paper (Fig. 7), the per-feature depths follow the stage while the "
                       "feature's window sharpness changes.")
        else:
            out.append("- Unlike the paper's Fig. 7, the per-feature depths do not stay within 0.5 um of "
                       "the truth inside the calibrated range; Fig. 3 shows the window sharpness curves "
                       "the single Gaussians had to fit.")
        out.append(f"- {pooled.get('n_nan')} feature-frames had no fresh estimate: the paper's 'static' "
                   "behaviour (sharpness in a Gaussian's flat tail, the depth is held and not reported).")
    d = scores.get("depth", {})
    if ex.name not in ("global", "smoke") and d and d.get("rmse") is not None and d["rmse"] >= 0.5:
        msg = (f"- The estimator's stage z (its global depth) misses 0.5 um: RMSE {d['rmse']:.2f} um, "
               f"bias {d['bias']:.2f} um (Fig. 6).")
        if "global_z_s" in diag:
            lo, hi = diag["seq_stage_range"]
            msg += (f" Its global model peaks at z_s = {diag['global_z_s']:.2f} um; the sequence's stage "
                    f"spans {lo:.2f} to {hi:.2f} um.")
            if diag.get("global_centres"):
                msg += (" The model is a sum of " f"{len(diag['global_centres'])} Gaussians centred at "
                        + ", ".join(f"{b:.1f}" for b in sorted(diag["global_centres"])) + " um: "
                        "away from z_s its one-sided inverse meets the other peaks.")
            if "sequence_split" in diag:
                zc = diag["sequence_split"]
                msg += (f" For this sequence the estimator split the model at the peak climbed from "
                        f"its start, {zc:.2f} um.")
                s0 = diag["sequence_start_stage"]
                if abs(s0 - zc) < 1.0:
                    msg += (f" The sequence starts {abs(s0 - zc):.2f} um from that peak, where the "
                            "sharpness cannot tell which way the stage moves: the branch is a "
                            "guess until a measured side settles it (the local depths' side "
                            "from the window means, a phase sign, or frames below one "
                            "branch's range).")
        pc = diag.get("pose_change_deg")
        if pc is not None and pc > 1.0:
            msg += (f" The sequence's pose differs from the calibration's by up to {pc:.1f} deg; a tilt "
                    "changes the frame's sharpness at every stage position.")
        out.append(msg)
    if ex.name in ("global", "smoke") and d:
        rmse = d.get("rmse")
        frac = d.get("invalid_fraction") or 0.0
        if rmse is not None and rmse < 0.5:
            out.append("- As in the paper (Fig. 6), the reconstructed trajectory follows the stage.")
        else:
            out.append("- Unlike the paper's Fig. 6, the reconstruction does not stay within 0.5 um of the "
                       "stage. Evidence: the calibration curve (Fig. 1, 2) shows how many peaks the "
                       "transparent gear's sharpness has and where the one-sided inverses stop being "
                       "monotone; frames beyond the monotone range cannot be inverted uniquely.")
        if frac > 0:
            out.append(f"- {100 * frac:.0f} % of frames were flagged invalid by the estimator (sharpness "
                       "outside a branch's calibrated range).")
        if noise.get("noise_floor_set_by") == "renderer":
            out.append("- The renderer's Monte Carlo noise, not the camera, sets the noise floor of these "
                       "frames: the focus measure reads part of it as sharpness.")
    return out


def report_run(run_dir: str | Path, dataset) -> Path:
    """``report.md`` for a ``simbench track`` + ``score`` run directory.

    Reads ``estimates.csv`` and ``scores.json`` (scoring first if it is
    missing) and the dataset's ground truth; draws the trajectory figures the
    estimates allow.
    """
    from . import harness, plots
    run_dir = Path(run_dir)
    est_path = run_dir / "estimates.csv"
    if not est_path.is_file():
        raise FileNotFoundError(f"{est_path}: no estimates (run `simbench track` first)")
    result = harness.read_estimates(est_path)
    scores_path = run_dir / "scores.json"
    scores = json.loads(scores_path.read_text()) if scores_path.is_file() else \
        harness.score(result, dataset, run_dir)
    gt = dataset.ground_truth
    lines = [f"# Run `{run_dir.name}`", "", f"Dataset `{dataset.root}` ({len(dataset)} frames).", ""]
    d = scores.get("depth") or {}
    if d:
        lines += [f"Stage-z RMSE {_fmt(d.get('rmse'), ' um')}, bias {_fmt(d.get('bias'), ' um')}, "
                  f"max {_fmt(d.get('max_abs'), ' um')}, invalid {d.get('n_invalid')} of {d.get('n_frames')}.", ""]
        p = plots.trajectory_figure(run_dir / "trajectory.png", gt.stage_z, result.stage_z, "stage z (um)",
                                    "Estimated and ground-truth stage z", valid=result.valid)
        lines += [f"![trajectory]({p.name})", ""]
    rot = (scores.get("rotation") or {}).get("geodesic_sym_deg") or {}
    if rot:
        lines += [f"Orientation error: mean {_fmt(rot.get('mean'), ' deg')}, max {_fmt(rot.get('max'), ' deg')}.", ""]
    xy = (scores.get("xy") or {}).get("px") or {}
    if xy:
        lines += [f"2-D position error: RMSE {_fmt(xy.get('rmse'), ' px')}.", ""]
    fd = (scores.get("feature_depth") or {}).get("overall") or {}
    if fd:
        lines += [f"Per-feature depth: RMSE {_fmt(fd.get('rmse'), ' um')} over {fd.get('n_used')} entries.", ""]
    t = scores.get("timing") or {}
    lines += [f"Speed: {_fmt(t.get('ms_per_frame_mean'), ' ms', 2)} per frame.", ""]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
