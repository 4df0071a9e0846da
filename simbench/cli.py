"""The ``simbench`` command line.

    simbench render SCENARIO --out DIR [--frames N] [--resolution WxH] [--spp N]
                                       [--workers N] [--seed N] [--no-noise-check]
                                       [--engine ray|wave]
    simbench presets                  list the bundled scenario presets
    simbench info DATASET             summarise a dataset (frames, noise, checksums)
    simbench calibrate --estimator SPEC --calibration DS --out DIR
    simbench track --estimator SPEC --dataset DS [--calibration DS] --out DIR
    simbench score --estimates DIR/estimates.csv --dataset DS --out DIR
    simbench report DIR --dataset DS  report.md for a track/score run
    simbench run EXPERIMENT [--out runs] [--cache cache]
    simbench experiments              list the named experiments
    simbench ablate SPEC.toml         grid over estimator and scenario settings
    simbench main                     the README's main job: the small default
                                      experiment end to end; prints its report's path
    simbench suites                   list the shipped regression suites
    simbench baseline SUITE --estimator SPEC --out FILE.json
                                      record an estimator's per-frame errors on a suite
    simbench regress SUITE --baseline FILE.json [--estimator SPEC] [--out DIR]
                                      rerun and compare: better / same / worse per metric
                                      and scene; exit status 1 on any regression

Bad input ends with exit status 2 and a one-line reason naming the field and the value;
Ctrl-C with status 130 and a line saying how far the command got (renders resume).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]

DEFAULT_CACHE = Path("cache")


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resolution {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help line shows its default (unless the line says it already)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, argparse.SUPPRESS)
                or not action.option_strings or isinstance(action, argparse._VersionAction)):
            if action.option_strings and action.default is None and "default" not in text \
                    and action.nargs != 0:
                return text + " (default: none)"
            return text
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", _Formatter)
        super().__init__(*a, **kw)


#: where ``main`` and ``run`` write unless told otherwise: git-ignored, so that the
#: committed results/ change only through an explicit --out results
DEFAULT_OUT = Path("runs")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simbench", description="Micro-gear microscope bench: render "
                                "refractive micro-gears under a telecentric defocus camera, with "
                                "exact ground truth.", formatter_class=_Formatter)
    from simbench import __version__
    p.add_argument("--version", action="version", version=f"simbench {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("render", help="render a scenario into a dataset directory",
                       description="Render (or resume) a scenario's dataset. A killed render "
                       "resumes where it stopped; frames failing their checksum are re-rendered.")
    r.add_argument("scenario", help="scenario TOML file or bundled preset name")
    r.add_argument("--out", required=True, type=Path, help="dataset directory")
    r.add_argument("--frames", type=int, help="override the number of frames (default: the scenario's)")
    r.add_argument("--resolution", type=_resolution, help="override WIDTHxHEIGHT (default: the scenario's)")
    r.add_argument("--spp", type=int, help="override samples per pixel (default: the scenario's)")
    r.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: the "
                   "scenario's render.workers)")
    r.add_argument("--seed", type=int, help="override the seed (default: the scenario's)")
    r.add_argument("--no-noise-check", action="store_true",
                   help="skip the Monte Carlo noise estimate (one extra frame render)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--engine", choices=("ray", "wave"), default=None,
                   help="override render.engine (default: the scenario's, ray unless it says): ray: "
                   "Mitsuba and the Airy PSF; wave: the scalar multislice reference (simbench.wave; "
                   "a rigid object that only the stage moves)")
    r.add_argument("--directions", type=int, default=None,
                   help="override render.wave_directions, the wave engine's condenser plane waves "
                   "(default: the scenario's, 64 unless it says)")
    r.add_argument("--dask", metavar="ADDRESS",
                   help="render on a Dask cluster (scheduler address, e.g. tcp://host:8786) "
                        "instead of local processes (default: local)")
    sub.add_parser("presets", help="list the bundled scenario presets: name and description",
                   description="The scenario presets bundled with the package (scenes/presets), "
                   "by name, each with its description; any of them is a SCENARIO argument.")
    m = sub.add_parser("main", help="the main job: the small default experiment end to end",
                       description="Render (cached), calibrate, track, score and report the 'smoke' "
                       "experiment; prints where its report is.")
    m.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results root, git-ignored "
                   "(--out results rewrites the committed ones)")
    m.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    m.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: "
                   "the scenario's)")
    i = sub.add_parser("info", help="summarise a dataset")
    i.add_argument("dataset", type=Path, help="dataset directory")
    c = sub.add_parser("calibrate", help="calibrate an estimator on a calibration dataset",
                       description="Run an estimator's calibrate() on a calibration dataset and write "
                       "what it reports to DIR/calibration.json.")
    c.add_argument("--estimator", required=True, help="package.module:Class")
    c.add_argument("--options", default="{}", help="estimator options as JSON")
    c.add_argument("--calibration", required=True, type=Path, help="calibration dataset")
    c.add_argument("--out", required=True, type=Path, help="directory for calibration.json")
    t = sub.add_parser("track", help="run an estimator over a dataset -> estimates.csv",
                       description="Calibrate (optional), reset with simulated operator clicks, "
                       "estimate every frame; writes DIR/estimates.csv and DIR/calibration.json.")
    t.add_argument("--estimator", required=True, help="package.module:Class")
    t.add_argument("--options", default="{}", help="estimator options as JSON")
    t.add_argument("--dataset", required=True, type=Path, help="sequence dataset")
    t.add_argument("--calibration", type=Path, help="calibration dataset (default: none)")
    t.add_argument("--click-sigma", type=float, default=1.0, help="click noise (px)")
    t.add_argument("--seed", type=int, default=0, help="seed of the simulated clicks")
    t.add_argument("--out", required=True, type=Path, help="directory for estimates.csv")
    sc = sub.add_parser("score", help="score estimates against a dataset's ground truth",
                        description="Writes DIR/errors.json (per frame) and DIR/scores.json.")
    sc.add_argument("--estimates", required=True, type=Path, help="an estimates.csv")
    sc.add_argument("--dataset", required=True, type=Path, help="the dataset it estimated")
    sc.add_argument("--period-frames", type=float, help="period of a periodic trajectory "
                    "(frames), for per-cycle scores (default: none)")
    sc.add_argument("--out", required=True, type=Path, help="directory for the JSON files")
    r2 = sub.add_parser("run", help="run a named experiment end to end",
                        description="Render (or reuse cached) datasets, calibrate, track, score and "
                        "write OUT/EXPERIMENT/report.md with scores and figures.")
    r2.add_argument("experiment", help="a name that 'simbench experiments' lists")
    r2.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results root, git-ignored "
                    "(--out results rewrites the committed ones)")
    r2.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    r2.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: "
                    "the scenario's)")
    sub.add_parser("experiments", help="list the named experiments: name and what each does",
                   description="The named experiments ('simbench run NAME'), each with what it "
                   "renders, runs and scores.")
    rp = sub.add_parser("report", help="write report.md for a track/score run directory",
                        description="Reads DIR/estimates.csv and DIR/scores.json (scores first if "
                        "missing) and draws the figures the estimates allow.")
    rp.add_argument("run_dir", type=Path, help="a track/score run directory")
    rp.add_argument("--dataset", required=True, type=Path, help="the dataset it estimated")
    tf = sub.add_parser("track-frames", help="run an estimator over recorded frames -> estimates.csv",
                        description="Frames from a real microscope (a .npy stack, a TIFF stack or a "
                        "folder of images): the scenario gives the microscope and the object model "
                        "(nothing is rendered), the operator's clicks on the first frame come as a "
                        "CSV file name,u,v; an optional calibration run as frames, a stage log "
                        "(CSV with a stage_z column, um) and its own clicks. Writes DIR/estimates.csv "
                        "and DIR/calibration.json.")
    tf.add_argument("--estimator", required=True, help="package.module:Class")
    tf.add_argument("--options", default="{}", help="estimator options as JSON")
    tf.add_argument("--scenario", required=True, help="TOML file or preset: microscope and model")
    tf.add_argument("--frames", required=True, type=Path, help="a .npy stack, a TIFF stack or a "
                    "folder of images")
    tf.add_argument("--clicks", required=True, type=Path, help="CSV name,u,v on the first frame")
    tf.add_argument("--stage-z", type=float, help="stage position at the first frame (um)")
    tf.add_argument("--stage-log", type=Path, help="the sequence's stage log (CSV, stage_z per "
                    "frame): drawn beside the estimates; its first row is the start if --stage-z "
                    "is not given")
    tf.add_argument("--calibration-frames", type=Path, help="frames of a calibration scan "
                    "(default: none)")
    tf.add_argument("--calibration-stage", type=Path, help="CSV with a stage_z column, one row per "
                    "calibration frame (default: none)")
    tf.add_argument("--calibration-clicks", type=Path, help="CSV name,u,v on calibration frame 0 "
                    "(default: none)")
    tf.add_argument("--out", required=True, type=Path, help="directory for estimates.csv/.png")
    ab = sub.add_parser("ablate", help="run an ablation grid from a TOML spec",
                        description="Grid over estimator settings (e.g. focus measure x window size) "
                        "and scenario settings (camera noise, spp, optics), renders cached, estimator "
                        "runs in parallel; writes ablation.csv, ablation.md and a heat map.")
    ab.add_argument("spec", type=Path, help="ablation TOML (see ablations/)")
    ab.add_argument("--out", type=Path, default=DEFAULT_OUT / "ablations", help="output root, "
                    "git-ignored (--out results/ablations rewrites the committed ones)")
    ab.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    ab.add_argument("--workers", type=int, default=2, help="estimator processes")
    ab.add_argument("--click-seeds", type=int, default=None, help="runs per setting, one per "
                    "seed of the simulated clicks (default: the experiment's click seeds)")
    sub.add_parser("suites", help="list the shipped regression suites: name and description",
                   description="The regression suites shipped with the bench (simbench/suites); "
                   "any of them, or a TOML file of the same form, is a SUITE argument.")
    bl = sub.add_parser("baseline", help="record an estimator's run on a regression suite",
                        description="Render (cached) each scene of SUITE, run the estimator once per "
                        "click seed and write its per-frame errors and scores to FILE: a baseline "
                        "for simbench regress, small enough to commit.")
    bl.add_argument("suite", help="a suite TOML file or a shipped suite's name (simbench suites)")
    bl.add_argument("--estimator", required=True, help="package.module:Class")
    bl.add_argument("--options", default="{}", help="estimator options as JSON")
    bl.add_argument("--out", required=True, type=Path, help="the baseline file to write (.json)")
    bl.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    bl.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: "
                    "the scenarios')")
    rg = sub.add_parser("regress", help="rerun an estimator on a suite and compare with a baseline",
                        description="Rerun the estimator on the suite's (cached, identical) frames, "
                        "compare it with the baseline per frame, and print one table: better / same / "
                        "worse per metric and scene, with the change and its interval. Writes "
                        "regress.md and regress.json to --out. Exit status 1 on any regression or "
                        "missed floor, 0 otherwise; 2 on a baseline of another suite or other frames.")
    rg.add_argument("suite", help="a suite TOML file or a shipped suite's name")
    rg.add_argument("--baseline", required=True, type=Path, help="a file simbench baseline wrote")
    rg.add_argument("--estimator", help="package.module:Class (default: the baseline's)")
    rg.add_argument("--options", help="estimator options as JSON (default: the baseline's, when "
                    "--estimator is not given; else none)")
    rg.add_argument("--out", type=Path, help="directory for regress.md and regress.json (default: "
                    "runs/regress/SUITE-BASELINE_NAME)")
    rg.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    rg.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: "
                    "the scenarios')")
    rb = sub.add_parser("robust", help="how much each estimator loses to each fault (a robustness spec)",
                        description="Run each estimator of SPEC on the clean scenes of its suite and on "
                        "each perturbation at each magnitude (calibrated on the perturbed world or "
                        "not, as the spec says); compare every perturbed run with the clean one frame "
                        "by frame. Writes robustness.md (a table per scene and metric, where each "
                        "paper floor breaks), robustness.json and a figure per scene to OUT/NAME.")
    rb.add_argument("spec", help="a robustness TOML file or a shipped spec's name (default, quick)")
    rb.add_argument("--estimator", action="append", help="package.module:Class, instead of the "
                    "spec's estimators (repeat for several)")
    rb.add_argument("--out", type=Path, default=DEFAULT_OUT / "robustness", help="output root, "
                    "git-ignored (--out results/robustness rewrites the committed report)")
    rb.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="dataset cache")
    rb.add_argument("--workers", type=int, help="render processes, 0 = one per core (default: "
                    "the scenarios')")
    return p


def _cmd_baseline(args) -> int:
    from simbench.regression import load_suite, record, write_baseline
    suite = load_suite(args.suite)
    rec = record(args.estimator, suite, options=_options(args.options), cache=args.cache,
                 workers=args.workers, progress=True)
    path = write_baseline(rec, args.out)
    failed = [f"{k}: {v['failed']}" for k, v in rec["scenes"].items() if v.get("failed")]
    print(f"baseline: {path} ({len(rec['scenes'])} scenes x {suite.click_seeds} click seeds"
          + (f"; the estimator could not run {'; '.join(failed)}" if failed else "") + ")")
    return 0


def _cmd_regress(args) -> int:
    from simbench.regression import errors_figure, exit_status, load_suite, run_regression, to_markdown
    suite = load_suite(args.suite)
    options = _options(args.options) if args.options is not None else None
    base, cand, report = run_regression(args.estimator, suite, args.baseline, options=options,
                                        cache=args.cache, workers=args.workers, progress=True)
    out = args.out or DEFAULT_OUT / "regress" / f"{suite.name}-{args.baseline.stem}"
    out.mkdir(parents=True, exist_ok=True)
    errors_figure(out / "regress.png", base, cand, report)
    text = to_markdown(report) + "\n![per-frame errors](regress.png)\n"
    (out / "regress.md").write_text(text)
    (out / "regress.json").write_text(json.dumps(report, indent=1, default=float))
    print(text)
    print(f"regress: {out / 'regress.md'}")
    return exit_status(report)


def _load(args):
    from scenes.scenario import load_scenario
    sc = load_scenario(args.scenario)
    res = getattr(args, "resolution", None)
    return sc.with_overrides(frames=args.frames, seed=args.seed, spp=args.spp, resolution=res)


def _summary(ds) -> str:
    n = ds.manifest.get("noise") or {}
    lines = [f"dataset {ds.root}: {len(ds)} frames, {ds.microscope.camera.width}x"
             f"{ds.microscope.camera.height} px, {ds.microscope.um_per_px:.4f} um/px"]
    if n:
        lines.append(
            "noise (fraction of background): Monte Carlo {mo:.4f} on the object, {mb:.4f} on the "
            "background; camera shot {cs:.4f}, read {cr:.4f}; floor set by the {who}".format(
                mo=n.get("mc_noise_object") or float("nan"), mb=n.get("mc_noise_background") or float("nan"),
                cs=n.get("camera_shot_noise_background") or float("nan"),
                cr=n.get("camera_read_noise") or float("nan"), who=n.get("noise_floor_set_by")))
    extra = ds.manifest.get("extra") or {}
    if extra.get("render_seconds") is not None and extra.get("frames_rendered"):
        s = extra["render_seconds"] / extra["frames_rendered"]
        lines.append(f"render: {extra['frames_rendered']} frames in {extra['render_seconds']:.1f} s "
                     f"({s:.2f} s/frame, {extra.get('workers')} workers)")
    return "\n".join(lines)


def _cmd_render(args) -> int:
    from simbench.render import render_dataset
    sc = _load(args).with_overrides(engine=args.engine, wave_directions=args.directions)
    ds = render_dataset(sc, args.out, workers=args.workers, progress=not args.quiet,
                        noise_check=not args.no_noise_check, dask=args.dask)
    print(_summary(ds))
    return 0


def _cmd_run(name: str, out: Path, cache: Path, workers) -> int:
    from simbench.experiments import run_experiment
    report = run_experiment(name, out=out, cache=cache, workers=workers)
    print(f"report: {report}")
    return 0


def _options(text: str) -> dict:
    from scenes.errors import ConfigError
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError("--options", text, f"not JSON: {exc}") from exc
    if not isinstance(d, dict):
        raise ConfigError("--options", text, "must be a JSON object")
    return d


def _dataset(path: Path, what: str):
    from simbench.dataset import Dataset
    if not Path(path).exists():
        raise FileNotFoundError(f"{what} {path}: no such dataset directory")
    return Dataset(path)


def _cmd_calibrate(args) -> int:
    from estimators.protocol import load_estimator
    from simbench import harness
    est = load_estimator(args.estimator, **_options(args.options))
    cal = _dataset(args.calibration, "--calibration")
    info = est.calibrate(harness.calibration_run(cal, harness.simulate_clicks(cal, 0, seed=1)))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "calibration.json").write_text(json.dumps(info, indent=1, default=float))
    print(f"calibration: {args.out / 'calibration.json'}")
    return 0


def _cmd_track(args) -> int:
    from simbench import harness
    ds = _dataset(args.dataset, "--dataset")
    cal = _dataset(args.calibration, "--calibration") if args.calibration else None
    from estimators.protocol import NotCalibrated
    from scenes.errors import ConfigError
    try:
        r = harness.track(args.estimator, ds, cal, estimator_options=_options(args.options),
                          click_sigma_px=args.click_sigma, seed=args.seed, progress=True)
    except NotCalibrated as exc:
        raise ConfigError("--calibration", None, f"{args.estimator} needs a calibration ({exc}): "
                          "give --calibration CALIBRATION_DATASET") from None
    p = _write_run(r, args.out)
    print(f"estimates: {p} ({_valid_line(r)})")
    return 0


def _valid_line(r) -> str:
    from simbench.harness import invalid_summary
    bad = invalid_summary(r)
    return f"{int(r.valid.sum())} of {len(r.valid)} frames valid" + (f"; {bad}" if bad else "")


def _write_run(result, out: Path) -> Path:
    """estimates.csv and calibration.json of a track run in ``out``; the csv's path."""
    from simbench import harness
    out.mkdir(parents=True, exist_ok=True)
    p = harness.write_estimates(result, out / "estimates.csv")
    (out / "calibration.json").write_text(json.dumps(result.calibration, indent=1, default=float))
    return p


