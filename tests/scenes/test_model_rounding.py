"""A printed part's rounded edges (ObjectModel.rounded, faults.part.edge_radius_um) against
exact solid geometry: the rounded box's volume and support, the gear's cross-section as
the 2-D opening of its outline, the features and base kept, and the refusals."""
import numpy as np
import pytest
from shapely.ops import unary_union
import trimesh

from scenes.errors import ConfigError
from scenes.gear import GearSpec, build_gear
from scenes.model import ROUNDING_SEGMENTS, ObjectModel

pytest.importorskip("manifold3d")


def box(a, b, c):
    mesh = trimesh.creation.box(extents=(a, b, c))
    corners = np.array([[x, y, z] for x in (-a / 2, a / 2) for y in (-b / 2, b / 2) for z in (-c / 2, c / 2)])
    return ObjectModel(mesh=mesh, feature_names=[f"c{i}" for i in range(8)], feature_points=corners,
                       base_z=-c / 2)


def test_a_rounded_box_has_the_volume_and_reach_of_the_exact_one():
    """A 4 x 3 x 2 um box, radius 0.5 um: the exact rounded box (its core, faces pushed out
    by r, quarter cylinders on the edges, spheres at the corners) has volume 22.236 um^3, a
    loss of 1.764 um^3. The polyhedral ball (24 segments) loses within 5 % of it (4.2 %
    here); a radius off by 10 % moves the loss by 19 %. Along a corner's diagonal the part
    reaches (a + b + c)/2/sqrt(3) - r (sqrt(3) - 1), within the facets' sag r (1 - cos
    7.5 deg) = 0.004 um; along an axis it reaches the face, as the faces stay."""
    a, b, c, r = 4.0, 3.0, 2.0, 0.5
    m = box(a, b, c).rounded(r)
    core = (a - 2 * r) * (b - 2 * r) * (c - 2 * r)
    exact = core + 2 * r * ((a - 2 * r) * (b - 2 * r) + (b - 2 * r) * (c - 2 * r) + (a - 2 * r) * (c - 2 * r)) \
        + np.pi * r * r * ((a - 2 * r) + (b - 2 * r) + (c - 2 * r)) + 4 / 3 * np.pi * r ** 3
    assert (a * b * c - m.mesh.volume) == pytest.approx(a * b * c - exact, rel=0.05)
    assert m.mesh.is_watertight and m.mesh.volume > 0
    d = np.array([1.0, 1.0, 1.0]) / np.sqrt(3)
    reach = float((m.mesh.vertices @ d).max())
    sag = r * (1 - np.cos(np.pi / ROUNDING_SEGMENTS))
    assert (a + b + c) / 2 / np.sqrt(3) - r * (np.sqrt(3) - 1) - sag - 1e-6 <= reach
    assert reach <= (a + b + c) / 2 / np.sqrt(3) - r * (np.sqrt(3) - 1) + 1e-6
    np.testing.assert_allclose(m.mesh.bounds, [[-a / 2, -b / 2, -c / 2], [a / 2, b / 2, c / 2]], atol=1e-5)
    # what stays: the corners as named points, the base plane
    np.testing.assert_array_equal(m.feature_points, box(a, b, c).feature_points)
    assert m.base_z == -c / 2


def _section(mesh, z):
    """The solid's cross-section at height z, as a shapely (multi)polygon in model x-y."""
    path = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    return unary_union(path.to_2D(to_2D=np.eye(4))[0].polygons_full)


def test_the_rounded_gears_section_is_the_opening_of_its_outline():
    """Mid-height, away from the top and bottom edges, the rounded gear's cross-section is
    its CAD section opened in 2-D (eroded by r, dilated by r: the tooth tips' convex
    corners rounded, the roots and the bore kept), computed exactly by shapely: they
    differ by 0.023 um^2 over the 88 um outline (0.3 nm on average, the ball's facets);
    margin 0.1 um^2, where the sharp outline differs by 0.56. Just under the top the
    section is the outline eroded by r (within 2 % of its area, 0.6 % measured: the cap's
    last facet), 44.6 um^2 smaller than the sharp one."""
    r = 0.5
    spec = GearSpec()
    g = build_gear(spec)
    m = g.rounded(r)
    sharp = _section(g.mesh, 0.0)
    opened = sharp.buffer(-r, quad_segs=64).buffer(r, quad_segs=64)
    mid = _section(m.mesh, 0.0)
    assert mid.symmetric_difference(opened).area < 0.1
    assert sharp.symmetric_difference(opened).area > 0.4             # the test can tell
    top = _section(m.mesh, spec.height / 2 - 1e-3)
    eroded = sharp.buffer(-r, quad_segs=64)
    assert top.symmetric_difference(eroded).area < 0.02 * eroded.area
    assert sharp.area - eroded.area > 40.0
    # the base plane stays where the CAD has it
    assert m.mesh.bounds[0, 2] == pytest.approx(g.base_z, abs=1e-5)


def test_a_radius_that_takes_a_feature_away_is_refused():
    """A 4 x 1 x 2 um slab rounded by 0.6 um (more than half its 1 um width): the opening
    takes it away or leaves its corners far off; refused, naming the field."""
    with pytest.raises(ConfigError) as e:
        box(4.0, 1.0, 2.0).rounded(0.6, name="faults.part.edge_radius_um")
    assert e.value.field == "faults.part.edge_radius_um"
    # without feature points to check: the core eroded away is refused, not returned as
    # the lone ball its Minkowski sum would be
    bare = ObjectModel(mesh=trimesh.creation.box(extents=(4.0, 1.0, 2.0)), feature_names=[],
                       feature_points=np.zeros((0, 3)), base_z=-1.0)
    with pytest.raises(ConfigError, match="pieces"):
        bare.rounded(0.6)
    with pytest.raises(ConfigError):
        box(4.0, 3.0, 2.0).rounded(0.0)
