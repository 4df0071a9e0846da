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
- ``smoke``: the same at 320x240 and few frames: the README's main job.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError
from scenes.scenario import Scenario, load_scenario, scenario_from_dict

__all__ = ["EXPERIMENTS", "Experiment", "run_experiment", "cached_dataset", "list_experiments"]


def cached_dataset(scenario: Scenario, cache: Path, workers: int | None = None, progress: bool = True):
    """The dataset of ``scenario`` from the cache, rendered (or resumed) if needed."""
    from .dataset import Dataset, scenario_sha256
    from .render import render_dataset
    key = scenario_sha256(scenario.to_dict())[:12]
    root = Path(cache) / "datasets" / f"{scenario.name}-{key}"
    if (root / "manifest.json").is_file():
        try:
            ds = Dataset(root)
            if ds.is_complete and not ds.verify():
                return ds
        except Exception:
            pass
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


def _scenario(spec: dict) -> Scenario:
    spec = dict(spec)
    if "preset" in spec:
        sc = load_scenario(spec.pop("preset"))
        src = {**sc.source}
        for k, v in spec.items():
            if isinstance(v, dict) and isinstance(src.get(k), dict):
                src[k] = {**src[k], **v}
            else:
                src[k] = v
        return scenario_from_dict(src, base_dir=sc.base_dir)
    return scenario_from_dict(spec)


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
    "smoke": Experiment(
        name="smoke",
        description="The global experiment in miniature (320x240, few frames): the README's main job.",
        estimator="estimators.paper:GlobalDepthEstimator",
        calibration={"preset": "calibration", "frames": 53, **_SMALL, "render": {"spp": 16}},
        sequence={"preset": "global-triangle", "frames": 40, "fps": 8.0, **_SMALL, "render": {"spp": 16}},
        floors={"depth_rmse_um": 0.5}),
}


def list_experiments() -> list[str]:
    return sorted(EXPERIMENTS)


def _centre_sequence_on(spec: dict, z_centre: float) -> dict:
    """Centre the sequence's stage program on ``z_centre`` (rounded to 0.1 um)."""
    spec = dict(spec)
    stage = dict(spec.get("stage") or load_scenario(spec["preset"]).stage)
    stage["center"] = round(float(z_centre), 1)
    spec["stage"] = stage
    return spec


def run_experiment(name: str, out: str | Path = "results", cache: str | Path = "cache",
                   workers: int | None = None, progress: bool = True, seed: int = 0) -> Path:
    """Run experiment ``name`` end to end; returns the path of its report."""
    if name not in EXPERIMENTS:
        raise ConfigError("experiment", name, f"unknown; known: {', '.join(list_experiments())}")
    ex = EXPERIMENTS[name]
    from . import harness, plots
    from .dataset import Dataset  # noqa: F401
    from estimators.protocol import load_estimator
    outdir = Path(out) / name
    outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cal_sc = _scenario(ex.calibration)
    cal_ds = cached_dataset(cal_sc, Path(cache), workers, progress)
    est = load_estimator(ex.estimator, **ex.estimator_options)
    cal_clicks = harness.simulate_clicks(cal_ds, 0, seed=seed + 1)
    cal_info = est.calibrate(harness.calibration_run(cal_ds, cal_clicks))
    seq_spec = ex.sequence
    cal = getattr(est, "calibration", None)
    if cal is not None and hasattr(cal, "monotone_range"):
        # the experimenter places the trajectory inside the range the calibration inverts
        lo, hi = cal.monotone_range
        seq_spec = _centre_sequence_on(seq_spec, 0.5 * (lo + hi))
    seq_sc = _scenario(seq_spec)
    seq_ds = cached_dataset(seq_sc, Path(cache), workers, progress)
    result = harness.track(est, seq_ds, calibration=None, seed=seed, progress=progress)
    result.calibration = cal_info
    harness.write_estimates(result, outdir / "estimates.csv")
    period = None
    st = seq_sc.stage
    if st.get("kind") in ("sine", "triangle"):
        period = st["period_s"] * seq_sc.fps
    scores = harness.score(result, seq_ds, outdir, period_frames=period)
    (outdir / "calibration.json").write_text(json.dumps(cal_info, indent=1, default=float))
    figs = _figures(ex, est, cal_ds, cal_info, seq_ds, result, outdir, plots)
    report = _report(ex, cal_sc, seq_sc, cal_ds, seq_ds, scores, figs, outdir,
                     time.perf_counter() - t0)
    return report


