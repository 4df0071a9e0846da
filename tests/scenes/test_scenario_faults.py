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
