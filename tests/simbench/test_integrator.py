"""The ``brightfield`` integrator against Mitsuba's stock ``path``: tiny films, fixed seeds,
statistical comparisons (simbench/integrator.py)."""
import math

import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics
from scenes.gear import build_gear

mi = pytest.importorskip("mitsuba")
from simbench.backend import mitsuba  # noqa: E402
from simbench.imaging import background_radiance  # noqa: E402
from simbench.scene import SceneHandle  # noqa: E402

mi = mitsuba()
from simbench.integrator import BrightfieldIntegrator, korobov_generator  # noqa: E402

OPT = Optics()
UM = 0.074


def micro(w, h, um_per_px, cu, cv, optics=OPT):
    return Microscope(optics=optics, camera=Camera(width=w, height=h, principal_point=(cu, cv),
                                                   pixel_pitch_um=um_per_px * optics.magnification))


def render(h, integrator, spp, seed):
    return np.asarray(mi.render(h.scene, sensor=h.sensor, integrator=integrator, spp=spp, seed=seed),
                      dtype=np.float64)[..., 0]


def test_plugin_is_registered_and_checks_its_properties():
    ig = mi.load_dict({"type": "brightfield", "max_depth": 7})
    assert isinstance(ig, BrightfieldIntegrator) and ig.max_depth == 7
    for bad in ({"reflection": "sometimes"}, {"condenser": "lamp"}, {"cone_fraction": 1.0},
                {"split": -1}, {"split_min_r": 2.0}, {"rings": 0}, {"defensive": 0.0}):
        with pytest.raises(Exception):
            mi.load_dict({"type": "brightfield", **bad})


def test_korobov_generator_is_coprime():
    for n in range(1, 200):
        g = korobov_generator(n)
        assert 0 < g <= max(1, n - 1) and math.gcd(g, n) == 1
    assert korobov_generator(89) == 55       # Fibonacci lattice for Fibonacci n


@pytest.mark.parametrize("substrate", [False, True])
def test_background_equals_the_analytic_value(substrate):
    """An empty field: the pupil strata make the background exact (no pupil noise, no
    Fresnel choice), with the eta^2 radiance scaling of the slide's interface."""
    m = micro(24, 24, UM, 11.5, 11.5)
    h = SceneHandle.build(None, m, substrate=substrate, spp=8, integrator="brightfield")
    h.set_frame(np.eye(3), np.array([0.0, 0.0, -5.0]), focal_z=0.0)
    img = h.render(seed=1).astype(np.float64)
    expect = background_radiance(OPT, substrate)
    assert img.mean() == pytest.approx(expect, rel=2e-4)
    assert img.std() / img.mean() < 1e-3
    # the sensor's own pupil sampling through Mitsuba's render loop (the integrator's sample())
    ig = mi.load_dict({"type": "brightfield", "pupil": "sensor"})
    img = render(h, ig, 256, 2)
    assert img.mean() == pytest.approx(expect, rel=0.01)


@pytest.fixture(scope="module")
def tooth_crop():
    """Mean images on a 24x24 crop at a tooth (tip, flanks, wall halo), focus mid-height,
    from 8 seeds of each integrator: path at 256 spp, brightfield at 64 spp."""
    m = micro(24, 24, UM, 12 - 8.3 / UM, 11.5)
    h = SceneHandle.build(build_gear(), m, substrate=True, spp=64, integrator="brightfield")
    h.set_frame(np.eye(3), np.zeros(3), focal_z=0.0)
    path = mi.load_dict({"type": "path", "max_depth": 12})
    bf = h.scene.integrator()
    seeds = range(10, 18)
    P = np.array([render(h, path, 256, s) for s in seeds])
    B = np.array([render(h, bf, 64, s) for s in seeds])
    P16 = np.array([render(h, path, 64, s) for s in seeds])
    return P, B, P16