def _figures(ex, est, cal_ds, cal_info, seq_ds, result, outdir, plots) -> list[tuple[str, str]]:
    figs = []
    z_cal = np.asarray(cal_ds.stage_log.stage_z, float)
    if "phi" in cal_info:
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
    if np.isfinite(result.stage_z).any():
        p = plots.trajectory_figure(outdir / "fig6_trajectory.png", gt.stage_z, result.stage_z,
                                    "stage z (um)", "Reconstructed (blue) and ground-truth (orange) "
                                    "stage trajectory (cf. paper Fig. 6)", valid=result.valid)
        figs.append((p.name, "Reconstructed against ground-truth trajectory, error below (paper Fig. 6)."))
    return figs


def result_extra_phi(result):
    """Per-frame sharpness recorded by the estimator in its estimates (if any)."""
    ex = result.extra or []
    return [float(e.get("phi", np.nan)) for e in ex] if any("phi" in e for e in ex) else []


def _fmt(x, unit="", nd=3):
    return "n/a" if x is None else f"{x:.{nd}f}{unit}"


def _report(ex, cal_sc, seq_sc, cal_ds, seq_ds, scores, figs, outdir, seconds) -> Path:
    m = seq_sc.microscope
    d = scores.get("depth", {})
    lines = [f"# Experiment `{ex.name}`", "", ex.description, "",
             f"Estimator: `{ex.estimator}`. Calibration dataset: `{cal_sc.name}` ({cal_sc.frames} frames), "
             f"sequence: `{seq_sc.name}` ({seq_sc.frames} frames, stage program {json.dumps(seq_sc.stage)}). "
             f"Images {m.camera.width}x{m.camera.height} px at {m.um_per_px:.4f} um/px, NA "
             f"{m.optics.na_objective}, condenser NA {m.optics.na_condenser}, {seq_sc.render.spp} spp "
             f"({seq_sc.render.integrator}), camera noise {'on' if seq_sc.render.camera_noise else 'off'}. "
             f"Run time {seconds:.0f} s.", "", "## Scores", ""]
    if d:
        lines += ["| depth (stage z) | value |", "|---|---:|",
                  f"| RMSE | {_fmt(d.get('rmse'), ' um')} |", f"| MAE | {_fmt(d.get('mae'), ' um')} |",
                  f"| max abs | {_fmt(d.get('max_abs'), ' um')} |", f"| bias | {_fmt(d.get('bias'), ' um')} |",
                  f"| invalid frames | {d.get('n_invalid')} of {d.get('n_frames')} |", ""]
        cyc = d.get("per_cycle") or scores.get("depth_per_cycle")
        if isinstance(cyc, dict) and cyc.get("cycles"):
            lines += ["Per period of the trajectory: " + ", ".join(
                f"cycle {c.get('cycle')}: RMSE {_fmt(c.get('rmse'), ' um')}" for c in cyc["cycles"]), ""]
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
    lines += ["## Against the paper and the floors", ""]
    for key, floor in ex.floors.items():
        if key == "depth_rmse_um":
            v = d.get("rmse")
            ok = v is not None and v < floor
            lines.append(f"- Global depth RMSE {_fmt(v, ' um')} against the floor {floor} um: "
                         f"**{'met' if ok else 'not met'}**.")
    lines += [""] + _assessment(ex, scores, noise) + ["", "## Figures", ""]
    for fname, cap in figs:
        lines += [f"![{cap}]({fname})", "", f"*{cap}*", ""]
    path = Path(outdir) / "report.md"
    path.write_text("\n".join(lines))
    return path


def _assessment(ex, scores, noise) -> list[str]:
    """What matches the paper and what does not, derived from the numbers."""
    out = []
    d = scores.get("depth", {})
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
