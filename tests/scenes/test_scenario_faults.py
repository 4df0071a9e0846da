"""[faults] in a scenario: off changes nothing, on moves the true world and not the nominal one."""
import numpy as np
import pytest

from scenes.camera import project
from scenes.errors import ConfigError
from scenes.scenario import scenario_from_dict


def base(**kw):
    d = {"name": "t", "frames": 41, "fps": 10.0, "camera": {"width": 320, "height": 240},
         "optics": {"magnification": 50.0},
         "stage": {"kind": "triangle", "amplitude": 4.0, "period_s": 4.0}}
    d.update(kw)
    return d


def test_without_faults_the_scenario_is_what_it_was():
    sc = scenario_from_dict(base())
    assert "faults" not in sc.to_dict() and not sc.faults.active
    assert sc.cad is sc.model
    p = sc.poses()
    assert p.stage_log_z is None
    # an empty [faults] table or groups at their defaults are the same scenario
    same = scenario_from_dict(base(faults={"stage": {"log": "commanded"}, "lamp": {}}))
    assert same.to_dict() == sc.to_dict()


def test_stage_faults_move_the_truth_and_the_log_keeps_the_command():
    plain = scenario_from_dict(base()).poses()
    sc = scenario_from_dict(base(faults={"stage": {"gain_error_pct": 2.0}}))
    p = sc.poses()
    assert np.allclose(p.stage_log_z, plain.stage_z, rtol=0, atol=1e-12)
    assert np.allclose(p.stage_z, 1.02 * plain.stage_z, rtol=0, atol=1e-12)
    assert np.allclose(p.t[:, 2], p.stage_z, rtol=0, atol=1e-12)     # the object rides the stage
    sensed = scenario_from_dict(base(faults={"stage": {"gain_error_pct": 2.0, "log": "sensed"}})).poses()
    assert np.array_equal(sensed.stage_log_z, sensed.stage_z)
    assert sc.to_dict()["faults"] == {"stage": {"gain_error_pct": 2.0}}


def test_jitter_is_drawn_from_the_scenario_seed():
    a = scenario_from_dict(base(seed=4, faults={"stage": {"jitter_um": 0.05}})).poses()
    b = scenario_from_dict(base(seed=4, faults={"stage": {"jitter_um": 0.05}})).poses()
    c = scenario_from_dict(base(seed=5, faults={"stage": {"jitter_um": 0.05}})).poses()
    assert np.array_equal(a.stage_z, b.stage_z) and not np.array_equal(a.stage_z, c.stage_z)


def test_focus_drift_moves_the_focal_plane_not_the_stage():
    plain = scenario_from_dict(base()).poses()
    p = scenario_from_dict(base(faults={"stage": {"focus_drift_um_per_s": 0.05}})).poses()
    assert np.array_equal(p.stage_z, plain.stage_z)
    assert np.allclose(p.focal_z - plain.focal_z, 0.05 * plain.time_s, rtol=0, atol=1e-12)


def test_shrinkage_moves_the_projected_corners_by_the_stated_fraction():
    sc = scenario_from_dict(base(faults={"part": {"shrink_pct": 3.0}}))
    cad, part = sc.cad, sc.model
    assert cad is not part and np.array_equal(cad.feature_points, scenario_from_dict(base()).model.feature_points)
    p = sc.poses()
    uv_cad = project(cad.feature_points, p.R[0], p.t[0], sc.microscope)
    uv_part = project(part.feature_points, p.R[0], p.t[0], sc.microscope)
    axis = project(np.zeros((1, 3)), p.R[0], p.t[0], sc.microscope)[0]
    # every corner's distance from the gear's axis in the image shrinks by 3 %
    r_cad = np.linalg.norm(uv_cad - axis, axis=1)
    r_part = np.linalg.norm(uv_part - axis, axis=1)
    far = r_cad > 1.0
    assert np.allclose(r_part[far] / r_cad[far], 0.97, rtol=0, atol=1e-9)
    # it still stands on its base; its height shrinks by 3 % (and 2 % more axially)
    both = scenario_from_dict(base(faults={"part": {"shrink_pct": 3.0, "axial_shrink_pct": 2.0}}))
    z0 = cad.base_z if cad.base_z is not None else 0.0
    h_cad = cad.mesh.bounds[1, 2] - z0
    assert both.model.mesh.bounds[0, 2] == pytest.approx(cad.mesh.bounds[0, 2], abs=1e-9)
    assert both.model.mesh.bounds[1, 2] - z0 == pytest.approx(h_cad * 0.97 * 0.98, rel=1e-9)


