"""The condenser out of alignment (scenes.faults.CondenserFaults) against ray optics: a
tilted cone shears a defocused edge by dz tan(tilt), a wrong aperture widens its blur
as the cone, and the background keeps the analytic level of the true cone."""
import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics
from scenes.faults import CondenserFaults

mi = pytest.importorskip("mitsuba")
from simbench.imaging import background_radiance, fresnel_transmittance  # noqa: E402
from simbench.scene import SceneHandle  # noqa: E402

OPT = Optics()


def micro(w, h, um_per_px, cu, cv):
    return Microscope(optics=OPT, camera=Camera(width=w, height=h, principal_point=(cu, cv),
                                                pixel_pitch_um=um_per_px * OPT.magnification))


def lit_directions(cond: CondenserFaults, n=400_000, seed=0):
    """Pupil samples rho (uniform over the objective's NA disk, as the sensor draws them)
    whose direction lies in the condenser's (tilted) cone, and their unit directions."""
    rng = np.random.default_rng(seed)
    r = OPT.na_objective * np.sqrt(rng.random(n))
    phi = rng.uniform(0, 2 * np.pi, n)
    rho = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    s = rho / OPT.n_medium
    d = np.c_[s, np.sqrt(1 - (s ** 2).sum(1))]
    cos_c = np.sqrt(1 - (cond.na(OPT.na_condenser) / OPT.n_medium) ** 2)
    lit = d @ cond.axis() >= cos_c
    return rho[lit], d[lit], lit.mean()


def edge_from_rays(dz, cond, axis=0):
    """Exact ray optics of a black half-plane x > 0 (y > 0 for ``axis`` 1) at dz above the
    focal plane: a focal point x is lit by the cone's rays that pass the plane at
    x + dz d_x / d_z < 0, so the edge's profile is the distribution of -dz d_x / d_z. Its
    50 % point and 10-90 % width."""
    _, d, _ = lit_directions(cond)
    q = np.quantile(-dz * d[:, axis] / d[:, 2], [0.1, 0.5, 0.9])
    return q[1], q[2] - q[0]


def edge_from_render(dz, cond, spp=256, axis=0):
    """The rendered edge of the half-plane x > 0 (y > 0 for ``axis`` 1, the image's rows):
    its 50 % point and 10-90 % width along that axis."""
    um = 0.05
    m = micro(160, 16, um, 79.5, 7.5) if axis == 0 else micro(16, 160, um, 7.5, 79.5)
    shift = [50.0, 0.0, 0.0] if axis == 0 else [0.0, 50.0, 0.0]
    knife = {"knife": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.0},
                       "to_world": mi.ScalarTransform4f().translate(shift).scale([50.0, 50.0, 1.0])}}
    h = SceneHandle.build(None, m, substrate=False, spp=spp, extra_shapes=knife, condenser=cond,
                          integrator="brightfield")
    h.set_frame(np.eye(3), np.array([0.0, 0.0, -30.0]), focal_z=-dz, start_z=-dz - 5.0)
    prof = h.render(seed=3).mean(axis=axis)
    prof = np.maximum.accumulate((prof / prof[:10].mean())[::-1])[::-1]   # monotone envelope
    x = (np.arange(160) - 79.5) * um
    at = lambda f: np.interp(-f, -prof, x)  # noqa: E731  (where the profile falls to f)
    return at(0.5), at(0.1) - at(0.9)


@pytest.mark.parametrize("azimuth,axis", [(0.0, 0), (180.0, 0), (90.0, 1), (90.0, 0)])
@pytest.mark.parametrize("dz", [-3.0, 3.0])
def test_a_tilted_condenser_shears_a_defocused_edge(dz, azimuth, axis):
    """Tilt 10 deg: the image of an edge across ``axis`` (x, or y: the rows) moves by
    -dz tan(tilt) (cos, sin)(azimuth) (0.53 um at 3 um). Margin 0.05 um: the cases render
    within 0.013 um of the exact ray optics at these samples (16 lines, 256 spp; the rays'
    own quantile within 0.005); a flipped azimuth, y or defocus sign errs by 1.06 um, a
    dropped tilt by 0.53; an x-edge under azimuth 90 deg does not move."""
    cond = CondenserFaults(tilt_deg=10.0, azimuth_deg=azimuth)
    mid, _ = edge_from_render(dz, cond, axis=axis)
    expect, _ = edge_from_rays(dz, cond, axis=axis)
    trig = np.cos if axis == 0 else np.sin
    assert expect == pytest.approx(-dz * np.tan(np.radians(10.0)) * trig(np.radians(azimuth)), abs=0.03)
    assert mid == pytest.approx(expect, abs=0.05), (mid, expect)


def test_a_wider_condenser_aperture_widens_the_defocused_edge_as_its_cone():
    """Aperture +30 %: the 10-90 % width of an edge 3 um from focus grows as the cone's
    (1.46 against 1.12 um); each within 5 % of the exact ray optics (they render within
    1 %); a width that ignored the error would miss by 24 %."""
    wide = CondenserFaults(aperture_error_pct=30.0)
    w0, w1 = edge_from_render(3.0, CondenserFaults())[1], edge_from_render(3.0, wide)[1]
    e0, e1 = edge_from_rays(3.0, CondenserFaults())[1], edge_from_rays(3.0, wide)[1]
    assert e1 / e0 > 1.25
    assert w0 == pytest.approx(e0, rel=0.05) and w1 == pytest.approx(e1, rel=0.05), (w0, e0, w1, e1)


@pytest.mark.parametrize("substrate", [False, True])
def test_the_background_formula_of_a_tilted_cone_against_sampled_directions(substrate):
    """background_radiance's lit share of each pupil circle, against counting pupil samples
    whose direction lies in the cone (400 000 samples: standard error ~0.3 % of the lit
    share; margin 1.5 %). The tilt lowers it by ~cos(tilt) (9 % at 25 deg), so a formula
    that ignores the tilt fails."""
    cond = CondenserFaults(tilt_deg=25.0, azimuth_deg=40.0)
    rho, _, lit = lit_directions(cond)
    if substrate:
        ng, nm = OPT.n_substrate, OPT.n_medium
        T = fresnel_transmittance(np.sqrt(1 - ((rho ** 2).sum(1)) / ng ** 2), ng, nm)
        expect = (ng / nm) ** 2 * lit * T.mean()
    else:
        expect = lit
    got = background_radiance(OPT, substrate, cone_tilt_deg=25.0)
    assert got == pytest.approx(expect, rel=0.015)
    assert background_radiance(OPT, substrate) / got > 1.07


def test_the_rendered_background_of_a_tilted_condenser_is_the_analytic_one():
    """An empty field on the slide, cone tilted 20 deg: the brightfield integrator's mean
    against background_radiance of the tilted cone. Margin 0.5 %: the cone's pixels carry
    no pupil noise but the tilted cone straddles the pupil strata (measured scatter
    between seeds ~0.05 %); the untilted level is 5 % higher."""
    cond = CondenserFaults(tilt_deg=20.0, azimuth_deg=-60.0)
    m = micro(32, 32, 0.074, 15.5, 15.5)
    h = SceneHandle.build(None, m, substrate=True, spp=256, condenser=cond, integrator="brightfield")
    h.set_frame(np.eye(3), np.zeros(3), focal_z=3.0)
    got = float(h.render(seed=1).mean())
    expect = background_radiance(OPT, True, cone_tilt_deg=20.0)
    assert got == pytest.approx(expect, rel=0.005)
    assert background_radiance(OPT, True) / expect > 1.04
