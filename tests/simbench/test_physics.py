"""Image formation checked against optical laws, on tiny films with fixed seeds."""
import numpy as np
import pytest
import trimesh

from scenes.camera import Camera, Microscope, Optics, project
from scenes.gear import build_gear
from scenes.model import ObjectModel

mi = pytest.importorskip("mitsuba")
from simbench.imaging import background_radiance, airy_psf  # noqa: E402
from simbench.scene import SceneHandle  # noqa: E402

OPT = Optics()


def micro(w, h, um_per_px, cu, cv, optics=OPT):
    return Microscope(optics=optics, camera=Camera(width=w, height=h, principal_point=(cu, cv),
                                                   pixel_pitch_um=um_per_px * optics.magnification))


def esf_width_10_90(x, profile):
    """10-90 % width of a falling edge profile (1 -> 0)."""
    p = np.maximum.accumulate(profile[::-1])[::-1]  # monotone envelope against noise
    x90 = np.interp(-0.9, -p, x)
    x10 = np.interp(-0.1, -p, x)
    return x10 - x90


def analytic_knife_width(dz, optics, n=400_000, seed=0, law="tan"):
    """Exact ray-optics 10-90 % width for a black half-plane |dz| from focus: each ray of
    the condenser cone (uniform in projected solid angle) shifts by |dz| tan(theta) at the
    knife plane (``law="sin"``: |dz| sin(theta), the planted-bug neighbour)."""
    rng = np.random.default_rng(seed)
    r = optics.na_condenser * np.sqrt(rng.random(n))     # lit part of the pupil, uniform
    phi = rng.uniform(0, 2 * np.pi, n)
    s = r / optics.n_medium
    slope = s / np.sqrt(1 - s * s) if law == "tan" else s
    offset = abs(dz) * slope * np.cos(phi)                # lateral shift at the knife plane
    q = np.quantile(offset, [0.1, 0.9])
    return q[1] - q[0]


def _knife_widths(optics, dzs, um=0.05, spp=512):
    m = micro(200, 4, um, 99.5, 1.5, optics)
    knife = {"knife": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.0},
                       "to_world": mi.ScalarTransform4f().translate([50.0, 0.0, 0.0]).scale([50.0, 50.0, 1.0])}}
    h = SceneHandle.build(None, m, substrate=False, spp=spp, extra_shapes=knife)
    x = (np.arange(200) - 99.5) * um
    out = {}
    for dz in dzs:
        h.set_frame(np.eye(3), np.array([0.0, 0.0, -30.0]), focal_z=-dz, start_z=-dz - 5.0)
        prof = h.render(seed=3).mean(axis=0)
        out[dz] = esf_width_10_90(x, prof / prof[:20].mean())
    return out


def test_knife_edge_blur_grows_as_dz_tan_theta():
    """A black half-plane |dz| from focus: its edge's 10-90 % width against the exact ray
    optics of the condenser cone, at two condenser apertures and two defocus each. The
    tolerance, 6 %, covers the 4-row film's Monte Carlo and the 10-90 % read-off (the
    widths land within 3.5 % of the law). At NA_c 0.35 a |dz| sin(theta) law would be 2 %
    off, inside it; at NA_c 1.1 it would be 27 % off, so only the tan law passes both."""
    wide = Optics(na_condenser=1.1)
    assert analytic_knife_width(2.0, wide, law="sin") < 0.8 * analytic_knife_width(2.0, wide)
    w35 = _knife_widths(OPT, (4.0, 8.0))
    w110 = _knife_widths(wide, (1.0, 2.0))
    for optics, widths in ((OPT, w35), (wide, w110)):
        for dz, w in widths.items():
            assert w == pytest.approx(analytic_knife_width(dz, optics), rel=0.06), (optics, dz, w)
    assert w35[8.0] / w35[4.0] == pytest.approx(2.0, rel=0.06)
    assert w110[2.0] / w110[1.0] == pytest.approx(2.0, rel=0.06)


def test_an_asymmetric_target_lands_where_the_projection_puts_it():
    """A black 6 x 2.4 um sheet off the axis, in focus, on a 120 x 64 px film whose
    principal point is off-centre: the rendered sheet's edges (where each row and column
    profile crosses half the background, interpolated between pixel centres: exact for
    a pixel-integrated straight edge) fall within 0.25 px of where ``project`` puts the
    sheet's corners. A u/v transpose anywhere between the projection and the rendered
    array, or a flipped axis, moves them by tens of pixels."""
    um = 0.074
    m = micro(120, 64, um, 50.5, 35.5)
    cx, cy, a, b = 2.0, -1.0, 3.0, 1.2
    sheet = {"sheet": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.0},
                       "to_world": mi.ScalarTransform4f().translate([cx, cy, 0.0]).scale([a, b, 1.0])}}
    h = SceneHandle.build(None, m, substrate=False, spp=64, extra_shapes=sheet)
    h.set_frame(np.eye(3), np.array([0.0, 0.0, -30.0]), focal_z=0.0, start_z=-5.0)
    img = h.render(seed=4)
    img = img / np.median(img[:, :20])
    corners = np.array([[cx - a, cy - b, 0.0], [cx + a, cy + b, 0.0]])
    (u0, v0), (u1, v1) = project(corners, np.eye(3), np.zeros(3), m)

    def crossings(profile):
        p = np.asarray(profile, float) - 0.5
        k = np.flatnonzero(np.sign(p[:-1]) != np.sign(p[1:]))
        return [i + p[i] / (p[i] - p[i + 1]) for i in k]

    row = int(round(0.5 * (v0 + v1)))
    col = int(round(0.5 * (u0 + u1)))
    assert np.allclose(crossings(img[row]), [u0, u1], atol=0.25), (crossings(img[row]), u0, u1)
    assert np.allclose(crossings(img[:, col]), [v0, v1], atol=0.25), (crossings(img[:, col]), v0, v1)