def test_bad_faults_are_named_all_at_once():
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"stage": {"hysteresis_um": -1.0, "creep_pct": 50.0},
                                        "lamp": {"flicker": 3.0}, "optic": {}}))
    msg = str(e.value)
    for field in ("faults.stage.hysteresis_um", "faults.stage.creep_pct", "faults.lamp.flicker",
                  "faults.optic"):
        assert field in msg
    with pytest.raises(ConfigError, match="faults.stage.jitter_um"):
        scenario_from_dict(base(faults={"stage": {"jitter_um": "a lot"}}))
    with pytest.raises(ConfigError, match="faults.lamp.drift_pct_per_s"):
        scenario_from_dict(base(faults={"lamp": {"drift_pct_per_s": -50.0}}))   # dark at 2 s of 4


def _plane_gradient(X):
    """(dz/dx, dz/dy) of the least-squares plane through points X (N, 3)."""
    A = np.c_[X[:, 0], X[:, 1], np.ones(len(X))]
    return np.linalg.lstsq(A, X[:, 2], rcond=None)[0][:2]


def test_a_tilted_slide_falls_by_the_tilts_tangent_along_its_azimuth():
    """The slide's top (the model's base plane, posed) against the focal plane: it falls by
    tan(tilt) per um along the azimuth, so the focus shifts across the field by as much.
    Exact geometry, checked to 1e-9 (rounding only)."""
    tilt, az = 4.0, 30.0
    plain = scenario_from_dict(base())
    sc = scenario_from_dict(base(faults={"sample": {"slide_tilt_deg": tilt, "slide_azimuth_deg": az}}))
    p0, p = plain.poses(), sc.poses()
    assert np.array_equal(p.stage_z, p0.stage_z) and np.array_equal(p.focal_z, p0.focal_z)
    base_z = float(sc.model.mesh.bounds[0, 2])
    g = np.mgrid[-10:11:5, -10:11:5].reshape(2, -1).T
    slide = np.c_[g, np.full(len(g), base_z)]                 # points of the base plane (model)
    for i in (0, 17, 40):
        X = slide @ p.R[i].T + p.t[i]
        expect = -np.tan(np.radians(tilt)) * np.array([np.cos(np.radians(az)), np.sin(np.radians(az))])
        assert np.allclose(_plane_gradient(X), expect, rtol=0, atol=1e-9)
        # the pivot: the object's base centre stays where the flat slide put it
        assert np.allclose(p.R[i] @ [0, 0, base_z] + p.t[i], p0.R[i] @ [0, 0, base_z] + p0.t[i],
                           rtol=0, atol=1e-9)
    assert np.allclose(_plane_gradient(slide @ p0.R[0].T + p0.t[0]), 0.0, atol=1e-12)


def test_on_a_tilted_slide_the_object_spins_about_the_slides_normal():
    spin = {"kind": "ramp", "axis": "z", "start": 0.0, "end": 80.0, "duration_s": 4.0}
    sc = scenario_from_dict(base(rotation=spin, faults={"sample": {"slide_tilt_deg": 6.0}}))
    R = sc.poses().R
    normal = R[:, :, 2]                                        # the model's z in the lab
    assert np.allclose(normal, normal[0], rtol=0, atol=1e-12)  # fixed: the spin axis
    assert np.degrees(np.arccos(normal[0, 2])) == pytest.approx(6.0, abs=1e-9)
    assert not np.allclose(R[0], R[20], atol=1e-3)             # and it does spin


def test_condenser_faults_leave_the_poses_and_are_recorded():
    plain = scenario_from_dict(base()).poses()
    sc = scenario_from_dict(base(faults={"condenser": {"tilt_deg": 5.0, "aperture_error_pct": -10.0}}))
    p = sc.poses()
    assert np.array_equal(p.R, plain.R) and np.array_equal(p.t, plain.t)
    assert sc.to_dict()["faults"] == {"condenser": {"tilt_deg": 5.0, "aperture_error_pct": -10.0}}


def test_a_condenser_cone_beyond_the_objectives_pupil_is_refused():
    # NA 0.8 objective, NA_c 0.35 in water: n sin(tilt + theta_c) = 0.8 at tilt 21.6 deg
    ok = base(optics={"magnification": 50.0, "na_objective": 0.8},
              faults={"condenser": {"tilt_deg": 21.0}})
    scenario_from_dict(ok)
    bad = base(optics={"magnification": 50.0, "na_objective": 0.8},
               faults={"condenser": {"tilt_deg": 22.0}})
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(bad)
    assert e.value.field == "faults.condenser.tilt_deg" and e.value.value == 22.0
    wide = base(optics={"magnification": 50.0, "na_objective": 0.8},
                faults={"condenser": {"aperture_error_pct": 50.0}})     # NA_c 0.525 < 0.8: fine
    scenario_from_dict(wide)


