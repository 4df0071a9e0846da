"""Layer striations (scenes.striations, faults.part.striation_*) against exact geometry:
the wall's profile, every sampled section against shapely's mitred offset of the CAD's
section, the volume against the integral of the offset sections' areas, and the refusals."""
import numpy as np
import pytest
import trimesh
from shapely.ops import unary_union

from scenes.errors import ConfigError
from scenes.faults import PartFaults
from scenes.gear import GearSpec, build_gear, gear_polygon
from scenes.model import ObjectModel
from scenes.striations import LEVELS_PER_LAYER, layer_levels, striated, striated_prism, wall_offset

STEP, DEPTH = 0.2, 0.1


def test_the_meshed_wall_bulges_at_each_layers_middle_and_keeps_the_cads_mean():
    """The wall the mesh samples (chords between the levels of each layer): mean 0 over a
    layer (to rounding), so the wall's mean position is the CAD's; within 10 % of the
    depth of the smooth semicircle at any height (9.85 %, nearest the grooves: exact
    geometry of the levels); bulging depth (1 - m) at the layer's middle and grooved
    -depth m between layers, m its mean; periodic."""
    lev = np.r_[np.concatenate([j + layer_levels()[:-1] for j in range(5)]), 5.0] * STEP
    fine = np.linspace(0.0, 5 * STEP, 400_001)
    meshed = np.interp(fine, lev, wall_offset(lev, 0.0, STEP, DEPTH))
    assert np.trapezoid(meshed, fine) / fine[-1] == pytest.approx(0.0, abs=1e-9)
    smooth = wall_offset(fine, 0.0, STEP, DEPTH)
    assert np.abs(meshed - smooth).max() <= 0.1 * DEPTH
    mid, groove = float(wall_offset(0.1, 0.0, STEP, DEPTH)), float(wall_offset(0.4, 0.0, STEP, DEPTH))
    assert mid - groove == pytest.approx(DEPTH, abs=1e-9)
    assert 0.74 * DEPTH < -groove < np.pi / 4 * DEPTH
    np.testing.assert_allclose(wall_offset(fine[:1000] + 0.6, 0.0, STEP, DEPTH), smooth[:1000], atol=1e-9)


def _levels(z0, z1):
    """The heights of the mesh's wall levels (layer_levels in each layer, then the top)."""
    n = int(np.ceil((z1 - z0) / STEP - 1e-9))
    z = np.concatenate([z0 + STEP * (j + layer_levels()[:-1]) for j in range(n)])
    return np.r_[z[z < z1 - 1e-9], z1]


def _section(mesh, z):
    path = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    return unary_union(path.to_2D(to_2D=np.eye(4))[0].polygons_full)


def test_each_level_of_the_wall_is_the_sections_mitred_offset():
    """At the sampled heights (a layer's groove, a quarter, its middle) the mesh's section
    is the gear's section with every edge moved out by the wall's offset, corners mitred
    (shapely's buffer, exact): equal to rounding (1e-9 um^2)."""
    spec = GearSpec()
    poly = gear_polygon(spec)
    z0 = -spec.height / 2
    mesh = striated_prism(poly, z0, z0 + spec.height, STEP, DEPTH)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    np.testing.assert_allclose(mesh.bounds[:, 2], [z0, z0 + spec.height], atol=1e-12)
    lev = _levels(z0, z0 + spec.height)
    for k in (1, 2, 4, LEVELS_PER_LAYER * 20 + 4):
        z = lev[k]
        want = poly.buffer(float(wall_offset(z, z0, STEP, DEPTH)), join_style="mitre", mitre_limit=10.0)
        assert _section(mesh, z).symmetric_difference(want).area < 1e-9, k
    # the scallops are there: the middle of a layer reaches 0.1 (1 - m) = 0.023 um out
    assert _section(mesh, z0 + 0.5 * STEP).area - poly.area > 0.02 * poly.length


def test_the_volume_is_the_integral_of_the_offset_sections():
    """Between two levels the offset is linear in z and a mitred section's area quadratic in
    it, so Simpson's rule over each level pair is exact: the mesh's volume equals it to
    1e-9 (relative); near the CAD's (the profile's chords, within 0.5 %)."""
    spec = GearSpec(height=2.0)
    poly = gear_polygon(spec)
    mesh = striated_prism(poly, 0.0, 2.0, STEP, DEPTH)
    z = _levels(0.0, 2.0)
    area = lambda zz: poly.buffer(float(wall_offset(zz, 0.0, STEP, DEPTH)), join_style="mitre",  # noqa: E731
                                  mitre_limit=10.0).area
    vol = 0.0
    for lo, hi in zip(z[:-1], z[1:]):
        d_lo, d_hi = wall_offset(lo, 0.0, STEP, DEPTH), wall_offset(hi, 0.0, STEP, DEPTH)
        mid = poly.buffer(float((d_lo + d_hi) / 2), join_style="mitre", mitre_limit=10.0).area
        vol += (hi - lo) / 6 * (area(lo) + 4 * mid + area(hi))
    assert mesh.volume == pytest.approx(vol, rel=1e-9)
    assert abs(mesh.volume / (poly.area * 2.0) - 1) < 0.005            # and near the CAD's


def test_the_printed_gear_keeps_its_features_and_other_models_are_refused():
    g = build_gear()
    s = striated(g, STEP, DEPTH)
    np.testing.assert_array_equal(s.feature_points, g.feature_points)
    assert s.base_z == g.base_z and len(s.mesh.vertices) > 20 * len(g.mesh.vertices)
    assert len(s.symmetries) == len(g.symmetries)                    # 11.2 um: 56 whole layers
    odd = striated(g, 0.3, DEPTH)                                    # 37 and a third
    assert len(odd.symmetries) == len(g.symmetries) // 2 and np.all(odd.symmetries[:, 2, 2] > 0)
    box = ObjectModel(mesh=trimesh.creation.box(extents=(2, 2, 2)), feature_names=[],
                      feature_points=np.zeros((0, 3)))
    with pytest.raises(ConfigError) as e:
        striated(box, STEP, DEPTH)
    assert e.value.field == "faults.part.striation_step_um"
    # a step without a depth (or a depth without a step) is no fault; both with rounding,
    # or a step under 0.05 um, are refused
    assert not PartFaults(striation_step_um=0.2).active and not PartFaults(striation_depth_um=0.1).active
    assert PartFaults(striation_step_um=0.2, striation_depth_um=0.1).knobs() == \
        {"striation_step_um": 0.2, "striation_depth_um": 0.1}
    for bad in ({"striation_step_um": 0.2, "striation_depth_um": 0.1, "edge_radius_um": 0.2},
                {"striation_step_um": 0.01, "striation_depth_um": 0.1}, {"striation_depth_um": 0.5}):
        with pytest.raises(ConfigError) as e:
            PartFaults(**bad)
        assert e.value.field.startswith("faults.part.striation_"), bad
