"""``[render.integrator_options]``: validation, round trip, and unchanged cache keys."""
import json
import tomllib

import pytest

from scenes.errors import ConfigError
from scenes.scenario import RenderSettings, list_presets, load_scenario, scenario_from_dict
from simbench.dataset import scenario_sha256

#: scenario_sha256(load_scenario(name).to_dict()) of every bundled preset, computed with the
#: code before ``integrator_options`` existed (commit ce28517). The dataset cache is keyed by
#: these: a change here re-renders every cached dataset. Update only on purpose.
PRESET_SHA256 = {
    "calibration": "48b454e23e75e1ac7a11d5d87ec5171eca325a974b53570c59c88d82e61e458b",
    "focus-series": "29ff25d4b9c77c2f663c7023e4bf09c83f29231de14f9bca68c3d79bdaff192e",
    "global-triangle": "8c98319dc90d44e6bca5ba6f184d5f6a6ce65de9d37ead9fb49f84d52ef96394",
    "local-sine-tilted": "5fedd3474ffa27246a6ebbbeb8433b7bb2756b70ccc2f4e04bf9b1914cc91369",
    "rotate-and-translate": "0783332fe3dbaac543c5e5db7de691ebf08829f041a107d47c67f72a84803a89",
    "smoke": "2794f88b79fd98e7ef6fc84f2ef48f3e7da97530cbce34dde8b7e5439f7fec7d",
    "spin-z": "fdf2fd3f36265d0747f65401f1a75f5d28eae0e585e2f4551016ff0d57a1144b",
}
OLD_RENDER_KEYS = ["camera_noise", "integrator", "keep_radiance", "max_depth", "psf", "spp", "workers"]


def base(render):
    return {"name": "t", "camera": {"width": 32, "height": 24}, "optics": {"magnification": 8.0},
            "render": render}


def bf(**opts):
    return base({"integrator": "brightfield", "integrator_options": opts})


def test_presets_without_options_keep_their_to_dict_and_cache_key():
    assert sorted(PRESET_SHA256) == list_presets()
    for name in list_presets():
        sc = load_scenario(name)
        d = sc.to_dict()
        assert sorted(d["render"]) == OLD_RENDER_KEYS, name
        assert scenario_sha256(d) == PRESET_SHA256[name], name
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