def test_background_level_equals_the_analytic_value():
    for substrate in (False, True):
        m = micro(32, 32, 0.074, 15.5, 15.5)
        h = SceneHandle.build(None, m, substrate=substrate, spp=256)
        h.set_frame(np.eye(3), np.array([0.0, 0.0, -5.0]), focal_z=0.0)
        img = h.render(seed=1)
        expect = background_radiance(OPT, substrate)
        # 1024 pixels x 256 spp: the standard error of the mean is ~0.2 %
        assert img.mean() == pytest.approx(expect, rel=0.01), substrate
    assert background_radiance(OPT, False) == pytest.approx((OPT.na_condenser / OPT.na_objective) ** 2)


def box_edge_profile(focal_z):
    box = trimesh.creation.box(extents=(40.0, 40.0, 6.0))
    model = ObjectModel(mesh=box, feature_names=[], feature_points=np.zeros((0, 3)))
    um = 0.074
    m = micro(120, 6, um, 60 - 20.0 / um, 2.5)     # the box's edge x = 20 um at u = 60
    h = SceneHandle.build(model, m, substrate=False, spp=1024)
    h.set_frame(np.eye(3), np.zeros(3), focal_z)
    prof = h.render(seed=5).mean(axis=0)
    x = (np.arange(120) - m.camera.center[0]) * um - 20.0   # distance from the edge, > 0 outside
    return x, prof


def test_becke_line_moves_into_the_denser_medium_when_focusing_downstream():
    """Becke's rule: moving the focus along the light's direction of travel (on an
    upright microscope: raising the objective) moves the bright line into the
    higher-index medium; moving it against the light moves it out. Here the
    light travels from the condenser (+z) towards the objective (-z): the
    object (n 1.52 in water, z in [-3, 3]) focused below shows its bright line
    inside, focused above, outside."""
    x, below = box_edge_profile(-4.5)
    x, above = box_edge_profile(+4.5)
    assert x[np.argmax(below)] < -0.2       # inside the object
    assert x[np.argmax(above)] > 0.2        # outside, in the water
    for p in (below, above):                # a real line: well above the background
        assert p.max() > 1.03 * np.median(p[-10:])   # against the water background


def _edge(profile):
    """Sub-pixel position of the largest gradient of a 1-D profile."""
    g = np.abs(np.gradient(np.asarray(profile, dtype=float)))
    i = int(np.clip(np.argmax(g), 1, len(g) - 2))
    a, b, c = g[i - 1], g[i], g[i + 1]
    den = a - 2 * b + c
    return i + (0.5 * (a - c) / den if den != 0 else 0.0)


def test_projected_features_fall_on_rendered_corners_at_focus():
    """Tooth-tip corners of the top face, in focus: the ground-truth projection
    against the corner where the rendered edges meet (edges located at the
    largest intensity gradient: the tip arc row by row, the two flanks column
    by column as straight lines)."""
    model = build_gear()
    um = 0.074
    names = ["t00_tip_a_top", "t00_tip_b_top"]
    pts = model.feature_points[model.feature_index(names)]
    m = micro(96, 96, um, 48 - 8.0 / um, 47.5)
    h = SceneHandle.build(model, m, substrate=True, spp=256)
    top = model.feature_points[:, 2].max()
    h.set_frame(np.eye(3), np.zeros(3), focal_z=top)
    from simbench.imaging import apply_psf
    img = apply_psf(h.render(seed=2), airy_psf(OPT.na_objective, OPT.wavelength_um, um))
    uv = project(pts, np.eye(3), np.zeros(3), m)
    # the tip (an arc): edge column per row, fitted by a parabola in v
    rows = np.arange(34, 62)
    tip_u = np.array([50 + _edge(img[r, 50:75]) for r in rows])
    arc = np.polyfit(rows, tip_u, 2)
    # the arc is where the CAD says it is (x = sqrt(r_tip^2 - y^2))
    y = (rows - m.camera.center[1]) * um
    expect_u = np.sqrt(model.info["tip_radius"] ** 2 - y ** 2) / um + m.camera.center[0]
    assert np.abs(tip_u - expect_u).max() < 1.0
    cols = np.arange(40, 57)
    for k, (lo, hi) in enumerate(((15, 45), (50, 80))):
        flank = np.polyfit(cols, [lo + _edge(img[lo:hi, c]) for c in cols], 1)
        v = np.polyval(flank, uv[k, 0])
        for _ in range(5):                       # intersect flank line and arc
            u = np.polyval(arc, v)
            v = np.polyval(flank, u)
        assert np.hypot(u - uv[k, 0], v - uv[k, 1]) <= 1.0, (names[k], (u, v), uv[k])


def test_no_kernel_recompilation_after_the_first_frame():
    """The stock path tracer: frames after the first two (the first compiles, the
    second warms) reuse their kernels. Measured in a fresh interpreter
    (recompile_probe.py)."""
    from recompile_probe_runner import probe
    probe({"film": [40, 30, 0.3], "spp": 4})