def _cmd_track_frames(args) -> int:
    from estimators.protocol import CalibrationRun
    from scenes.errors import ConfigError
    from scenes.scenario import load_scenario
    from simbench import external
    sc = load_scenario(args.scenario)
    mic, model = sc.microscope, sc.model
    frames = external.load_frames(args.frames)
    clicks = external.load_clicks(args.clicks, model)
    cal = None
    given = [a is not None for a in (args.calibration_frames, args.calibration_stage)]
    if any(given) and not all(given):
        raise ConfigError("--calibration-frames/--calibration-stage",
                          str(args.calibration_frames or args.calibration_stage),
                          "a calibration run needs both its frames and its stage log")
    if all(given):
        cf = external.load_frames(args.calibration_frames)
        cal = CalibrationRun(frames=cf, stage_z=external.load_stage_log(args.calibration_stage, len(cf)),
                             microscope=mic, model=model,
                             clicks=(external.load_clicks(args.calibration_clicks, model)
                                     if args.calibration_clicks else None))
    log = external.load_stage_log(args.stage_log, len(frames)) if args.stage_log else None
    start = args.stage_z if args.stage_z is not None else (float(log[0]) if log is not None else None)
    r = external.track_frames(args.estimator, frames, mic, model, clicks, stage_z=start,
                              calibration=cal, estimator_options=_options(args.options),
                              progress=True)
    p = _write_run(r, args.out)
    from simbench.plots import estimates_figure
    fig = estimates_figure(args.out / "estimates.png", r, title=f"{args.estimator} on {args.frames.name}",
                           stage_z=log)
    print(f"estimates: {p} ({_valid_line(r)}); figure: {fig}")
    return 0