def test_debris_fill_the_field_clear_of_the_object_and_each_other():
    """debris_count spheres over the camera's field at heights in the stated range, none
    within 0.2 um of another or of the box the object sweeps; the same from the same seed."""
    knobs = {"debris_count": 40, "debris_radius_um": 1.0, "debris_min_height_um": 2.0,
             "debris_max_height_um": 30.0}
    sc = scenario_from_dict(base(seed=9, faults={"sample": knobs}))
    c = sc.debris_centres()
    assert c.shape == (40, 3)
    cam, s = sc.microscope.camera, sc.microscope.um_per_px
    cu, cv = cam.center
    assert np.all(c[:, 0] >= -cu * s) and np.all(c[:, 0] <= (cam.width - 1 - cu) * s)
    assert np.all(c[:, 1] >= -cv * s) and np.all(c[:, 1] <= (cam.height - 1 - cv) * s)
    assert np.all((c[:, 2] >= 2.0) & (c[:, 2] <= 30.0))
    gaps = np.linalg.norm(c[:, None] - c[None], axis=2) + np.eye(40) * 1e9
    assert gaps.min() >= 2 * 1.0 + 0.2
    p = sc.poses()
    X = np.concatenate([sc.model.mesh.vertices @ p.R[i].T + p.t[i] - [0, 0, p.interface_z[i]]
                        for i in range(len(p.stage_z))])
    lo, hi = X.min(0) - 1.2, X.max(0) + 1.2
    assert not np.any(np.all((c > lo) & (c < hi), axis=1))
    # some sit beside the gear, below its top: the range was used, not only above it
    assert np.any(c[:, 2] < X[:, 2].max())
    assert np.array_equal(c, scenario_from_dict(base(seed=9, faults={"sample": knobs})).debris_centres())
    assert not np.array_equal(c, scenario_from_dict(base(seed=10, faults={"sample": knobs})).debris_centres())
    assert scenario_from_dict(base()).debris_centres().shape == (0, 3)


def test_debris_that_cannot_fit_or_would_touch_the_slide_are_refused():
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"sample": {"debris_count": 200, "debris_radius_um": 5.0,
                                                   "debris_min_height_um": 5.5, "debris_max_height_um": 6.0}}))
    assert e.value.field == "faults.sample.debris_count"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"sample": {"debris_count": 3, "debris_radius_um": 2.0,
                                                   "debris_min_height_um": 2.0}}))
    assert e.value.field == "faults.sample.debris_min_height_um"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"sample": {"debris_count": 2.5}}))
    assert e.value.field == "faults.sample.debris_count"
    with pytest.raises(ConfigError, match="tilted slide") as e:
        scenario_from_dict(base(faults={"sample": {"debris_count": 2, "slide_tilt_deg": 1.0}}))
    assert e.value.field == "faults.sample.debris_count"


def test_knobs_without_effect_leave_the_scenario_as_it_was():
    """An azimuth without its tilt, a debris radius without debris: the same render, so
    the same scenario (its key) and no fault; the knobs that act are recorded."""
    plain = scenario_from_dict(base())
    for faults in ({"condenser": {"azimuth_deg": 30.0}}, {"sample": {"debris_radius_um": 2.0}},
                   {"stage": {"creep_tau_s": 3.0}}, {"camera": {"hot_pixel_e": 500.0}},
                   {"lamp": {"field_stop_x_um": 4.0}},
                   {"sample": {"slide_azimuth_deg": 10.0, "debris_index": 1.46}}):
        sc = scenario_from_dict(base(faults=faults))
        assert not sc.faults.active and sc.to_dict() == plain.to_dict(), faults
    sc = scenario_from_dict(base(faults={"condenser": {"aperture_error_pct": 5.0, "azimuth_deg": 30.0}}))
    assert sc.to_dict()["faults"] == {"condenser": {"aperture_error_pct": 5.0}}


