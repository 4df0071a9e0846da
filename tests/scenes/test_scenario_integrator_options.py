"""``[render.integrator_options]``: validation, round trip, and unchanged cache keys."""
import json
import tomllib

import pytest

from scenes.errors import ConfigError
from scenes.scenario import RenderSettings, list_presets, load_scenario, scenario_from_dict
from simbench.dataset import scenario_sha256

#: scenario_sha256(load_scenario(name).to_dict()) of every bundled preset. The dataset
#: cache is keyed by these (and by the renderer, simbench.provenance): a change here
#: re-renders every cached dataset. Update only on purpose: they last moved when the
#: brightfield presets took the recommended integrator options (pupil_tile 8,
#: background_spp 8) and the smoke preset's description said what it renders.
PRESET_SHA256 = {
    "calibration": "fab17ba39f54e573aebafc908a6a10fe53ed0bfc06072b49a69130bf5a1593f6",
    "focus-series": "c86c99d4be05caed4223d08aa0dce84fa67f3a9c4c693e8c0d84148113db8041",
    "global-triangle": "e66c69ed107f1b8980399536a868d1749c91302e0c56f793ebbff19a204ec81e",
    "local-sine-tilted": "6d0fa3143f53fab2d00c0b33155b0784ddd0fd5f038f1199a0cb8963e9743c22",
    "rotate-and-translate": "0272b602fdfada0220a9d3205be2efec06613894482aaaecc6ef1dafc06862e6",
    "smoke": "a8ae428b3a19b96e036619fc3f6bc056ff48b8f5a3c5c5138937c3db485ef196",
    "spin-z": "10b6a7799213b8065a10410eae8a3150ba878f8a35acc51609fca8af84d813a9",
}
OLD_RENDER_KEYS = ["camera_noise", "integrator", "keep_radiance", "max_depth", "psf", "spp", "workers"]
RECOMMENDED = {"pupil_tile": 8, "background_spp": 8}


def base(render):
    return {"name": "t", "camera": {"width": 32, "height": 24}, "optics": {"magnification": 8.0},
            "render": render}


def bf(**opts):
    return base({"integrator": "brightfield", "integrator_options": opts})


def test_presets_keep_their_to_dict_and_cache_key():
    assert sorted(PRESET_SHA256) == list_presets()
    for name in list_presets():
        sc = load_scenario(name)
        d = sc.to_dict()
        assert scenario_sha256(d) == PRESET_SHA256[name], name
        if sc.render.integrator == "brightfield":
            assert sc.render.integrator_options == RECOMMENDED, name
        else:       # without options the render table keeps its keys from before the field
            assert sorted(d["render"]) == OLD_RENDER_KEYS, name
            assert sc.render.integrator_options == {}


def test_an_empty_table_is_the_same_as_no_table():
    a = scenario_from_dict(base({"integrator": "brightfield"}))
    b = scenario_from_dict(base({"integrator": "brightfield", "integrator_options": {}}))
    assert a.to_dict() == b.to_dict()
    assert "integrator_options" not in b.to_dict()["render"]