def test_mean_image_equals_the_stock_path_tracer(tooth_crop):
    """No bias beyond the stated tolerance: over the crop within 0.5 % (and 4 standard
    errors), in 4x4 blocks of 6x6 px within 4 standard errors + 1 %, per pixel z-scores
    distributed as for two unbiased estimators (t with 14 dof: rms ~ 1.08)."""
    P, B, _ = tooth_crop
    n = len(P)
    tp, tb = P.mean(axis=(1, 2)), B.mean(axis=(1, 2))
    d = tb.mean() - tp.mean()
    se = math.sqrt(tp.var(ddof=1) / n + tb.var(ddof=1) / n)
    assert abs(d) < 4 * se + 1e-9 or abs(d) / tp.mean() < 0.002
    assert abs(d) / tp.mean() < 0.005

    def blocks(a):
        return a.reshape(n, 4, 6, 4, 6).mean(axis=(2, 4))
    bp, bb = blocks(P), blocks(B)
    db = bb.mean(0) - bp.mean(0)
    seb = np.sqrt(bp.var(0, ddof=1) / n + bb.var(0, ddof=1) / n)
    assert np.all(np.abs(db) < 4 * seb + 0.01 * bp.mean(0)), np.abs(db / seb).max()
    z = (B.mean(0) - P.mean(0)) / np.maximum(np.sqrt(P.var(0, ddof=1) / n + B.var(0, ddof=1) / n), 1e-9)
    assert 0.7 < np.sqrt(np.mean(z ** 2)) < 1.35
    assert np.mean(np.abs(z) > 4) < 0.02
    # the crop is not trivial: dark rims and halos around the background level
    assert P.mean(0).max() > 1.1 * P.mean(0).min()


def test_noise_is_lower_at_equal_spp(tooth_crop):
    """At 64 spp each, brightfield's per-pixel seed-to-seed std is well below path's."""
    _, B, P64 = tooth_crop
    sd_b = np.sqrt(B.var(0, ddof=1).mean())
    sd_p = np.sqrt(P64.var(0, ddof=1).mean())
    assert sd_b < 0.5 * sd_p, (sd_b, sd_p)


def test_reflection_branches_matter_and_the_drop_is_small():
    """Dropping every partial reflection loses the grazing reflections off the walls
    (a bias of several %); dropping only those heading away from the condenser is
    within noise of sampling them all."""
    m = micro(16, 16, UM, 8 - 8.3 / UM, 7.5)
    h = SceneHandle.build(build_gear(), m, substrate=True, spp=64, integrator="brightfield")
    h.set_frame(np.eye(3), np.zeros(3), focal_z=0.0)
    means = {}
    for mode in ("toward", "all", "none"):
        ig = mi.load_dict({"type": "brightfield", "reflection": mode})
        means[mode] = np.array([render(h, ig, 64, s).mean() for s in range(20, 26)])
    ref = means["all"].mean()
    se = math.sqrt(means["all"].var(ddof=1) / 6 + means["toward"].var(ddof=1) / 6)
    assert abs(means["toward"].mean() - ref) < 4 * se + 1e-3 * ref
    assert means["none"].mean() < ref * 0.97


def test_no_kernel_recompilation_after_the_first_frames():
    import drjit as dr
    from scenes.geometry import euler_zyx_to_matrix
    m = micro(40, 30, 0.3, 19.5, 14.5)
    h = SceneHandle.build(build_gear(), m, substrate=True, spp=8, integrator="brightfield")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        for k in range(4):
            h.set_frame(euler_zyx_to_matrix(3.0 * k, 1.0 * k, -0.5 * k),
                        np.array([0.1 * k, -0.2 * k, 0.7 * k]), focal_z=-1.0 + 0.9 * k)
            h.render(seed=k)
            hist = dr.kernel_history()
            if k >= 2:
                misses = [e for e in hist if e.get("type") == dr.KernelType.JIT and not e.get("cache_hit")]
                assert not misses, f"frame {k} compiled {len(misses)} new kernels"
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
