import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics, pixel_to_world_xy, project
from scenes.errors import ConfigError
from scenes.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, axis_angle_to_matrix, \
    matrix_to_axis_angle, is_rotation, nearest_rotation


def test_default_sampling_matches_the_paper():
    m = Microscope()
    assert m.um_per_px == pytest.approx(0.074)
    assert 15 * m.um_per_px == pytest.approx(1.11)   # the paper's 15 px window ~ 1.1 um
    assert m.camera.shape == (480, 640)


def test_projection_is_parallel_and_ignores_z():
    m = Microscope()
    R = euler_zyx_to_matrix(-2.2081, 2.1893, -0.6422)
    P = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, -2.0]])
    uv = project(P, R, np.array([1.0, -2.0, 7.0]), m)
    uv2 = project(P, R, np.array([1.0, -2.0, -30.0]), m)
    assert np.allclose(uv, uv2)
    X = P @ R.T + [1.0, -2.0, 0.0]
    expect = X[:, :2] @ m.K.T + np.array(m.camera.center)
    assert np.allclose(uv, expect)
    assert np.allclose(pixel_to_world_xy(uv, m), X[:, :2])


def test_origin_projects_to_the_principal_point():
    m = Microscope(camera=Camera(width=100, height=80, principal_point=(10.0, 20.0)))
    assert np.allclose(project(np.zeros((1, 3)), np.eye(3), np.zeros(3), m), [[10.0, 20.0]])
    m2 = Microscope(camera=Camera(width=100, height=80))
    assert np.allclose(project(np.zeros((1, 3)), np.eye(3), np.zeros(3), m2), [[49.5, 39.5]])


def test_focal_shift_factor():
    m = Microscope()
    assert m.optics.axial_scale == pytest.approx(1.33 / 1.515)
    z = np.array([0.0, 10.0])
    zf = m.focal_plane_z(z, nominal_focus_z=0.0, interface_offset_z=-5.0)
    # a point riding on the stage changes its depth by k per um of stage travel
    depth = (z + 2.0) - zf
    assert (depth[1] - depth[0]) / 10.0 == pytest.approx(m.optics.axial_scale)
    m1 = Microscope(optics=Optics(focal_shift_factor=1.0))
    assert np.allclose(m1.focal_plane_z(z), 0.0)


@pytest.mark.parametrize("kw,field", [
    ({"na_objective": 1.4}, "optics.na_objective"),       # above the medium index
    ({"na_condenser": 0.0}, "optics.na_condenser"),
    ({"n_medium": 0.9}, "optics.n_medium"),
    ({"wavelength_um": 550.0}, "optics.wavelength_um"),
])
def test_bad_optics_name_the_field(kw, field):
    with pytest.raises(ConfigError) as e:
        Optics(**kw)
    assert e.value.field == field


def test_bad_camera_names_the_field():
    with pytest.raises(ConfigError, match="camera.bit_depth"):
        Camera(bit_depth=11)
    with pytest.raises(ConfigError, match="camera.width"):
        Camera(width=0)


def test_euler_and_axis_angle_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.uniform(-170, 170, 3) * np.array([1, 0.5, 1])
        R = euler_zyx_to_matrix(*a)
        assert is_rotation(R)
        assert np.allclose(matrix_to_euler_zyx(R), a, atol=1e-8)
        v = rng.normal(size=3)
        v *= rng.uniform(0, np.pi) / np.linalg.norm(v)
        assert np.allclose(matrix_to_axis_angle(axis_angle_to_matrix(v)), v, atol=1e-8)
    M = euler_zyx_to_matrix(10, 20, 30) + 1e-3 * rng.normal(size=(3, 3))
    assert is_rotation(nearest_rotation(M))
