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
from simbench.integrator import BrightfieldIntegrator, korobov_generator, tile_generator  # noqa: E402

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
                {"split": -1}, {"split_min_r": 2.0}, {"rings": 0}, {"defensive": 0.0},
                {"pupil_tile": 0}, {"pupil_tile": 9}, {"background_spp": 1},
                {"quiet_sd": 1.0}, {"quiet_margin": -1}):
        # Mitsuba wraps the plugin's ValueError; its message must name the property
        (key,) = bad
        with pytest.raises(RuntimeError, match=rf"ValueError: brightfield: {key}\b"):
            mi.load_dict({"type": "brightfield", **bad})


def test_korobov_generator_is_coprime():
    for n in range(1, 200):
        g = korobov_generator(n)
        assert 0 < g <= max(1, n - 1) and math.gcd(g, n) == 1
    assert korobov_generator(89) == 55       # Fibonacci lattice for Fibonacci n


def test_tile_generator_keeps_each_pixels_lattice():
    for n in (1, 2, 5, 13, 23, 25, 47):
        for b in (1, 4, 16, 64):
            G = tile_generator(n, b)
            assert math.gcd(G, b * n) == 1
            assert G % n == korobov_generator(n) % n


@pytest.mark.parametrize("tile", [1, 4, 8])
def test_pupil_points_of_a_tile_interleave_one_fine_lattice(tile):
    """Each pixel's cone and annulus samples are its stratum's n-point rank-1 lattice
    shifted (uniform, so unbiased); with tiles the t x t pixels of a tile share the
    shift and together hold the t^2 n-point lattice (every point once)."""
    import drjit as dr
    ig = mi.load_dict({"type": "brightfield", "pupil_tile": tile})
    n_c, n_a = 5, 13
    spp = n_c + n_a
    W = 16
    npx = W * 8                                         # two rows of 8x8 tiles
    idx = np.arange(npx * spp)
    pix, j = idx // spp, idx % spp
    px, py = pix % W, pix // W
    seed = mi.UInt32(7)
    in_c, x, y = ig._pupil_unit(seed, mi.UInt32(px.astype(np.uint32)), mi.UInt32(py.astype(np.uint32)),
                                mi.UInt32(j.astype(np.uint32)), W, ig._lattice(n_c, n_a))
    dr.eval(in_c, x, y)
    in_c, x, y = np.asarray(in_c), np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    assert np.all((0 <= x) & (x < 1) & (0 <= y) & (y < 1))
    assert np.array_equal(in_c, j < n_c)
    for sel, n in ((in_c, n_c), (~in_c, n_a)):
        g = korobov_generator(n)
        for p in (0, 1, 9, W + 3):
            m = sel & (pix == p)
            xs, ys = x[m], y[m]
            # differences to the first point are lattice vectors (k/n, k g/n) mod 1
            dk = np.round((xs - xs[0]) * n) % n
            assert np.allclose(((xs - xs[0]) * n - np.round((xs - xs[0]) * n)), 0, atol=1e-4)
            assert sorted(dk.astype(int)) == list(range(n))
            dy = (ys - ys[0] - dk * g / n) % 1.0
            assert np.allclose(np.minimum(dy, 1 - dy), 0, atol=1e-4)
        if tile > 1:
            # one tile: its t^2 pixels' points are t^2 n distinct points of one x-grid
            t = tile
            mt = sel & (px < t) & (py < t)
            m_all = t * t * n
            frac = (x[mt] - x[mt].min()) * m_all
            assert np.allclose(frac - np.round(frac), 0, atol=2e-3)
            assert len(np.unique(np.round(frac).astype(int) % m_all)) == m_all
            # and two tiles take independent shifts
            other = sel & (px >= t) & (px < 2 * t) & (py < t)
            off = ((x[other].min() - x[mt].min()) * m_all) % 1.0
            assert 1e-3 < off < 1 - 1e-3
        else:
            # no tiles: neighbouring pixels are shifted independently
            a, b = sel & (pix == 0), sel & (pix == 1)
            off = ((x[b].min() - x[a].min()) * n) % 1.0
            assert 1e-3 < off < 1 - 1e-3


def test_plan_from_pilot_matches_a_per_stratum_loop():
    """The vectorised Neyman plan (one bincount pass) against the plain per-stratum loop."""
    ig = mi.load_dict({"type": "brightfield", "rings": 16})
    rng = np.random.default_rng(3)
    P, M, K, frac_c = 300, 64, 16, 0.08
    st = rng.integers(0, K + 1, (P, M))
    st[:, :6] = 0
    st[st == 5] = 6                                     # an empty ring
    st[0, :] = 9                                        # a pixel with one stratum only
    vals = rng.random((P, M)) * (1 + st % 3)
    sd = np.zeros(K + 1)
    for s_ in range(K + 1):
        m = st == s_
        cnt = m.sum(axis=1)
        ok = cnt >= 2
        if not ok.any():
            continue
        mean = np.where(m, vals, 0).sum(axis=1) / np.maximum(cnt, 1)
        var = np.where(m, (vals - mean[:, None]) ** 2, 0).sum(axis=1) / np.maximum(cnt - 1, 1)
        sd[s_] = np.sqrt(var[ok].mean())
    a = np.array([frac_c] + [(1 - frac_c) / K] * K) * sd
    share = min(max(a[0] / a.sum(), 0.5 * ig.cone_fraction), 0.75)
    n_c = min(47, max(1, int(round(share * 48))))
    q = (1 - ig.defensive) * a[1:] / a[1:].sum() + ig.defensive / K
    got_nc, got_q = ig.plan_from_pilot(vals, st, 48, frac_c)
    assert got_nc == n_c
    assert np.allclose(got_q, q / q.sum(), rtol=1e-12, atol=1e-15)
    assert got_q[4] == pytest.approx(ig.defensive / K / (q.sum()))   # the empty ring keeps its floor