def _cmd_score(args) -> int:
    from simbench import harness
    ds = _dataset(args.dataset, "--dataset")
    r = harness.read_estimates(args.estimates, n_frames=len(ds))
    s = harness.score(r, ds, args.out, period_frames=args.period_frames)
    d = s.get("depth") or {}
    if d:
        print(f"depth RMSE {d.get('rmse')} um over {d.get('n_valid')} valid frames")
    print(f"scores: {args.out / 'scores.json'}")
    return 0


def _cmd_info(args) -> int:
    from simbench.dataset import Dataset
    ds = Dataset(args.dataset)
    bad = ds.verify()
    print(_summary(ds))
    print(f"checksums: {'all frames match' if not bad else f'{len(bad)} frames FAIL: {bad[:10]}'}")
    return 0 if not bad else 1


def _debug() -> bool:
    import os
    return bool(os.environ.get("SIMBENCH_DEBUG"))


def _dispatch(args) -> int:
    if args.command == "render":
        return _cmd_render(args)
    if args.command == "main":
        return _cmd_run("smoke", args.out, args.cache, args.workers)
    if args.command == "run":
        return _cmd_run(args.experiment, args.out, args.cache, args.workers)
    if args.command == "calibrate":
        return _cmd_calibrate(args)
    if args.command == "track":
        return _cmd_track(args)
    if args.command == "score":
        return _cmd_score(args)
    if args.command == "track-frames":
        return _cmd_track_frames(args)
    if args.command == "report":
        from simbench.experiments import report_run
        print(f"report: {report_run(args.run_dir, _dataset(args.dataset, '--dataset'))}")
        return 0
    if args.command == "ablate":
        from simbench.ablation import run_ablation
        path = run_ablation(args.spec, out=args.out, cache=args.cache, workers=args.workers,
                            click_seeds=args.click_seeds)
        print(f"ablation: {path}")
        return 0
    if args.command == "experiments":
        from simbench.experiments import EXPERIMENTS
        print("named experiments (simbench run NAME): name, then what it renders, runs and scores")
        for name, ex in sorted(EXPERIMENTS.items()):
            print(f"{name:20s} {ex.description}")
        return 0
    if args.command == "info":
        return _cmd_info(args)
    if args.command == "baseline":
        return _cmd_baseline(args)
    if args.command == "regress":
        return _cmd_regress(args)
    if args.command == "robust":
        from simbench.robustness import load_robustness, run_robustness
        path = run_robustness(load_robustness(args.spec), estimators=args.estimator, out=args.out,
                              cache=args.cache, workers=args.workers, progress=True)
        print(f"robustness: {path}")
        return 0
    if args.command == "suites":
        from simbench.regression import list_suites, load_suite
        print("shipped regression suites (a SUITE argument of baseline and regress): name, then "
              "description")
        for name in list_suites():
            print(f"{name:10s} {load_suite(name).description}")
        return 0
    if args.command == "presets":
        from scenes.scenario import list_presets, preset_path
        import tomllib
        print("bundled scenario presets (a SCENARIO argument of render): name, then description")
        for name in list_presets():
            d = tomllib.loads(preset_path(name).read_text())
            print(f"{name:24s} {d.get('description', '')}")
        return 0
    return 1


