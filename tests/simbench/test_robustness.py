"""simbench robust end to end on a tiny rendered suite, and its spec's refusals.

The stack estimator on a flat scene: a 10 % piezo gain error in the calibration scan and
the sequence scales its stage z by 1/1.1 against the truth (0.9 um at the triangle's 9.7
um centre), so the depth RMSE must be worse and the 0.5 um floor must break at 10 %; a
gain error of 0.1 % (0.01 um) must not break it. The frames of the clean scene are those
of simbench regress (same suite, same cache keys).
"""
import json

import pytest

from scenes.errors import ConfigError
from simbench.robustness import Perturbation, load_robustness, perturbed_suite, robustness_from_dict

from tiny_suite import TINY


SPEC = """
name = "tiny-gain"
description = "the piezo's gain"
suite = "tiny.toml"
estimators = ["estimators.stack:StackEstimator"]
[[perturbation]]
name = "piezo gain"
knob = "faults.stage.gain_error_pct"
values = [0.1, 10.0]
calibrated = true
"""


@pytest.fixture()
def spec_dir(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / "spec.toml").write_text(SPEC)
    return tmp_path


def test_a_perturbation_reaches_the_sequence_and_where_calibrated_the_scan(spec_dir):
    spec = load_robustness(spec_dir / "spec.toml")
    p = Perturbation("flicker", "faults.lamp.flicker_pct", (3.0,), calibrated=False)
    s = perturbed_suite(spec.suite, p, 3.0).scenes[0]
    assert s.sequence["faults"] == {"lamp": {"flicker_pct": 3.0}} and "faults" not in s.calibration
    assert s.sequence["stage"] == {"center": 8.8}               # the rest of the scene kept
    q = Perturbation("gain", "faults.stage.gain_error_pct", (1.0,), calibrated=True)
    s = perturbed_suite(spec.suite, q, 1.0).scenes[0]
    assert s.calibration["faults"] == s.sequence["faults"] == {"stage": {"gain_error_pct": 1.0}}
    # a fault of two knobs: the one varied and the one held, both set
    r = Perturbation("striations", "faults.part.striation_depth_um", (0.1,), calibrated=False,
                     fixed=(("faults.part.striation_step_um", 0.2),))
    s = perturbed_suite(spec.suite, r, 0.1).scenes[0]
    assert s.sequence["faults"] == {"part": {"striation_depth_um": 0.1, "striation_step_um": 0.2}}


@pytest.mark.parametrize("edit,field", [
    ({"knob": "faults.stage.gain"}, "faults.stage.gain"),            # no such knob: named
    ({"values": [10.0, 0.1]}, "values"),                               # not nearest first
    ({"values": [0.0, 1.0]}, "values"),                                # the clean value itself
    ({"calibrated": "yes"}, "calibrated"),
    ({"fixed": {"faults.stage.gain_error_pct": 1.0}}, "fixed.faults.stage.gain_error_pct"),   # the knob
    ({"fixed": {"faults.stage.creep_um": "x"}}, "fixed.faults.stage.creep_um"),
    ({"fixed": {"faults": {"stage": {"creep_pct": 1.0}}}}, "fixed.faults"),        # unquoted key
    ({"fixed": {"faults.stage.creep_pct": 1.0}}, "fixed"),                 # acts on its own
    ({"colour": 1}, "colour")])
def test_a_bad_perturbation_is_named_before_any_run(spec_dir, edit, field):
    d = {"name": "x", "suite": str(spec_dir / "tiny.toml"), "estimators": ["estimators.stack:StackEstimator"],
         "perturbation": [{"name": "p", "knob": "faults.stage.gain_error_pct", "values": [1.0],
                           "calibrated": True, **edit}]}
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        robustness_from_dict(d)


def test_robust_finds_the_gain_error_and_where_the_floor_breaks(spec_dir):
    pytest.importorskip("mitsuba")
    from simbench.cli import main
    out = spec_dir / "out"
    assert main(["robust", str(spec_dir / "spec.toml"), "--cache", str(spec_dir / "cache"),
                 "--out", str(out)]) == 0
    body = json.loads((out / "tiny-gain" / "robustness.json").read_text())
    ch = {(r["value"], r["metric"]): r for r in body["changes"] if r["scene"] == "flat"}
    assert ch[(10.0, "depth_rmse_um")]["verdict"] == "worse"
    assert ch[(0.1, "depth_rmse_um")]["verdict"] == "same"
    (b,) = [b for b in body["floor_breaks"] if b["floor"] == "depth_rmse_um"]
    assert b["clean_met"] and b["breaks_at"] == 10.0
    md = (out / "tiny-gain" / "robustness.md").read_text()
    assert "| StackEstimator | flat | depth_rmse_um < 0.5 | breaks at 10 |" in md
    assert "](robustness_flat.png)" in md and (out / "tiny-gain" / "robustness_flat.png").stat().st_size > 10_000


def test_the_shipped_specs_load_and_name_twelve_kinds_of_fault_or_more():
    """Each shipped spec's every knob is tried on every scene when it loads (a scenario
    built for each magnitude, nothing rendered): a knob the schema lost fails here."""
    from simbench.robustness import list_robustness
    assert {"default", "quick"} <= set(list_robustness())
    for name in list_robustness():
        spec = load_robustness(name)
        assert len({p.knob for p in spec.perturbations}) >= 12
        assert all(len(p.values) == 3 for p in spec.perturbations)


def test_a_spec_can_ask_another_specs_questions(spec_dir):
    """perturbations_of: the quick spec previews the default report with its perturbations,
    not a copy of them that could drift; both at once, itself or a chain is refused."""
    assert load_robustness("quick").perturbations == load_robustness("default").perturbations
    base = {"name": "x", "suite": str(spec_dir / "tiny.toml"), "estimators": ["estimators.stack:StackEstimator"]}
    got = robustness_from_dict({**base, "perturbations_of": str(spec_dir / "spec.toml")})
    assert [p.name for p in got.perturbations] == ["piezo gain"]
    for bad in ({"perturbations_of": "default", "perturbation": [{"name": "p"}]},
                {"perturbations_of": "x"}, {"perturbations_of": "quick"}, {"perturbations_of": "nosuch"}):
        with pytest.raises(ConfigError) as e:
            robustness_from_dict({**base, **bad})
        assert e.value.field in ("perturbations_of", "robustness"), (bad, e.value.field)
