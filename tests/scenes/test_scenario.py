import numpy as np
import pytest

from scenes.errors import ConfigError
from scenes.scenario import list_presets, load_scenario, scenario_from_dict
from scenes import trajectory as tr


def base(**kw):
    d = {"name": "t", "frames": 20, "fps": 10.0, "camera": {"width": 320, "height": 240},
         "optics": {"magnification": 50.0}}
    d.update(kw)
    return d


def test_every_preset_loads_and_validates():
    assert "smoke" in list_presets()
    for name in list_presets():
        sc = load_scenario(name)
        p = sc.poses()
        assert p.R.shape == (sc.frames, 3, 3)


@pytest.mark.parametrize("d,field", [
    (base(optics={"na_objective": 1.4}), "optics.na_objective"),
    (base(gear={"teeth": 0}), "gear.teeth"),
    (base(gear={"height": -2.0}), "gear.height"),
    (base(colour="red"), "colour"),
    (base(camera={"widht": 3}), "camera.widht"),
    (base(stage={"kind": "sine", "amplitude": 80.0, "period_s": 1.0}), "stage"),
    (base(stage={"kind": "wobble"}), "stage.kind"),
    (base(stage={"kind": "sine", "amplitude": 1.0, "period_s": -1.0}), "stage.period_s"),
    (base(rotation={"kind": "sine", "axis": "w", "amplitude": 1.0, "period_s": 1.0}), "rotation.axis"),
    (base(frames=0), "frames"),
    (base(sample={"position_um": [40.0, 0.0]}), "sample.position_um"),
])
def test_bad_values_are_errors_naming_the_field(d, field):
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(d)
    assert e.value.field == field


def test_stage_program_and_focal_plane():
    sc = scenario_from_dict(base(stage={"kind": "triangle", "amplitude": 4.0, "period_s": 2.0},
                                 sample={"focus_offset_um": 1.0}))
    p = sc.poses()
    assert p.stage_z[0] == pytest.approx(0.0)
    assert p.stage_z[5] == pytest.approx(4.0)       # quarter period at 10 fps
    assert p.focal_z[0] - p.t[0, 2] == pytest.approx(1.0)
    k = sc.microscope.optics.axial_scale
    depth = p.t[:, 2] - p.focal_z
    assert (depth[5] - depth[0]) == pytest.approx(k * 4.0)


def test_overrides():
    sc = load_scenario("smoke").with_overrides(frames=3, spp=4, resolution=(400, 300), seed=9)
    assert (sc.frames, sc.render.spp, sc.microscope.camera.width, sc.seed) == (3, 4, 400, 9)


def test_waveforms():
    t = np.arange(0, 4, 0.25)
    tri = tr.waveform({"kind": "triangle", "amplitude": 2.0, "period_s": 4.0}, t)
    assert tri.max() == pytest.approx(2.0) and tri.min() == pytest.approx(-2.0)
    assert np.all(np.abs(np.diff(tri)) <= 0.5 + 1e-12)       # constant slope 2 um / s
    ramp = tr.waveform({"kind": "ramp", "start": 1.0, "end": 3.0, "duration_s": 2.0}, t)
    assert ramp[0] == 1.0 and ramp[-1] == 3.0 and ramp[2] == pytest.approx(1.5)
    st = tr.waveform({"kind": "steps", "levels": [0, 1, 2], "dwell_s": 1.0}, t)
    assert list(st[[0, 4, 8, 15]]) == [0, 1, 2, 2]
    cal = tr.stage_z({"kind": "calibration", "low": -5.0, "high": 5.0}, 11, 1.0)
    assert cal[0] == -5.0 and cal[5] == 5.0 and cal[10] == -5.0


def test_csv_program(tmp_path):
    (tmp_path / "z.csv").write_text("time_s,z_um\n0,0\n1,2\n2,0\n")
    z = tr.stage_z({"kind": "csv", "path": "z.csv"}, 5, 2.0, base_dir=tmp_path)
    assert np.allclose(z, [0, 1, 2, 1, 0])
    with pytest.raises(ConfigError, match="covers"):
        tr.stage_z({"kind": "csv", "path": "z.csv"}, 10, 2.0, base_dir=tmp_path)


def test_rotation_and_random_6dof_are_seeded_and_bounded():
    R = tr.rotation_matrices({"kind": "ramp", "axis": "z", "start": 0.0, "end": 90.0,
                              "duration_s": 1.0}, 11, 10.0)
    assert np.allclose(R[-1] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    prog = {"xy_um": 2.0, "z_um": 1.0, "tilt_deg": 5.0, "spin_deg": 20.0}
    o1, R1 = tr.random_6dof(prog, 100, 10.0, seed=4)
    o2, R2 = tr.random_6dof(prog, 100, 10.0, seed=4)
    o3, _ = tr.random_6dof(prog, 100, 10.0, seed=5)
    assert np.array_equal(o1, o2) and np.array_equal(R1, R2) and not np.allclose(o1, o3)
    assert np.abs(o1[:, 0]).max() == pytest.approx(2.0) and np.abs(o1[:, 2]).max() == pytest.approx(1.0)
    assert np.allclose(o1[0], 0) and np.allclose(R1[0], np.eye(3))
    # smooth: frame-to-frame steps far below the amplitude
    assert np.abs(np.diff(o1[:, 0])).max() < 2 * np.pi * 0.5 / 10.0 * 2.0 * 1.1