def test_faults_the_scene_cannot_have_are_refused():
    trapped = base(sample={"substrate": False}, faults={"sample": {"slide_tilt_deg": 2.0}})
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(trapped)
    assert e.value.field == "faults.sample.slide_tilt_deg"
    for knob, value in (("slide_tilt_deg", 1.0), ("debris_count", 3)):
        with pytest.raises(ConfigError) as e:
            scenario_from_dict(base(render={"engine": "wave"}, faults={"sample": {knob: value}}))
        assert e.value.field == f"faults.sample.{knob}"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(render={"engine": "wave"},
                                faults={"part": {"striation_step_um": 0.2, "striation_depth_um": 0.1}}))
    assert e.value.field == "faults.part.striation_step_um"
    # a cone too wide on its own names the aperture, not the tilt
    wide = base(optics={"magnification": 50.0, "na_objective": 0.5, "na_condenser": 0.4},
                faults={"condenser": {"tilt_deg": 1.0, "aperture_error_pct": 30.0}})
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(wide)
    assert e.value.field == "faults.condenser.aperture_error_pct"
    # optics whose own cone overflows, without a condenser fault, name the optics
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(optics={"magnification": 50.0, "na_objective": 0.5, "na_condenser": 0.6}))
    assert e.value.field == "optics.na_condenser"


def test_debris_float_clear_of_a_slide_the_motion_lifts_or_tilts():
    """With a slide fused to the object, [motion] lifts it above the chamber's level and
    tilts it: every sphere must stay clear of its top plane in every frame."""
    low = {"sample": {"debris_count": 2, "debris_min_height_um": 1.5, "debris_max_height_um": 3.0}}
    for motion in ({"z_um": 3.0, "tilt_deg": 0.0}, {"z_um": 0.0, "tilt_deg": 5.0}):
        with pytest.raises(ConfigError) as e:
            scenario_from_dict(base(motion={"kind": "random6dof", "xy_um": 0.0, "spin_deg": 0.0, **motion},
                                    faults=low))
        assert e.value.field == "faults.sample.debris_min_height_um", motion
    still = base(motion={"kind": "random6dof", "xy_um": 0.0, "spin_deg": 0.0, "z_um": 0.0, "tilt_deg": 0.0},
                 faults=low)
    assert len(scenario_from_dict(still).debris_centres()) == 2


def test_a_part_with_rounded_edges_is_rounded_as_printed_then_shrinks():
    """edge_radius_um: the world's part is the CAD opened by the ball (scenes.model
    .ObjectModel.rounded, tested against exact geometry in test_model_rounding), then shrunk:
    its volume is the rounded CAD's times the shrink factor cubed (to rounding, 1e-9); the
    estimators' CAD stays sharp, the feature points stay the CAD's (scaled)."""
    cad = scenario_from_dict(base()).model
    sc = scenario_from_dict(base(faults={"part": {"edge_radius_um": 0.3, "shrink_pct": 2.0}}))
    assert sc.cad.mesh.volume == pytest.approx(cad.mesh.volume, rel=1e-12)
    rounded = cad.rounded(0.3)
    assert sc.model.mesh.volume == pytest.approx(rounded.mesh.volume * 0.98 ** 3, rel=1e-9)
    assert rounded.mesh.volume < cad.mesh.volume - 1.0
    np.testing.assert_allclose(sc.model.feature_points[:, :2], 0.98 * cad.feature_points[:, :2], atol=1e-12)
    assert sc.to_dict()["faults"] == {"part": {"shrink_pct": 2.0, "edge_radius_um": 0.3}}
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"part": {"edge_radius_um": 1.5}}))
    assert e.value.field == "faults.part.edge_radius_um"


def test_a_striated_part_stands_in_the_world_and_the_cad_stays_smooth():
    sc = scenario_from_dict(base(faults={"part": {"striation_step_um": 0.25, "striation_depth_um": 0.1}}))
    assert len(sc.model.mesh.vertices) > 20 * len(sc.cad.mesh.vertices)
    assert sc.to_dict()["faults"] == {"part": {"striation_step_um": 0.25, "striation_depth_um": 0.1}}
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"part": {"striation_step_um": 0.25, "striation_depth_um": 0.1,
                                                 "edge_radius_um": 0.2}}))
    assert e.value.field == "faults.part.striation_step_um"


def test_a_visitor_enters_the_field_from_its_side_at_its_speed():
    """visitor_*: at the first frame the second part lies just outside the field on the
    azimuth's side (its centre the field's half-diagonal plus its radius from the axis),
    then it moves straight towards the opposite side at the speed, its path offset by
    visitor_miss_um to the left of its motion; exact geometry (1e-9)."""
    sc = scenario_from_dict(base(faults={"sample": {"visitor_speed_um_per_s": 8.0, "visitor_azimuth_deg": 90.0,
                                                    "visitor_miss_um": 22.0, "visitor_lift_um": 2.0}}))
    p = sc.poses()
    path = sc.visitor_path(p)
    m, cam = sc.microscope, sc.microscope.camera
    half = 0.5 * np.hypot((cam.width - 1) * m.um_per_px, (cam.height - 1) * m.um_per_px)
    radius = np.hypot(*sc.model.mesh.vertices[:, :2].T).max()
    # it comes from +y (azimuth 90 deg) and moves towards -y; its left is then +x
    np.testing.assert_allclose(path[0], [22.0, half + radius, 2.0], atol=1e-9)
    np.testing.assert_allclose(np.diff(path[:, 1]), -8.0 * np.diff(p.time_s), atol=1e-9)
    np.testing.assert_allclose(path[:, 0], 22.0, atol=1e-9)
    assert sc.to_dict()["faults"]["sample"]["visitor_miss_um"] == 22.0