@pytest.mark.parametrize("render,field,words", [
    ({"integrator": "brightfield", "integrator_options": {"foo": 1}},
     "render.integrator_options.foo", "allowed: background_spp, condenser"),
    ({"integrator": "brightfield", "integrator_options": {"split_min_r": 1.5}},
     "render.integrator_options.split_min_r", "[0.0, 1.0]"),
    ({"integrator": "brightfield", "integrator_options": {"split_min_r": "0.2"}},
     "render.integrator_options.split_min_r", "number"),
    ({"integrator": "brightfield", "integrator_options": {"split_min_r": float("nan")}},
     "render.integrator_options.split_min_r", "number"),
    ({"integrator": "brightfield", "integrator_options": {"split": 5}},
     "render.integrator_options.split", "[0, 4]"),
    ({"integrator": "brightfield", "integrator_options": {"split": 1.0}},
     "render.integrator_options.split", "integer"),
    ({"integrator": "brightfield", "integrator_options": {"split": True}},
     "render.integrator_options.split", "integer"),
    ({"integrator": "brightfield", "integrator_options": {"pilot": 1}},
     "render.integrator_options.pilot", "true or false"),
    ({"integrator": "brightfield", "integrator_options": {"pilot_samples": 2}},
     "render.integrator_options.pilot_samples", "[4, 4096]"),
    ({"integrator": "brightfield", "integrator_options": {"reflection": "sometimes"}},
     "render.integrator_options.reflection", "'toward'"),
    ({"integrator": "brightfield", "integrator_options": {"cone_fraction": 1.0}},
     "render.integrator_options.cone_fraction", "(0.0, 1.0)"),
    ({"integrator": "brightfield", "integrator_options": {"defensive": 0}},
     "render.integrator_options.defensive", "(0.0, 1.0]"),
    ({"integrator": "brightfield", "integrator_options": {"max_depth": 6}},
     "render.integrator_options.max_depth", "render.max_depth"),
    # options of the other integrator
    ({"integrator": "path", "integrator_options": {"split_min_r": 0.2}},
     "render.integrator_options.split_min_r", "'brightfield'"),
    ({"integrator_options": {"pilot": False}},           # path is the default integrator
     "render.integrator_options.pilot", "allowed: rr_depth"),
    ({"integrator": "brightfield", "integrator_options": {"rr_depth": 3}},
     "render.integrator_options.rr_depth", "'path'"),
    ({"integrator": "path", "integrator_options": {"hide_emitters": True}},
     "render.integrator_options.hide_emitters", "allowed: rr_depth"),
    ({"integrator": "path", "integrator_options": {"rr_depth": 0}},
     "render.integrator_options.rr_depth", "integer"),
    ({"integrator": "brightfield", "integrator_options": 3},
     "render.integrator_options", "table"),
])
def test_bad_options_are_errors_naming_the_field_and_value(render, field, words):
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(render))
    assert e.value.field == field
    assert words in str(e.value)
    bad = render["integrator_options"]
    value = bad[field.rsplit(".", 1)[1]] if isinstance(bad, dict) else bad
    assert repr(value) in str(e.value)          # the message quotes the value


def test_good_options_are_normalised_and_kept():
    sc = scenario_from_dict(bf(split_min_r=0, pilot=False, rings=16, reflection="all"))
    assert sc.render.integrator_options == {"split_min_r": 0.0, "pilot": False, "rings": 16,
                                            "reflection": "all"}
    assert isinstance(sc.render.integrator_options["split_min_r"], float)
    assert sc.to_dict()["render"]["integrator_options"] == sc.render.integrator_options
    p = scenario_from_dict(base({"integrator": "path", "integrator_options": {"rr_depth": 3}}))
    assert p.to_dict()["render"]["integrator_options"] == {"rr_depth": 3}


def test_options_change_the_cache_key():
    keys = {scenario_sha256(scenario_from_dict(d).to_dict())
            for d in (base({"integrator": "brightfield"}), bf(split_min_r=0.2), bf(split_min_r=0.3))}
    assert len(keys) == 3


def test_round_trip_through_toml_and_to_dict(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('name = "t"\n[camera]\nwidth = 32\nheight = 24\n[optics]\nmagnification = 8.0\n'
                    '[render]\nintegrator = "brightfield"\nspp = 8\n'
                    '[render.integrator_options]\nsplit_min_r = 0.25\npilot = false\n'
                    'reflection = "all"\nrings = 8\n')
    sc = load_scenario(toml)
    opts = {"split_min_r": 0.25, "pilot": False, "reflection": "all", "rings": 8}
    assert sc.render.integrator_options == opts
    d = sc.to_dict()
    assert d["render"]["integrator_options"] == opts
    # the recorded render table (JSON, as in a manifest) rebuilds the same settings ...
    again = RenderSettings(**json.loads(json.dumps(d["render"])))
    assert again == sc.render
    # ... and written back as TOML loads to the same scenario
    lines = ["[render.integrator_options]"] + [
        f"{k} = {json.dumps(v)}" for k, v in d["render"]["integrator_options"].items()]
    toml2 = tmp_path / "s2.toml"
    toml2.write_text(toml.read_text().split("[render.integrator_options]")[0] + "\n".join(lines) + "\n")
    assert tomllib.loads(toml2.read_text())["render"]["integrator_options"] == opts
    assert load_scenario(toml2).to_dict() == d
    # CLI-style overrides keep the options
    assert sc.with_overrides(spp=4).render.integrator_options == opts