def test_quiet_pixels_are_the_empty_field_beyond_the_margin():
    """Pilot pixels with no within-stratum variance are quiet; a noisy one makes every
    cell within quiet_margin loud; the map covers the film's pixels."""
    ig = mi.load_dict({"type": "brightfield", "rings": 4, "quiet_margin": 16})
    st, rows, cols = 8, 6, 10
    P, M = rows * cols, 40
    strata = np.tile(np.arange(M) % 5, (P, 1))                  # cone and 4 rings
    values = np.where(strata == 0, 1.0, 0.0)                    # empty field: cone lit, rings dark
    noisy = 2 * cols + 7                                        # pilot cell (2, 7)
    values[noisy, strata[noisy] == 3] = [0.0, 1.0] * 4          # refracted light in ring 2
    q = ig.quiet_pixels(values, strata, (st, rows, cols), W=cols * st + 3, H=rows * st)
    assert q.shape == (rows * st, cols * st + 3)
    cells = q[::st, ::st][:, :cols]
    expect = np.ones((rows, cols), bool)
    expect[0:5, 5:10] = False                                   # 2 cells (16 px) around (2, 7)
    assert np.array_equal(cells, expect)
    # the last partial column belongs to the last cell
    assert np.array_equal(q[::st, cols * st:], np.repeat(expect[:, -1:], 3, axis=1))
    # the cone's small Fresnel variation is below quiet_sd; a larger one is not
    values2 = np.where(strata == 0, 1.0 + 0.001 * (np.arange(M) % 2), 0.0)
    assert ig.quiet_pixels(values2, strata, (st, rows, cols), cols * st, rows * st).all()
    values2[:, :] = np.where(strata == 0, 1.0 + 0.02 * (np.arange(M) % 2), 0.0)
    assert not ig.quiet_pixels(values2, strata, (st, rows, cols), cols * st, rows * st).any()


def test_quiet_pixels_keep_the_mean_image():
    """A film with the gear and a wide empty field (quiet pixels at background_spp):
    the same mean image as every pixel at spp, in the empty field and in blocks."""
    m = micro(72, 36, 0.6, 35.5, 17.5)
    h = SceneHandle.build(build_gear(), m, substrate=True, spp=16, integrator="brightfield")
    h.set_frame(np.eye(3), np.array([-10.0, 0.0, 0.0]), focal_z=2.0)
    on = mi.load_dict({"type": "brightfield", "background_spp": 4, "quiet_margin": 6})
    off = mi.load_dict({"type": "brightfield", "background_spp": 0})
    seeds = range(30, 38)
    A = np.array([render(h, on, 16, s) for s in seeds])
    frac = on.last_quiet_fraction
    B = np.array([render(h, off, 16, s) for s in seeds])
    assert 0.2 < frac < 0.9, frac                               # both classes present
    assert off.last_quiet_fraction == 0.0
    bg = background_radiance(OPT, True)
    n = len(A)
    far = np.abs(B.mean(0) / bg - 1) < 1e-3
    assert far.sum() > 100
    # the empty field: the same level; a little more noise (rare light refracted into
    # the cone from far out in the pupil, at 4 instead of 16 samples)
    fa, fb = A[:, far].mean(axis=1), B[:, far].mean(axis=1)
    assert abs(fa.mean() - fb.mean()) < 4 * math.sqrt(fa.var(ddof=1) / n + fb.var(ddof=1) / n) + 1e-5 * bg
    rms_a = np.sqrt(np.mean((A[:, far] / bg - 1) ** 2))
    rms_b = np.sqrt(np.mean((B[:, far] / bg - 1) ** 2))
    assert rms_a < 0.02 and rms_a < 4 * rms_b + 1e-4
    ta, tb = A.mean(axis=(1, 2)), B.mean(axis=(1, 2))
    se = math.sqrt(ta.var(ddof=1) / n + tb.var(ddof=1) / n)
    assert abs(ta.mean() - tb.mean()) < 4 * se + 2e-4 * bg
    # per 6x6 block
    ba, bb = (X.reshape(n, 6, 6, 12, 6).mean(axis=(2, 4)) for X in (A, B))
    seb = np.sqrt(ba.var(0, ddof=1) / n + bb.var(0, ddof=1) / n)
    assert np.all(np.abs(ba.mean(0) - bb.mean(0)) < 4.5 * seb + 2e-3 * bg)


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
    """Frames 2 and 3 (new pose, focal plane and seed, a quiet pass of another size)
    reuse the kernels the first two frames compiled: the per-frame values are opaque.
    spp 12 > background_spp 8: the quiet pixels' pass runs, its pixel count changing
    with the pose. Measured in a fresh interpreter (recompile_probe.py)."""
    from recompile_probe_runner import probe
    frames = probe({"film": [48, 30, 0.6], "x0": -4.0, "spp": 12, "integrator": "brightfield",
                    "integrator_options": {"pupil_tile": 8, "background_spp": 8, "quiet_margin": 4}})
    quiet = [f["quiet"] for f in frames]
    assert min(quiet) > 0.05 and len(set(quiet)) > 1, quiet