def test_a_visitor_that_would_hit_the_object_or_cannot_be_imaged_is_refused():
    def parse(sample=None, **kw):
        return scenario_from_dict(base(faults={"sample": {"visitor_speed_um_per_s": 8.0, **(sample or {})}}, **kw))
    for sample, field in (({"visitor_miss_um": 10.0}, "faults.sample.visitor_miss_um"),      # radii 9 + 9
                          ({"visitor_lift_um": 0.1}, "faults.sample.visitor_lift_um"),
                          ({"debris_count": 3}, "faults.sample.visitor_speed_um_per_s")):
        with pytest.raises(ConfigError) as e:
            parse(sample)
        assert e.value.field == field, sample
    assert len(parse({"visitor_miss_um": 10.0, "visitor_lift_um": 12.0}).visitor_path()) == 41  # over it
    with pytest.raises(ConfigError) as e:
        parse(render={"engine": "wave"})
    assert e.value.field == "faults.sample.visitor_speed_um_per_s"
    assert not scenario_from_dict(base(faults={"sample": {"visitor_azimuth_deg": 30.0}})).faults.active


def test_a_visitor_floats_clear_of_a_tilted_slide_and_of_a_turned_object():
    """Over a slide that turns with the object (a tilted gear on it), the level visitor's
    lowest point stays the lift above the slide's top under it in every frame (exact
    geometry, 1e-9); a path that clears the untilted object but not the turned one, or
    that jumps through it between two frames, is refused; so is a slide that [motion]
    moves."""
    v = {"visitor_speed_um_per_s": 10.0, "visitor_azimuth_deg": 90.0, "visitor_miss_um": 21.0,
         "visitor_lift_um": 0.5}
    sc = scenario_from_dict(base(sample={"orientation_deg": [0.0, 4.0, 3.0]}, faults={"sample": v}))
    p, path = sc.poses(), sc.visitor_path()
    V = sc.model.mesh.vertices
    vis = V - [0.0, 0.0, sc.model.base_z]
    for i in (0, 20, 40):
        n = p.R[i][:, 2]
        top = p.R[i] @ [0.0, 0.0, sc.model.base_z] + p.t[i]
        X = vis + [path[i, 0], path[i, 1], p.interface_z[i] + path[i, 2]]
        assert ((X - top) @ n).min() >= 0.5 * n[2] - 1e-9            # its lowest point, along z
        assert ((X - top) @ n).min() <= 0.5 + 1e-6
    trapped = {"substrate": False, "orientation_deg": [0.0, 0.0, 30.0]}
    with pytest.raises(ConfigError) as e:          # clears 9 + 9 um, not the turned gear's reach
        scenario_from_dict(base(sample=trapped, faults={"sample": {**v, "visitor_miss_um": 18.25,
                                                                   "visitor_azimuth_deg": 0.0}}))
    assert e.value.field == "faults.sample.visitor_miss_um"
    with pytest.raises(ConfigError) as e:          # 200 um per frame: straight through it
        scenario_from_dict(base(fps=1.0, frames=3, stage={"kind": "ramp", "start": 0.0, "end": 0.0,
                                                          "duration_s": 3.0},
                                faults={"sample": {**v, "visitor_speed_um_per_s": 200.0, "visitor_miss_um": 5.0,
                                                   "visitor_lift_um": 1.0}}))
    assert e.value.field == "faults.sample.visitor_miss_um"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(motion={"kind": "random6dof", "xy_um": 0.0, "z_um": 1.0, "tilt_deg": 0.0,
                                        "spin_deg": 0.0}, faults={"sample": v}))
    assert e.value.field == "faults.sample.visitor_speed_um_per_s"


def test_a_field_stop_that_leaves_the_field_dark_is_refused():
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(base(faults={"lamp": {"field_stop_radius_um": 1.0, "field_stop_x_um": 1000.0}}))
    assert e.value.field == "faults.lamp.field_stop_radius_um"
    assert scenario_from_dict(base(faults={"lamp": {"field_stop_radius_um": 5.0}})).faults.lamp.active
