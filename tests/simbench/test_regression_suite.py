"""Regression suites: the shipped ones load, and a bad suite file is named field by field."""
import pytest

from scenes.errors import ConfigError
from simbench.regression.suite import METRICS, list_suites, load_suite, suite_from_dict
from simbench.runs import ERROR_SERIES


def _suite(**over):
    d = {"name": "t", "scene": [{"name": "a", "calibration": {"preset": "calibration"},
                                 "sequence": {"preset": "global-triangle"}}]}
    d.update(over)
    return d


def test_the_shipped_suites_load_with_their_scenes():
    assert {"quick", "full"} <= set(list_suites())
    q = load_suite("quick")
    assert [s.name for s in q.scenes] == ["flat-triangle", "tilted-sine", "rotate-translate"]
    # the defaults reach every scene's calibration and sequence: 320x240 frames
    for s in q.scenes:
        assert s.calibration["camera"]["width"] == 320 and s.sequence["camera"]["height"] == 240
    assert q.scene("rotate-translate").options_for("estimators.tracker:PaperTracker") == {"tilt_cue": True}
    assert q.scene("flat-triangle").options_for("estimators.tracker:PaperTracker") == {}
    assert load_suite("full").click_seeds == 5


def test_every_compared_metric_has_a_per_frame_series():
    """Each metric but the invalid share is the RMSE of an errors.json series."""
    assert set(METRICS) - {"invalid_fraction"} <= set(ERROR_SERIES)


def test_the_runs_hash_moves_with_what_decides_the_runs_only():
    base = suite_from_dict(_suite())
    assert suite_from_dict(_suite(click_seeds=3)).runs_sha256 != base.runs_sha256
    other = _suite()
    other["scene"][0]["sequence"] = {"preset": "global-triangle", "frames": 20}
    assert suite_from_dict(other).runs_sha256 != base.runs_sha256
    # judgement, not runs: floors, minimum effects, the false-alarm rate, the description
    same = _suite(false_alarm=0.01, min_effect={"xy_px": 0.5}, description="x")
    same["scene"][0]["floors"] = {"depth_rmse_um": 0.1}
    assert suite_from_dict(same).runs_sha256 == base.runs_sha256


@pytest.mark.parametrize("over, field", [
    ({"colour": 1}, "colour"),
    ({"click_seeds": 0}, "click_seeds"),
    ({"click_seeds": True}, "click_seeds"),
    ({"false_alarm": 1.0}, "false_alarm"),
    ({"min_effect": {"depth_rmse": 0.1}}, "min_effect.depth_rmse"),
    ({"min_effect": {"xy_px": -1}}, "min_effect.xy_px"),
    ({"scene": []}, "scene"),
    ({"name": ""}, "name"),
])
def test_a_bad_suite_value_is_named(over, field):
    with pytest.raises(ConfigError) as e:
        suite_from_dict(_suite(**over))
    assert e.value.field == field


@pytest.mark.parametrize("key, value, field", [
    ("name", "a b", "scene[0].name"),
    ("sequence", None, "scene[0].sequence"),
    ("floors", {"depth": 0.5}, "scene[0].floors.depth"),
    ("relative_feature_depth", 1, "scene[0].relative_feature_depth"),
    ("options", {"PaperTracker": {}}, "scene[0].options"),
    ("colour", 1, "scene[0].colour"),
])
def test_a_bad_scene_value_is_named(key, value, field):
    d = _suite()
    if value is None:
        d["scene"][0].pop(key)
    else:
        d["scene"][0][key] = value
    with pytest.raises(ConfigError) as e:
        suite_from_dict(d)
    assert e.value.field == field


def test_duplicate_scenes_and_missing_files_are_refused(tmp_path):
    d = _suite()
    d["scene"] = d["scene"] * 2
    with pytest.raises(ConfigError, match="more than once"):
        suite_from_dict(d)
    with pytest.raises(ConfigError, match="shipped: .*quick"):
        load_suite(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_suite(bad)
    with pytest.raises(ConfigError, match="not in suite"):
        suite_from_dict(_suite()).scene("b")
