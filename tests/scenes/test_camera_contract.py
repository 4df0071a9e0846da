"""The microscope description's contract: every checked field accepts its boundary and
refuses just beyond it, naming the field, the value and why; the derived quantities
written out (tests written against mutmut's survivors, results/mutation/camera.md)."""
import math

import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics, pixel_to_world_xy, project, project_points
from scenes.errors import ConfigError

OPTICS = [   # field, accepted values, refused values, words of the reason
    ("magnification", [1e-6, 100.0], [0.0, -1.0], "> 0"),
    ("n_immersion", [1.33, 1.515], [0.999, float("nan")], "refractive index"),
    ("n_medium", [1.0, 1.33], [0.999], "refractive index"),
    ("n_object", [1.0], [0.999, float("inf")], "refractive index"),
    ("n_substrate", [1.0], [0.5], "refractive index"),
    ("na_objective", [1e-6, 1.3299], [0.0, -0.1], "n_immersion"),
    ("na_objective", [], [1.33, 1.4], "n_medium"),
    ("na_condenser", [1e-6, 1.3299], [0.0, 1.33], "n_medium"),
    ("wavelength_um", [0.2, 2.0], [0.1999, 2.0001], "wavelength"),
    ("focal_shift_factor", [None, 1e-6, 2.0], [0.0, 2.0001], "(0, 2]"),
]
CAMERA = [
    ("width", [1, 8192], [0, 8193, 64.0], "[1, 8192]"),
    ("height", [1, 8192], [0, 8193], "[1, 8192]"),
    ("pixel_pitch_um", [1e-9], [0.0, -1.0], "> 0"),
    ("gain_e_per_adu", [1e-9], [0.0], "> 0"),
    ("full_well_e", [1e-9], [0.0], "> 0"),
    ("read_noise_e", [0.0], [-1e-9], ">= 0"),
    ("bit_depth", [8, 10, 12, 14, 16], [9, 0, 32], "8, 10, 12, 14, 16"),
    ("exposure_ms", [1e-9], [0.0], "> 0"),
    ("background_e_per_ms", [0.0], [-1e-9], ">= 0"),
    ("principal_point", [None, (1.0, 2.0)], [(1.0, 2.0, 3.0)], "(c_u, c_v)"),
]


def _cases(table, prefix, cls):
    for name, ok, bad, words in table:
        for v in ok:
            yield pytest.param(cls, prefix, name, v, None, id=f"{name}={v}-ok")
        for v in bad:
            yield pytest.param(cls, prefix, name, v, words, id=f"{name}={v}-refused")


@pytest.mark.parametrize("cls,prefix,name,value,words",
                         list(_cases(OPTICS, "optics", Optics)) + list(_cases(CAMERA, "camera", Camera)))
def test_every_field_is_checked_at_its_boundary(cls, prefix, name, value, words):
    kw = {name: value}
    if cls is Optics and name == "na_objective" and words == "n_immersion":
        kw["n_medium"] = 1.6                    # so that n_immersion is the bound that refuses
    if cls is Optics and name in ("n_medium",):
        kw["na_objective"] = 0.9                # keep the NA below the medium's index
    if cls is Optics and name in ("n_immersion",) and value == 1.33:
        kw["na_objective"] = 1.2
    if words is None:
        obj = cls(**kw)
        assert getattr(obj, name) == value or (value is None and getattr(obj, name) is None)
        return
    with pytest.raises(ConfigError) as exc:
        cls(**kw)
    e = exc.value
    assert e.field == f"{prefix}.{name}", e
    assert e.value == value or (isinstance(value, float) and math.isnan(value) and math.isnan(e.value))
    assert isinstance(e.reason, str) and words in e.reason, e
    assert str(e).startswith(f"{prefix}.{name} = ")


def test_na_objective_bound_by_the_immersion_index():
    Optics(na_objective=1.515, n_medium=1.6)
    with pytest.raises(ConfigError, match=r"optics.na_objective = 1.5151: must be in \(0, n_immersion"):
        Optics(na_objective=1.5151, n_medium=1.6)


