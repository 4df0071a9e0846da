"""Named experiments end to end and the CLI's harness commands, on tiny renders."""
import json

import numpy as np
import pytest

pytest.importorskip("mitsuba")
from simbench import experiments as E  # noqa: E402
from simbench.cli import main  # noqa: E402

SMALL = {"camera": {"width": 96, "height": 72}, "optics": {"magnification": 20.0},
         "render": {"spp": 16, "camera_noise": False}}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    E.EXPERIMENTS["tiny"] = E.Experiment(
        name="tiny", description="tiny global experiment", estimator="estimators.paper:GlobalDepthEstimator",
        calibration={"preset": "calibration", "frames": 27, **SMALL},
        sequence={"preset": "global-triangle", "frames": 12, **SMALL}, floors={"depth_rmse_um": 0.5},
        click_seeds=2, render_seeds=2)
    try:
        report = E.run_experiment("tiny", out=root / "results", cache=root / "cache", workers=1,
                                  progress=False)
    finally:
        E.EXPERIMENTS.pop("tiny")
    return root, report


@pytest.mark.slow
def test_experiment_writes_report_scores_and_figures(tiny_run):
    """Plumbing: every file is written and every figure is shown in the report."""
    root, report = tiny_run
    out = report.parent
    text = report.read_text()
    assert "# Experiment `tiny`" in text and "RMSE" in text
    for f in ("scores.json", "errors.json", "estimates.csv", "calibration.json", "runs.csv"):
        assert (out / f).is_file(), f
    for f in ("fig1_calibration.png", "fig2_global_model.png", "fig6_trajectory.png",
              "fig_runs.png"):
        assert (out / f).is_file() and f"]({f})" in text, f
    s = json.loads((out / "scores.json").read_text())
    assert s["depth"]["n_frames"] == 12
    # the trajectory is centred inside the calibration's invertible range
    assert '"center": ' in text