#: exit status of bad input (argparse's own for bad options too)
EXIT_BAD_INPUT = 2


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status.

    Bad input (a :class:`scenes.errors.ConfigError`, a dataset, backend, file or
    import error) ends with one line on stderr and status 2, never a
    traceback; Ctrl-C with one line saying how far the command got and
    status 130. ``SIMBENCH_DEBUG=1`` re-raises instead, with the traceback.
    Anything else is a bug: one line saying so, status 1.
    """
    args = build_parser().parse_args(argv)
    from scenes.errors import ConfigError
    from simbench.backend import BackendError
    from simbench.dataset import DatasetError
    from simbench.interrupt import EXIT_INTERRUPTED
    expected = (ConfigError, BackendError, DatasetError, FileNotFoundError, ImportError,
                AttributeError, TypeError, NotADirectoryError, PermissionError, IsADirectoryError)
    try:
        return _dispatch(args)
    except KeyboardInterrupt as exc:
        if _debug():
            raise
        print(f"simbench: {exc or 'stopped (Ctrl-C)'}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except expected as exc:
        if _debug():
            raise
        print(f"simbench: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # a bug: still one line, the traceback on request
        if _debug():
            raise
        print(f"simbench: internal error: {type(exc).__name__}: {' '.join(str(exc).split())[:300]} "
              "(rerun with SIMBENCH_DEBUG=1 for the traceback, and report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