def test_derived_optics():
    o = Optics(na_objective=1.1, na_condenser=0.5)
    assert o.axial_scale == pytest.approx(1.33 / 1.515, rel=1e-15)
    assert Optics(focal_shift_factor=0.8).axial_scale == 0.8
    assert o.objective_half_angle == pytest.approx(math.asin(1.1 / 1.33), rel=1e-15)
    assert o.condenser_half_angle == pytest.approx(math.asin(0.5 / 1.33), rel=1e-15)


def test_derived_camera_and_microscope():
    c = Camera(width=64, height=30, pixel_pitch_um=6.5, bit_depth=10, exposure_ms=4.0,
               background_e_per_ms=300.0)
    assert c.shape == (30, 64) and c.center == (31.5, 14.5) and c.max_adu == 1023
    assert c.background_electrons == pytest.approx(1200.0, rel=1e-15)
    assert Camera(principal_point=(3, 4)).center == (3.0, 4.0)
    m = Microscope(optics=Optics(magnification=50.0), camera=c)
    assert m.um_per_px == pytest.approx(0.13, rel=1e-15)
    np.testing.assert_allclose(m.K, np.diag([1 / 0.13, 1 / 0.13]), rtol=1e-15)
    assert m.field_of_view_um == pytest.approx((64 * 0.13, 30 * 0.13), rel=1e-15)
    back = Microscope.from_dict(Microscope(camera=Camera(principal_point=(5.0, 6.0))).to_dict())
    assert back.camera.principal_point == (5.0, 6.0) and back == Microscope(
        camera=Camera(principal_point=(5.0, 6.0)))
    assert Microscope.from_dict(m.to_dict()) == m


def test_focal_plane_follows_the_stage_by_the_axial_scale():
    """z_f = z_int + k (nominal - z_int), z_int = stage + interface offset; by default the
    nominal focus and the interface offset are 0: z_f = (1 - k) stage."""
    m = Microscope()
    k = m.optics.axial_scale
    s = np.array([-3.0, 0.0, 2.5])
    np.testing.assert_allclose(m.focal_plane_z(s), (1 - k) * s, rtol=1e-14, atol=1e-15)
    z = m.focal_plane_z(s, nominal_focus_z=4.0, interface_offset_z=-1.5)
    np.testing.assert_allclose(z, (s - 1.5) + k * (4.0 - (s - 1.5)), rtol=1e-14)
    assert np.asarray(m.focal_plane_z([1, 2])).dtype.kind == "f"      # integers welcome


def test_projection_and_its_inverse_on_a_non_square_film():
    m = Microscope(camera=Camera(width=90, height=40, principal_point=(10.0, 30.0)))
    s = 1 / m.um_per_px
    X = np.array([[2.0, -1.0, 5.0], [0.0, 3.0, -7.0]])
    np.testing.assert_allclose(project_points(X, m), [[10 + 2 * s, 30 - s], [10.0, 30 + 3 * s]],
                               rtol=1e-14)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # 90 deg about z
    t = np.array([1.0, 0.5, 9.0])
    uv = project(X, R, t, m)
    np.testing.assert_allclose(uv, project_points(X @ R.T + t, m), rtol=1e-14)
    np.testing.assert_allclose(pixel_to_world_xy(uv, m), (X @ R.T + t)[:, :2], rtol=1e-13)
    np.testing.assert_allclose(project([[1, 2, 3]], np.eye(3), [0, 0, 0], m),
                               [[10 + s, 30 + 2 * s]], rtol=1e-14)


def test_from_dict_of_json_data_and_single_points():
    """What a dataset's camera.json gives back: lists, not tuples, and tables that may be
    absent; a single point projects to a single (u, v)."""
    assert Microscope.from_dict({}) == Microscope()
    d = Microscope(camera=Camera(principal_point=(5.0, 6.0))).to_dict()
    d["camera"]["principal_point"] = [5.0, 6.0]
    assert Microscope.from_dict(d).camera.principal_point == (5.0, 6.0)
    assert Microscope.from_dict({"optics": {"magnification": 40.0}}).optics.magnification == 40.0
    m = Microscope()
    uv = project_points(np.array([0.74, 0.0, 1.0]), m)
    assert uv.shape == (2,) and np.allclose(uv, [319.5 + 10.0, 239.5])
    assert pixel_to_world_xy(np.array([329.5, 239.5]), m).shape == (2,)