@pytest.mark.slow
def test_headline_is_the_median_over_every_run_and_a_floor_needs_them_all(tiny_run):
    """2 render seeds x 2 click seeds: the headline's median, min and max are those of the
    four runs' own scores (runs.csv), the floor is met only if all four meet it, and the
    first run is the one whose scores.json was written."""
    import csv
    root, report = tiny_run
    out = report.parent
    s = json.loads((out / "scores.json").read_text())
    runs = s["runs"]
    assert runs["n_runs"] == 4 and [r["run"] for r in runs["runs"]] == ["r0-c0", "r0-c1", "r1-c0",
                                                                         "r1-c1"]
    vals = [r["depth_rmse_um"] for r in runs["runs"]]
    m = runs["metrics"]["depth_rmse_um"]
    assert m["median"] == pytest.approx(np.median(vals)) and m["max"] == max(vals)
    assert runs["floors"]["depth_rmse_um"]["met"] == all(v < 0.5 for v in vals)
    assert runs["floors"]["depth_rmse_um"]["runs_met"] == sum(v < 0.5 for v in vals)
    assert s["depth"]["rmse"] == pytest.approx(vals[0])
    # the render seeds are other frames: another calibration, another sequence
    seeds = {(r["render_seed"], r["calibration_dataset"], r["sequence_dataset"]) for r in runs["runs"]}
    assert len(seeds) == 2
    with open(out / "runs.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [float(r["depth_rmse_um"]) for r in table] == pytest.approx(vals, rel=1e-5)
    assert f"Headline over 4 runs" in report.read_text()


@pytest.mark.slow
def test_experiment_reuses_its_cached_datasets(tiny_run):
    root, _ = tiny_run
    dirs = sorted(p.name for p in (root / "cache" / "datasets").iterdir())
    assert len(dirs) == 4 and all("-" in d for d in dirs)      # 2 render seeds x (cal, seq)
    from simbench.dataset import Dataset
    for d in dirs:
        ds = Dataset(root / "cache" / "datasets" / d)
        assert ds.is_complete
        assert ds.manifest["renderer"]["code"] and ds.manifest["renderer"]["variant"]


@pytest.mark.slow
def test_cli_track_then_score(tiny_run, tmp_path, capsys):
    root, _ = tiny_run
    from simbench.dataset import Dataset
    dirs = sorted((root / "cache" / "datasets").iterdir())
    first = [d for d in dirs if Dataset(d).manifest["seed"] < E.RENDER_SEED_STRIDE]   # render seed 0
    cal = next(d for d in first if d.name.startswith("calibration-"))
    seq = next(d for d in first if d.name.startswith("global-triangle-"))
    assert main(["track", "--estimator", "estimators.paper:GlobalDepthEstimator", "--dataset", str(seq),
                 "--calibration", str(cal), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "estimates.csv").is_file()
    assert main(["score", "--estimates", str(tmp_path / "estimates.csv"), "--dataset", str(seq),
                 "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "scores.json").read_text())
    assert np.isfinite(s["depth"]["rmse"])
    assert main(["calibrate", "--estimator", "estimators.paper:GlobalDepthEstimator",
                 "--calibration", str(cal), "--out", str(tmp_path / "c")]) == 0
    assert "z_s" in json.dumps(json.loads((tmp_path / "c" / "calibration.json").read_text()))
    assert main(["report", str(tmp_path), "--dataset", str(seq)]) == 0
    text = (tmp_path / "report.md").read_text()
    assert "Stage-z RMSE" in text and (tmp_path / "trajectory.png").is_file()


def test_cli_bad_input_is_one_line_and_nonzero(tmp_path, capsys):
    assert main(["run", "no-such-experiment"]) == 2
    assert "unknown; known:" in capsys.readouterr().err
    assert main(["track", "--estimator", "nope:Thing", "--dataset", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert main(["score", "--estimates", str(tmp_path / "x.csv"), "--dataset", str(tmp_path / "none"),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no such dataset directory" in err
    assert main(["track", "--estimator", "estimators.paper:GlobalDepthEstimator", "--options", "[1]",
                 "--dataset", str(tmp_path), "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_a_tracker_experiment_draws_what_the_tracker_recorded(tmp_path, monkeypatch):
    """Plumbing: the tracker's figures (fig8's contour, the contour offset's lookup stages)
    come from its own per-frame record, not from the figure code running its stages again:
    with the contour extraction broken after tracking, the figures are still drawn, with
    the very contour and stages the tracker recorded."""
    from simbench import plots
    E.EXPERIMENTS["tiny-tracker"] = E.Experiment(
        name="tiny-tracker", description="tiny tracker experiment", estimator="estimators.tracker:PaperTracker",
        calibration=E.merge_tables(E.EXPERIMENTS["orientation"].calibration, {"frames": 27, **SMALL}),
        sequence={"preset": "local-sine-tilted", "frames": 8, **SMALL}, click_seeds=1, render_seeds=1)
    import estimators.pose as pose

    def broken(*a, **k):
        raise AssertionError("the figure code extracted a contour again")
    real_run, results, drawn = E.scored_run, [], {}

    def run_then_break(*a, **k):
        out = real_run(*a, **k)
        results.append(out[0])
        monkeypatch.setattr(pose, "extract_contour", broken)
        return out

    def spy(name):
        real = getattr(plots, name)

        def draw(*a, **k):
            drawn[name] = (a, k)
            return real(*a, **k)
        monkeypatch.setattr(plots, name, draw)
    monkeypatch.setattr(E, "scored_run", run_then_break)
    spy("template_overlay_figure")
    spy("contour_offset_figure")
    try:
        report = E.run_experiment("tiny-tracker", out=tmp_path / "results", cache=tmp_path / "cache",
                                  workers=1, progress=False)
    finally:
        E.EXPERIMENTS.pop("tiny-tracker")
    text = report.read_text()
    assert (report.parent / "fig8_template.png").is_file() and "](fig8_template.png)" in text
    result = results[0]
    i0 = int(np.flatnonzero(np.isfinite(result.R).all(axis=(1, 2)))[0])
    contour = drawn["template_overlay_figure"][0][2]
    assert contour is not None and np.array_equal(contour, result.extra[i0]["contour"])
    if "contour_offset_figure" in drawn:           # where the tracker calibrated its offset curve
        stages = drawn["contour_offset_figure"][1]["seq_used_stage"]
        want = [e.get("offset_stage", np.nan) if "contour_bias_px" in e else np.nan for e in result.extra]
        np.testing.assert_array_equal(stages, want)
