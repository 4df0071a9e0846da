import numpy as np
import pytest

from scenes.errors import ConfigError
from scenes.gear import GearSpec, build_gear, gear_outline
from scenes.model import load_model


def test_gear_is_closed_outward_and_has_the_right_extents():
    spec = GearSpec()
    m = build_gear(spec)
    assert m.mesh.is_watertight and m.mesh.is_winding_consistent
    assert m.mesh.volume > 0
    lo, hi = m.mesh.bounds
    assert np.allclose([lo[2], hi[2]], [-spec.height / 2, spec.height / 2])
    r = np.hypot(m.mesh.vertices[:, 0], m.mesh.vertices[:, 1])
    assert r.max() == pytest.approx(spec.tip_radius, rel=1e-9)
    assert r.min() == pytest.approx(spec.bore_radius, rel=2e-2)


def test_volume_equals_outline_area_times_height():
    import shapely.geometry as sg
    spec = GearSpec(teeth=10, bore_radius=0.0)
    m = build_gear(spec)
    outline, _ = gear_outline(spec)
    assert m.mesh.volume == pytest.approx(sg.Polygon(outline).area * spec.height, rel=1e-9)


def test_features_are_tooth_corners_on_both_faces():
    spec = GearSpec(teeth=6)
    m = build_gear(spec)
    assert len(m.feature_names) == 6 * 4 * 2
    f = m.features
    tip = f["t00_tip_a_top"]
    assert np.hypot(tip[0], tip[1]) == pytest.approx(spec.tip_radius)
    assert tip[2] == pytest.approx(spec.height / 2)
    assert f["t03_root_b_bot"][2] == pytest.approx(-spec.height / 2)
    # corners lie on the surface
    d = np.abs(m.mesh.nearest.signed_distance(m.feature_points))
    assert d.max() < 1e-9


def test_symmetries_map_the_gear_onto_itself():
    m = build_gear(GearSpec(teeth=7))
    assert m.symmetries.shape == (14, 4, 4)
    assert np.allclose(m.symmetries[0], np.eye(4))
    for S in m.symmetries:
        assert np.allclose(S[:3, :3] @ S[:3, :3].T, np.eye(3))
        assert np.linalg.det(S[:3, :3]) == pytest.approx(1.0)
        v = m.mesh.vertices @ S[:3, :3].T + S[:3, 3]
        assert np.abs(m.mesh.nearest.signed_distance(v)).max() < 1e-6
        # the feature set maps onto itself as well
        fp = m.feature_points @ S[:3, :3].T + S[:3, 3]
        dist = np.linalg.norm(fp[:, None] - m.feature_points[None], axis=-1).min(1)
        assert dist.max() < 1e-9


def test_a_non_symmetric_transform_is_not_a_symmetry():
    from scenes.geometry import rot_z
    m = build_gear(GearSpec(teeth=8))
    v = m.mesh.vertices @ rot_z(np.radians(360 / 16)).T
    assert np.abs(m.mesh.nearest.signed_distance(v)).max() > 0.1


@pytest.mark.parametrize("field,kw", [
    ("gear.teeth", {"teeth": 0}), ("gear.height", {"height": -1.0}),
    ("gear.tip_radius", {"tip_radius": 5.0, "root_radius": 6.0}),
    ("gear.bore_radius", {"bore_radius": 7.0}), ("gear.tip_width", {"tip_width": 0.8, "root_width": 0.5}),
])
def test_bad_gear_parameters_name_the_field(field, kw):
    with pytest.raises(ConfigError) as e:
        GearSpec(**kw)
    assert e.value.field == field


def test_save_and_load_round_trip(tmp_path):
    m = build_gear()
    m.save(tmp_path / "g")
    m2 = load_model(tmp_path / "g" / "model.ply")
    assert m2.feature_names == m.feature_names
    assert np.allclose(m2.feature_points, m.feature_points)
    assert np.allclose(m2.symmetries, m.symmetries)
    assert m2.mesh.volume == pytest.approx(m.mesh.volume)


def test_user_mesh_with_csv_features(tmp_path):
    import trimesh
    box = trimesh.creation.box(extents=(4, 6, 2))
    box.export(tmp_path / "box.stl")
    (tmp_path / "f.csv").write_text("# name,x,y,z\ncorner,2,3,1\ncentre,0,0,0\n")
    m = load_model(tmp_path / "box.stl", tmp_path / "f.csv")
    assert m.feature_names == ["corner", "centre"]
    assert np.allclose(m.features["corner"], [2, 3, 1])


def test_open_mesh_is_refused(tmp_path):
    import trimesh
    box = trimesh.creation.box()
    box.update_faces(np.arange(len(box.faces)) != 0)
    box.export(tmp_path / "open.ply")
    with pytest.raises(ConfigError, match="watertight"):
        load_model(tmp_path / "open.ply")
