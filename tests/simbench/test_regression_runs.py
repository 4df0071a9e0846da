"""simbench baseline and regress end to end, on a tiny rendered suite.

The estimator is the stack estimator with planted faults (``shifted_estimator``): a 0.2 um
depth bias and 1 px of extra position noise must be worse, naming the metric and the scene;
removing noise must be better; the same estimator, and the same one on frames perturbed in
their last bits, the same. A baseline of another suite or of other frames is refused.
"""
import json

import pytest

pytest.importorskip("mitsuba")
from simbench.cli import main  # noqa: E402
from simbench.regression import load_suite, read_baseline, regress  # noqa: E402
from simbench.testing import RegressionFound, assert_no_regression  # noqa: E402

from shifted_estimator import Shifted  # noqa: E402

from tiny_suite import TINY  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("regress")
    (root / "tiny.toml").write_text(TINY)
    args = [str(root / "tiny.toml"), "--cache", str(root / "cache")]
    assert main(["baseline", *args, "--estimator", "shifted_estimator:Shifted",
                 "--out", str(root / "base.json")]) == 0
    return root, args


def _verdicts(report):
    return {(r["scene"], r["metric"]): r["verdict"] for r in report["rows"]}


def test_the_same_estimator_twice_is_the_same_and_exits_0(tiny, capsys):
    root, args = tiny
    assert main(["regress", *args, "--baseline", str(root / "base.json"), "--out", str(root / "same")]) == 0
    out = capsys.readouterr().out
    assert "no regression" in out and "**worse**" not in out
    rep = json.loads((root / "same" / "regress.json").read_text())
    assert set(_verdicts(rep).values()) == {"same"}
    assert {"depth_rmse_um", "xy_px", "invalid_fraction"} <= {m for _, m in _verdicts(rep)}
    md = (root / "same" / "regress.md").read_text()
    assert md.startswith("# Regression check on suite `tiny`")
    # the per-frame errors behind the table, drawn and shown
    assert (root / "same" / "regress.png").stat().st_size > 10_000 and "](regress.png)" in md


def test_a_depth_bias_is_worse_naming_metric_and_scene_and_exits_1(tiny, capsys):
    root, args = tiny
    code = main(["regress", *args, "--baseline", str(root / "base.json"), "--estimator",
                 "shifted_estimator:Shifted", "--options", '{"dz": 0.2}', "--out", str(root / "dz")])
    assert code == 1
    assert "| flat | depth_rmse_um |" in capsys.readouterr().out
    rep = json.loads((root / "dz" / "regress.json").read_text())
    v = _verdicts(rep)
    assert v[("flat", "depth_rmse_um")] == "worse" and v[("flat", "xy_px")] == "same"


def test_extra_position_noise_is_worse_in_xy(tiny):
    root, _ = tiny
    suite = load_suite(root / "tiny.toml")
    rep = regress(Shifted, suite, root / "base.json", options={"sigma_uv": 1.0}, cache=root / "cache")
    v = _verdicts(rep)
    assert v[("flat", "xy_px")] == "worse" and v[("flat", "depth_rmse_um")] == "same"
    with pytest.raises(RegressionFound, match=r"\| flat \| xy_px \|"):
        assert_no_regression(Shifted, suite, root / "base.json", options={"sigma_uv": 1.0},
                             cache=root / "cache")


def test_a_better_setting_is_better(tiny):
    """The baseline of a noisier setting (0.3 um of noise on z); the plain estimator beats it."""
    root, _ = tiny
    suite = load_suite(root / "tiny.toml")
    from simbench.regression import record, write_baseline
    noisy = write_baseline(record(Shifted, suite, options={"sigma_z": 0.3}, cache=root / "cache"),
                           root / "noisy.json")
    rep = assert_no_regression(Shifted, suite, noisy, cache=root / "cache")
    assert _verdicts(rep)[("flat", "depth_rmse_um")] == "better"


def test_frames_differing_in_their_last_bits_are_the_same(tiny):
    """Every pixel times (1 + 1e-6 N(0, 1)): float32 frames rendered on another CPU differ by
    about this much. Every metric stays the same."""
    root, _ = tiny
    rep = regress(Shifted, load_suite(root / "tiny.toml"), root / "base.json",
                  options={"frame_eps": 1e-6}, cache=root / "cache")
    assert set(_verdicts(rep).values()) == {"same"}


def test_a_baseline_of_another_suite_or_other_frames_is_refused_in_one_line(tiny, capsys):
    root, args = tiny
    other = root / "other.toml"
    other.write_text(TINY.replace('name = "tiny"', 'name = "other"'))
    assert main(["regress", str(other), "--cache", str(root / "cache"), "--baseline",
                 str(root / "base.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "recorded on suite 'tiny', not 'other'" in err
    # the same suite, but the baseline's frames came from another renderer
    d = json.loads((root / "base.json").read_text())
    d["scenes"]["flat"]["sequence_dataset"] = "global-triangle-000000000000"
    (root / "stale.json").write_text(json.dumps(d))
    assert main(["regress", *args, "--baseline", str(root / "stale.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "global-triangle-000000000000" in err
    assert "record a new baseline" in err
    # the check comes before any run: the baseline file is read, nothing is written
    assert read_baseline(root / "stale.json", load_suite(root / "tiny.toml"))["suite"] == "tiny"


def test_the_baselines_per_frame_series_agree_with_its_scores(tiny):
    """What a regression compares is what the scores say: per run, the RMSE of the recorded
    depth and position errors is the headline RMSE, and the mean of the invalid flags the
    invalid share (both computed by simbench.metrics from the same estimates; 1e-6 relative:
    the baseline keeps 9 significant digits)."""
    import numpy as np
    root, _ = tiny
    b = read_baseline(root / "base.json", load_suite(root / "tiny.toml"))
    rec = b["scenes"]["flat"]
    for r, head in enumerate(rec["headlines"]):
        for key in ("depth_rmse_um", "xy_px"):
            e = rec["errors"][key][r]
            assert np.sqrt(np.nanmean(e ** 2)) == pytest.approx(head[key], rel=1e-6)
        assert rec["errors"]["invalid_fraction"][r].mean() == pytest.approx(head["invalid_fraction"], abs=1e-9)
    assert rec["n_frames"] == 40 and rec["errors"]["depth_rmse_um"].shape == (2, 40)
