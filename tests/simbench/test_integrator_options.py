"""``render.integrator_options`` reach the Mitsuba plugin and change what it does (tiny films)."""
import numpy as np
import pytest

from scenes.scenario import INTEGRATOR_OPTIONS, scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.render import FrameRenderer  # noqa: E402
from simbench.scene import INTEGRATORS, SceneHandle  # noqa: E402
from simbench.integrator import CONDENSER_MODES, REFLECTION_MODES  # noqa: E402

#: a valid value other than the plugin's default, for every option of INTEGRATOR_OPTIONS
NON_DEFAULT = {"reflection": "all", "split": 2, "split_min_r": 0.3, "condenser": "disk",
               "pupil": "sensor", "pilot": False, "pilot_stride": 4, "pilot_samples": 32,
               "rings": 8, "defensive": 0.2, "cone_fraction": 0.4, "pupil_tile": 2,
               "background_spp": 4, "quiet_sd": 0.01, "quiet_margin": 8}


def tiny(integrator="brightfield", spp=8, **opts):
    render = {"integrator": integrator, "spp": spp}
    if opts:
        render["integrator_options"] = opts
    return scenario_from_dict({"name": "opts", "seed": 5, "frames": 1,
                               "camera": {"width": 32, "height": 24},
                               "optics": {"magnification": 8.0},
                               "stage": {"kind": "hold", "value": 0.0}, "render": render})


def test_the_scenario_spec_covers_the_plugins():
    assert set(INTEGRATOR_OPTIONS) == set(INTEGRATORS)
    assert set(NON_DEFAULT) == set(INTEGRATOR_OPTIONS["brightfield"])
    spec = INTEGRATOR_OPTIONS["brightfield"]
    for mode in REFLECTION_MODES:
        assert spec["reflection"](mode) == (mode, None)
    for mode in CONDENSER_MODES:
        assert spec["condenser"](mode) == (mode, None)


def test_every_brightfield_option_reaches_the_plugin():
    sc = tiny(**NON_DEFAULT)
    h = SceneHandle.build(sc.model, sc.microscope, substrate=True, spp=8, integrator="brightfield",
                          integrator_options=sc.render.integrator_options)
    ig = h.scene.integrator()
    default = SceneHandle.build(sc.model, sc.microscope, substrate=True, spp=8,
                                integrator="brightfield").scene.integrator()
    for key, value in NON_DEFAULT.items():
        assert getattr(ig, key) == value, key
        assert getattr(default, key) != value, key       # the test value is not the default


def test_the_path_option_reaches_the_plugin():
    r = FrameRenderer(tiny("path", spp=4, rr_depth=3))
    assert "rr_depth = 3" in str(r.handle.scene.integrator())
    assert "rr_depth = 5" in str(FrameRenderer(tiny("path", spp=4)).handle.scene.integrator())


def test_an_option_changes_the_render():
    """pilot = false: the frame renders with the fixed default plan, not a pilot's plan; another
    image from the same seed, the same mean (both unbiased)."""
    plain = FrameRenderer(tiny())
    nopilot = FrameRenderer(tiny(pilot=False))
    assert nopilot.handle.scene.integrator().pilot is False
    a = plain.radiance(0).astype(np.float64)
    b = nopilot.radiance(0).astype(np.float64)
    ig_a, ig_b = plain.handle.scene.integrator(), nopilot.handle.scene.integrator()
    assert ig_b.last_plan == ig_b.default_plan(8)
    assert ig_a.last_plan != ig_a.default_plan(8)          # the pilot moved the samples
    assert not np.array_equal(a, b)
    assert a.mean() == pytest.approx(b.mean(), rel=0.02)
    # the same options again: bit for bit the same frame
    assert np.array_equal(b, FrameRenderer(tiny(pilot=False)).radiance(0))


def test_the_plugin_rejects_what_the_scenario_would_not_pass():
    sc = tiny()
    with pytest.raises(ValueError, match="max_depth"):
        SceneHandle.build(sc.model, sc.microscope, substrate=True, spp=8, integrator="brightfield",
                          integrator_options={"max_depth": 3})
    with pytest.raises(Exception, match="unreferenced"):
        SceneHandle.build(sc.model, sc.microscope, substrate=True, spp=8, integrator="path",
                          integrator_options={"pilot": False})


def test_the_scenario_and_the_plugin_share_one_table():
    """The plugin's defaults and checks are the scenario table's: every default is what a
    plugin loaded without options holds, and what the table refuses the plugin refuses
    (background_spp = 1 passed the table and failed the plugin before they shared it)."""
    import mitsuba as mi
    from scenes.errors import ConfigError
    ig = mi.load_dict({"type": "brightfield"})
    for key, opt in INTEGRATOR_OPTIONS["brightfield"].items():
        assert getattr(ig, key) == opt.default, key
        assert opt(opt.default) == (opt.default, None), key
    with pytest.raises(ConfigError, match="background_spp"):
        tiny(background_spp=1)
    with pytest.raises(RuntimeError, match="background_spp"):
        mi.load_dict({"type": "brightfield", "background_spp": 1})
