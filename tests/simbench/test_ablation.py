"""Ablation grids: spec validation, a tiny grid end to end."""
import csv

import pytest

pytest.importorskip("mitsuba")
from scenes.errors import ConfigError  # noqa: E402
from simbench import experiments as E  # noqa: E402
from simbench.ablation import load_spec, run_ablation  # noqa: E402

SMALL = {"camera": {"width": 96, "height": 72}, "optics": {"magnification": 20.0},
         "render": {"spp": 16, "camera_noise": False}}


def write(tmp_path, text):
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


def test_spec_validation(tmp_path):
    with pytest.raises(ConfigError, match="experiment"):
        load_spec(write(tmp_path, 'name = "x"\nexperiment = "nope"\n[grid]\n"estimator.window" = [9]\n'))
    with pytest.raises(ConfigError, match="grid.window"):
        load_spec(write(tmp_path, 'name = "x"\nexperiment = "local"\n[grid]\nwindow = [9]\n'))
    with pytest.raises(ConfigError, match="colour"):
        load_spec(write(tmp_path, 'name = "x"\nexperiment = "local"\ncolour = 1\n[grid]\n"estimator.window" = [9]\n'))
    with pytest.raises(ConfigError, match="unknown metric"):
        load_spec(write(tmp_path, 'name = "x"\nexperiment = "local"\nmetric = "accuracy"\n[grid]\n"estimator.window" = [9]\n'))
    s = load_spec(write(tmp_path, 'name = "x"\nexperiment = "local"\n[grid]\n"estimator.focus" = "all"\n'))
    assert len(s["axes"]["estimator.focus"]) >= 28


@pytest.mark.slow
def test_plumbing_tiny_grid_end_to_end(tmp_path):
    E.EXPERIMENTS["tiny-global"] = E.Experiment(
        name="tiny-global", description="", estimator="estimators.paper:GlobalDepthEstimator",
        calibration={"preset": "calibration", "frames": 27, **SMALL},
        sequence={"preset": "global-triangle", "frames": 8, **SMALL})
    try:
        spec = write(tmp_path, 'name = "g"\nexperiment = "tiny-global"\nmetric = "depth.rmse"\n[grid]\n'
                               '"estimator.focus" = ["GDER", "GLVN", "NOPE"]\n"scenario.render.spp" = [4, 16]\n')
        md = run_ablation(spec, out=tmp_path / "out", cache=tmp_path / "cache", workers=2, progress=False,
                          click_seeds=2)
    finally:
        E.EXPERIMENTS.pop("tiny-global")
    rows = list(csv.DictReader(open(md.parent / "ablation.csv")))
    assert len(rows) == 6
    bad = [r for r in rows if r["estimator.focus"] == "NOPE"]
    assert all("unknown focus measure" in r["error"] for r in bad)
    good = {(r["estimator.focus"], r["scenario.render.spp"]): float(r["depth.rmse"])
            for r in rows if r["estimator.focus"] != "NOPE" and r["depth.rmse"]}
    assert len(good) == 4, rows
    for r in rows:                       # each setting ran once per click seed; the median sits in its range
        if r["depth.rmse"]:
            assert r["runs"] == "2" and float(r["min"]) <= float(r["depth.rmse"]) <= float(r["max"])
    assert "median over 2 runs" in md.read_text()
    # each axis reached its target: another focus measure, another render, another score
    assert good[("GDER", "4")] != good[("GLVN", "4")] and good[("GDER", "16")] != good[("GLVN", "16")]
    assert good[("GDER", "4")] != good[("GDER", "16")]
    assert (md.parent / "ablation_heatmap.png").is_file()
    assert "heat map" in md.read_text()


def test_nested_scenario_axis_sets_a_nested_key():
    """A scenario axis reaches tables inside tables (integrator options, say),
    and a path through a value is a clear error."""
    from simbench.experiments import with_dotted as _with
    base = {"preset": "smoke", "render": {"spp": 16}}
    out = _with(base, "render.integrator_options.split_min_r", 0.3)
    assert out["render"] == {"spp": 16, "integrator_options": {"split_min_r": 0.3}}
    assert base == {"preset": "smoke", "render": {"spp": 16}}            # a copy
    assert _with(base, "frames", 7)["frames"] == 7
    with pytest.raises(ConfigError, match="render.spp"):
        _with(base, "render.spp.x", 1)
    # the scenario accepts what the axis made
    sc = E.scenario_from_spec(_with({"preset": "calibration"}, "render.integrator_options.split_min_r", 0.3))
    assert sc.to_dict()["render"]["integrator_options"]["split_min_r"] == 0.3


def test_overrides_merge_tables_at_every_depth():
    """An override of one integrator option keeps a preset's others (and its render table)."""
    from simbench.experiments import merge_tables as _merge
    base = {"render": {"spp": 48, "integrator_options": {"rings": 96, "pilot_stride": 16}}, "seed": 1}
    out = _merge(base, {"render": {"integrator_options": {"rings": 128}}, "seed": 2})
    assert out == {"render": {"spp": 48, "integrator_options": {"rings": 128, "pilot_stride": 16}},
                   "seed": 2}
    assert base["render"]["integrator_options"]["rings"] == 96          # not modified


def test_spread_is_the_median_and_range_and_refuses_a_missing_run():
    from simbench.ablation import _spread
    assert _spread([0.3, 0.1, 0.2, 0.5]) == (0.25, 0.1, 0.5)
    assert _spread([0.2, None]) == (None, None, None)       # a seed with no value: no median of the rest
    assert _spread([0.2, float("nan")]) == (None, None, None)
    assert _spread([]) == (None, None, None)
