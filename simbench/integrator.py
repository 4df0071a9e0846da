"""``brightfield``: a low-noise integrator for transparent objects under Koehler light.

Registered as the Mitsuba integrator plugin ``brightfield`` on import of this
module (:meth:`simbench.scene.SceneHandle.build` imports it when a scenario
asks for ``render.integrator = "brightfield"``). It renders the mean image of
Mitsuba's stock ``path`` integrator on the bench's scenes (a dielectric body,
a distant condenser disk, the telecentric sensor) with far less Monte Carlo
noise per second. Figures: results/benchmarks/integrator.md
(``benchmarks/bench_integrator.py``).

Where the stock path tracer's noise comes from, and what replaces it
---------------------------------------------------------------------

1. **Pupil hit-or-miss** (the largest term). A pixel is the mean, over the
   objective's pupil disk (rho = n sin theta <= NA), of the radiance carried
   back along each direction: a lit/unlit pattern (the condenser cone,
   distorted by the object's refraction) times Fresnel factors. With the
   :class:`simbench.sensor.TelecentricSensor` this integrator draws its own
   pupil samples (``render()`` builds the rays with the sensor's ``pupil_ray``):

   - two **disjoint strata**, the condenser disk rho < NA_c and the
     annulus NA_c <= rho < NA, each weighted by its area over its sample
     count. Unrefracted light is lit exactly on the first stratum, so an
     empty field has no pupil noise at all (the sensor's mixture sampling
     of the disk and the whole pupil is noisy even there);
   - inside each stratum the samples of a pixel form a **randomly shifted
     rank-1 (Korobov/Fibonacci) lattice** in (r^2, phi), one random shift
     per pixel and stratum (Cranley-Patterson rotation): each sample is
     uniform in its stratum (unbiased), the set evenly spread;
   - **pixels correlated in tiles** (``pupil_tile`` = 8; the default 1
     keeps an independent shift per pixel, see below): the 8 x 8 pixels
     of a tile share one random shift, and pixel p of the tile adds the
     offset (p/m, p G/m), m = 64 n (:func:`tile_generator`). Each pixel's
     set is still a uniformly shifted n-point lattice (unbiased per pixel,
     the same per-pixel variance), but the tile's pixels together hold one
     m-point lattice: where the integrand changes little from pixel to
     pixel their errors cancel, and what reaches the camera is the image
     after the diffraction PSF (an Airy disk ~7 px across at the default
     optics), which averages neighbouring pixels. On the default frame at
     48 spp this lowers the object noise after the PSF from 0.0078 to
     0.0064 (8 seed pairs, +- 0.0002-0.0004) at the same time; 4 x 4 tiles
     give 0.0072-0.0074, an ordered-dither (Bayer) order of the pixels in the
     tile instead of row-major 0.0067;
   - a **pilot plan** per frame: uniform pupil samples (``pilot_samples`` =
     128 per pixel on a grid every ``pilot_stride`` = 8 pixels, two samples
     per pixel in all, from a random stream of its own) give each
     stratum's within-pixel standard deviation, the annulus cut into
     ``rings`` = 64 equal-area rings. Neyman allocation then sets the cone's
     share of a pixel's samples and a piecewise-uniform density over the
     rings (proportional to area x deviation, plus a ``defensive`` 5 % of
     the uniform density so that every part of the pupil keeps a positive
     density). The pilot's values are not used in the image and its random
     numbers are independent of the image's, so the estimate stays
     unbiased whatever the pilot saw. On the default gear the light that
     refraction brings into the cone from outside it comes from a narrow
     band of the annulus (rho ~ 0.65-0.85, 0.5-0.7 of the NA): the plan puts
     most annulus samples there;
   - **quiet pixels** (``background_spp`` = 8; the default 0 keeps ``spp``
     everywhere): where the pilot saw no
     variance in either stratum at any pilot pixel within ``quiet_margin``
     (32 px), only the cone is lit and nothing refracted reaches it (the
     empty field around the object), so the pixel gets ``background_spp``
     samples instead of ``spp`` (its own pass, the plan's cone share, its own
     random stream); every pixel's estimate stays unbiased (the class comes
     from the pilot's independent samples), only its sample count differs.
     On the default frame 57 % of the pixels are quiet: the frame takes about
     25 % less time at the same object noise. The margin matters: with one
     pilot cell (8 px) the halo's outskirts, where the sparse pilot misses
     the rare light refracted into the cone from far out in the pupil, fall
     in the quiet class and their few samples carry those sparks with large
     weights (object noise 0.0066 -> 0.0073 at 48 spp). Of the pilot's own
     cost, its statistics are one ``bincount`` pass per moment (a loop over
     the 65 strata took 0.5 s per frame, a fifth of the frame).

   The position inside the pixel is jittered uniformly (box filter, as the
   stock film). What each step buys is measured in the results file
   (ablation table): on the default frame the pilot plan divides the object
   noise by ~3 at equal time. The same Neyman rings inside the cone were
   tried and dropped: the cone's pilot deviation is mostly the smooth
   Fresnel variation, and a non-uniform density there brings pupil noise
   back to the empty field. Other sensors, ``spp < 2`` or ``pupil =
   "sensor"`` use the sensor's own sampling through Mitsuba's render loop
   (:meth:`BrightfieldIntegrator.sample`).

2. **Random choice between reflection and transmission** at each
   dielectric interface. Refraction is **deterministic**: the ray follows
   the transmitted direction with weight T (unpolarised Fresnel from the
   scene's own ``dielectric`` BSDF, times its eta^2 radiance scaling:
   the BSDF is sampled with sample1 = 1, so its lobe selection picks
   transmission unless T = 0; total internal reflection comes back with
   weight 1 and is followed exactly). The reflected branch (weight
   R = 1 - T) by ``reflection``:

   - ``"toward"`` (default): where the reflected ray heads towards the
     condenser (positive component along its axis), the branch is kept: the
     first such interface of a path with R >= ``split_min_r`` (0.1: the
     grazing reflections off the walls) is **split** (``split = 1`` slot:
     the reflected ray, weight R, is stored and traced when the transmitted
     path ends), the others are sampled as the stock dielectric does
     (reflect with probability R, weight 1; else transmit, weight 1). Both
     unbiased. Where the reflected ray heads away from the condenser (off
     the slide's top or the gear's top face, back towards the objective),
     the branch is **dropped**: it can reach the light only after a
     second partial reflection, a bias of order R1 R2 (R ~ 0.4-5 % for
     IP-L or glass against water at the pupil's angles).
   - ``"all"``: every partial reflection kept (split or sampled as above,
     the away-heading ones too): unbiased; more background noise (the
     slide's reflections are sampled) for no measurable change of the mean.
   - ``"none"``: transmission only. Not for use: the grazing reflections
     off the gear's walls carry ~11 % of the light of a tooth crop.

   Splitting lowers the object noise by ~30 % (ablation table: 2.25 % ->
   1.61 % at 16 spp); splitting every branch costs ~15 % more time per
   sample, splitting only where R >= 0.1 keeps the noise at ~8 % less time
   (48 spp: 0.72 % either way, 1.90 against 2.06 CPU s / core pair).

3. **Hit-or-miss of the condenser disk.** With ``condenser = "cone"``
   (default) a ray that leaves the geometry (or reaches the emitter disk)
   is lit when its direction lies inside the cone that the condenser disk
   subtends from the field centre (the world origin), with the disk's
   radiance: the ideal Koehler condenser the disk stands for, the same
   cone at every field point, a hard edge, so that it coincides with the
   pupil strata's boundary for unrefracted light. The stock path tracer
   intersects the disk at 1e4 um, whose cone is shifted by (field
   offset) / 1e4 um, 0.2 % of theta_c at the frame's corners: the
   background level differs at second order (~1e-5). ``condenser = "disk"``
   intersects the disk like the stock integrator (``si.emitter(scene).eval``).
   A soft cone edge was tried and dropped: no gain on the object (the
   slivers of light in the pupil have geometric edges), more noise on the
   background (the ramp straddles the strata's boundary).

Bias against the stock ``path`` (results/benchmarks/integrator.md, a 48x48
tooth crop, 16 seeds, path at 1024 spp): crop means agree within 1.3
standard errors (0.03 %), blocks of 12x12 px within 0.2 %, per-pixel
z-scores rms 1.04-1.06, for the default and for ``reflection = "all"`` and
``condenser = "disk"``; ``"none"`` is 10.8 % low. Other differences, all
within those figures: no Russian roulette
(paths end at ``max_depth`` vertices, the stock convention: light collected
at vertices 0 .. max_depth - 1); the emitter disk ends a path (the stock
path tracer bounces off its default diffuse BSDF, which can reach the light
again only through a further reflection off the sample); non-dielectric
surfaces (e.g. a black knife edge) are BSDF-sampled once per vertex,
without emitter sampling (unbiased, other variance).

Also tried, no gain, not kept: per-pixel sample counts from a pilot inside
the object and its halo (the noisy pixels spread over the whole halo: equal
efficiency; the quiet pixels above are the empty field, where it pays), a lattice for
the in-pixel position, coherent ray tracing (slower), Fresnel computed in
the loop instead of the BSDF call (same speed), a shorter ``max_depth``
(the time goes into the first few segments).

The path loop is one Dr.Jit symbolic loop (:func:`drjit.while_loop`), no
Python per-sample work; the seed and the plan enter as opaque values, so
frames after the first reuse the compiled kernels.
"""
from __future__ import annotations

import functools
import math

from .backend import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402  (after the backend chose the libLLVM)

from scenes.scenario import INTEGRATOR_OPTIONS  # noqa: E402

from .sensor import TelecentricSensor  # noqa: E402

__all__ = ["BrightfieldIntegrator", "korobov_generator", "REFLECTION_MODES", "CONDENSER_MODES"]

REFLECTION_MODES = ("toward", "all", "none")
CONDENSER_MODES = ("cone", "disk")


def korobov_generator(n: int) -> int:
    """Generator g of the rank-1 lattice {(k/n, k g/n mod 1)}: g ~ n / golden ratio, coprime to n.

    For Fibonacci n this is the Fibonacci lattice; for other n, the nearest
    coprime integer to n / phi keeps the points evenly spread.
    """
    if n <= 2:
        return 1
    g0 = int(round(n / ((1.0 + math.sqrt(5.0)) / 2.0)))
    for d in range(n):
        for g in (g0 - d, g0 + d):
            if 0 < g < n and math.gcd(g, n) == 1:
                return g
    return 1


def _lattice_min_dist2(m: int, g: int) -> float:
    """Squared toroidal minimum distance of the rank-1 lattice {(k/m, k g/m mod 1)}."""
    import numpy as np
    k = np.arange(1, m)
    x, y = k / m, (k * g % m) / m
    return float(np.min(np.minimum(x, 1 - x) ** 2 + np.minimum(y, 1 - y) ** 2)) if m > 1 else 2.0


@functools.lru_cache(maxsize=256)
def tile_generator(n: int, b: int) -> int:
    """Generator G of the m = b n point rank-1 lattice shared by a tile of b pixels.

    Pixel p of the tile takes the points p, p + b, p + 2b, ... of the big
    lattice: the n-point lattice of generator ``G mod n`` shifted by
    (p/m, p G/m), so ``G = korobov_generator(n) + j n`` (0 <= j < b) keeps
    each pixel's own set the stratum's lattice; j is chosen for the largest
    minimum distance of the big lattice (its union is then evenly spread).
    """
    g = korobov_generator(n)
    if b <= 1:
        return g
    m = b * n
    cands = [g + j * n for j in range(b) if math.gcd(g + j * n, m) == 1] or [g]
    return max(cands, key=lambda G: _lattice_min_dist2(m, G))


class BrightfieldIntegrator(mi.SamplingIntegrator):
    """Deterministic-refraction path tracer with stratified, pilot-planned pupil sampling.

    Plugin properties (see the module docstring):

    - ``max_depth`` (int, 12): path vertices at which light is collected;
    - ``reflection`` (``"toward"``, ``"all"``, ``"none"``), ``split``
      (0..4 slots, 1) and ``split_min_r`` (0.1): the partially reflected
      branches;
    - ``condenser`` (``"cone"``, ``"disk"``): the analytic Koehler cone or
      the emitter disk's intersection;
    - ``pupil`` (``"strata"``, ``"sensor"``): the integrator's own pupil
      samples (telecentric sensor) or the sensor's mixture sampling through
      Mitsuba's render loop;
    - ``pupil_tile`` (1..8, 1): side of the pixel tiles whose pupil lattices
      are interleaved (1: an independent shift per pixel; 8 recommended);
    - ``background_spp`` (0: off; 8 recommended), ``quiet_sd`` (0.005 of the
      background radiance), ``quiet_margin`` (32 px): the quiet pixels'
      sample count and how they are found;
    - ``pilot`` (bool, true), ``pilot_stride`` (8 px), ``pilot_samples``
      (128), ``rings`` (64), ``defensive`` (0.05): the per-frame pilot plan;
    - ``cone_fraction`` (0.25): share of the samples in the cone without a
      pilot (``pilot = false`` or ``spp < 4``), and half of it the least
      share the plan gives the cone.

    The last plan used is kept in ``last_plan`` (n_cone, ring shares), the
    share of quiet pixels in ``last_quiet_fraction``.

    Each option's check and default are in one table,
    :data:`scenes.scenario.INTEGRATOR_OPTIONS`, which the scenario checks a
    file's options with. Defaults are kept as they were when an option is
    added (a changed default changes the frames of every dataset, and the
    renderer's key with them); the recommended settings are opted into with
    ``[render.integrator_options]``.
    """

    def __init__(self, props):
        mi.SamplingIntegrator.__init__(self, props)
        self.max_depth = int(props.get("max_depth", 12))
        if self.max_depth < 1:
            raise ValueError(f"brightfield: max_depth = {self.max_depth} must be >= 1")
        # every option through the scenario's table (scenes.scenario.INTEGRATOR_OPTIONS):
        # its check and its default, one source for both
        for key, opt in INTEGRATOR_OPTIONS["brightfield"].items():
            raw = props.get(key, opt.default)
            value, why = opt(raw)
            if why is not None:
                raise ValueError(f"brightfield: {key} = {raw!r}: {why}")
            setattr(self, key, value)
        # the loop needs the hit, its normal and shading frame (face normals): no UV partials
        self.ray_flags = mi.RayFlags.Minimal | mi.RayFlags.ShadingFrame

    # ------------------------------------------------------------ condenser
    @staticmethod
    def condenser_cone(scene):
        """(axis, cos of the half-angle, radiance) of the condenser seen from the origin.

        The condenser is the scene's one area emitter on a disk; ``None``
        where the scene has another kind of light (then only ``"disk"`` mode
        applies).
        """
        ems = [e for e in scene.emitters() if e.get_shape() is not None]
        if len(ems) != 1 or len(scene.emitters()) != 1:
            return None
        em = ems[0]
        box = em.get_shape().bbox()
        c = [0.5 * (float(box.min[i]) + float(box.max[i])) for i in range(3)]
        ext = [float(box.max[i]) - float(box.min[i]) for i in range(3)]
        dist = math.sqrt(sum(v * v for v in c))
        # a disk facing the field (thin along z): its box's half-width; a tilted one (a
        # tilted condenser) from its area, as its box is narrower than its diameter
        radius = 0.5 * max(ext) if ext[2] <= 1e-6 * max(ext) else \
            math.sqrt(float(dr.ravel(em.get_shape().surface_area())[0]) / math.pi)
        if dist <= 0.0 or radius <= 0.0:
            return None
        params = mi.traverse(em)
        if "radiance.value" not in params:
            return None
        Le = float(dr.ravel(params["radiance.value"])[0])
        axis = [v / dist for v in c]
        return axis, dist / math.sqrt(dist * dist + radius * radius), Le

    # ------------------------------------------------------------ path loop
    def trace(self, scene, ray, rng, active):
        """Radiance along ``ray`` (Float), deterministic refraction, one symbolic loop."""
        cone = self.condenser_cone(scene) if self.condenser == "cone" else None
        use_cone = cone is not None
        if use_cone:
            axis = mi.Vector3f(*cone[0])
            cos_c, Le_c = cone[1], cone[2]
        else:
            axis = mi.Vector3f(0.0, 0.0, 1.0)
            cos_c, Le_c = 1.0, 0.0
        mode = self.reflection
        max_depth = self.max_depth
        ctx = mi.BSDFContext()

        n_slots = self.split
        split_min_r = self.split_min_r

        def cond(ray, beta, L, depth, rng, active, slots):
            alive = mi.Bool(active)
            for s in slots:
                alive |= s[3]
            return alive

        def body(ray, beta, L, depth, rng, active, slots):
            # a finished path resumes from the last stored reflected branch
            for s in reversed(slots):
                load = ~active & s[3]
                ray = dr.select(load, s[0], ray)
                beta = dr.select(load, s[1], beta)
                depth = dr.select(load, s[2], depth)
                s[3] = s[3] & ~load
                active = active | load
            si = scene.ray_intersect(ray, ray_flags=self.ray_flags, coherent=False, active=active)
            valid = si.is_valid()
            emitter = si.emitter(scene, active)
            on_em = active & valid & (emitter != None)  # noqa: E711  (Dr.Jit pointer test)
            if use_cone:
                out = active & (~valid | on_em)
                lit = out & (dr.dot(ray.d, axis) >= cos_c)
                L = dr.select(lit, L + beta * Le_c, L)
            else:
                Le = emitter.eval(si, on_em)[0]
                L = dr.select(on_em, L + beta * Le, L)
            active = active & valid & ~on_em & (depth + 1 < max_depth)

            bsdf = si.bsdf(ray)
            flags = bsdf.flags()
            dielectric = mi.has_flag(flags, mi.BSDFFlags.DeltaTransmission) & \
                mi.has_flag(flags, mi.BSDFFlags.DeltaReflection)
            u = rng.next_float32(active)
            u2 = mi.Point2f(rng.next_float32(active), rng.next_float32(active))
            # sample1 = 1: Mitsuba's dielectric picks transmission unless T = 0 (TIR)
            s1 = dr.select(dielectric, 1.0, u)
            bs, w = bsdf.sample(ctx, si, s1, u2, active)
            w = w[0]
            d_main = si.to_world(bs.wo)
            tir = dielectric & mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaReflection)
            refr = active & dielectric & ~tir
            T = bs.pdf                      # transmittance of the selected (transmitted) lobe
            R = 1.0 - T
            d_refl = si.to_world(mi.reflect(si.wi))
            if mode == "all":
                wanted = refr
            elif mode == "toward":
                wanted = refr & (dr.dot(d_refl, axis) > 0.0)
            else:
                wanted = mi.Bool(False)
            # splitting: the reflected branch goes to the first free slot (weight R) ...
            split = mi.Bool(False)
            for s in slots:
                put = wanted & ~split & ~s[3] & (R >= split_min_r)
                s[0] = dr.select(put, si.spawn_ray(d_refl), s[0])
                s[1] = dr.select(put, beta * R, s[1])
                s[2] = dr.select(put, depth + 1, s[2])
                s[3] = s[3] | put
                split = split | put
            # ... or, with no slot free, the stock random choice (reflect w.p. R, weight 1)
            sampled = wanted & ~split
            take_r = sampled & (u < R)
            # transmitted: weight T (split or dropped branch), T / (1 - R) = 1 (sampled)
            w_main = dr.select(refr & ~sampled, w * T, w)
            beta = dr.select(take_r, beta, beta * w_main)
            d = dr.select(take_r, d_refl, d_main)
            ray = si.spawn_ray(d)
            depth = depth + 1
            active = active & (beta != 0.0)
            return ray, beta, L, depth, rng, active, slots

        slots = [[dr.zeros(mi.Ray3f), mi.Float(0.0), mi.UInt32(0), mi.Bool(False)]
                 for _ in range(n_slots)]
        state = (mi.Ray3f(ray), mi.Float(1.0), mi.Float(0.0), mi.UInt32(0), rng, mi.Bool(active), slots)
        state = dr.while_loop(state, cond, body,
                              labels=("ray", "beta", "L", "depth", "rng", "active", "slots"),
                              label="brightfield")
        return state[2]

    # ------------------------------------------------------------ interfaces
    def sample(self, scene, sampler, ray, medium=None, active=True):
        """Mitsuba's per-ray interface (used for non-telecentric sensors and ``pupil="sensor"``)."""
        n = dr.width(ray.o)
        a = mi.UInt32(sampler.next_1d() * 4294967296.0)
        b = mi.UInt32(sampler.next_1d() * 4294967296.0)
        rng = mi.PCG32(n, mi.UInt64(a), mi.UInt64(b))
        L = self.trace(scene, mi.Ray3f(ray), rng, active)
        return mi.Color1f(L), mi.Bool(True), []

    def aov_names(self):
        return []

    # ------------------------------------------------------------ pupil plan
    def ring_bounds(self, na: float, na_c: float):
        """r^2 bounds (NA units) of the annulus's equal-area rings, ``rings + 1`` values."""
        K = self.rings
        return [na_c * na_c + (na * na - na_c * na_c) * i / K for i in range(K + 1)]

    def default_plan(self, spp: int):
        """Plan without a pilot: ``cone_fraction`` in the cone, the annulus uniform."""
        n_c = min(spp - 1, max(1, int(round(self.cone_fraction * spp))))
        q = [1.0 / self.rings] * self.rings
        return n_c, q

    def stratum_stats(self, values, stratum):
        """Per pilot pixel and stratum: sample count and variance (ddof 1), each (P, rings + 1).

        One bincount pass per moment (O(P M), not a loop over the strata); the
        variance from the centred sums.
        """
        import numpy as np
        K = self.rings
        P = values.shape[0]
        key = (np.arange(P)[:, None] * (K + 1) + stratum).ravel()
        cnt = np.bincount(key, minlength=P * (K + 1)).reshape(P, K + 1)
        v = np.asarray(values, dtype=np.float64).ravel()
        s1 = np.bincount(key, weights=v, minlength=P * (K + 1)).reshape(P, K + 1)
        mean = s1 / np.maximum(cnt, 1)
        dev = v - mean.reshape(-1)[key]
        ss = np.bincount(key, weights=dev * dev, minlength=P * (K + 1)).reshape(P, K + 1)
        return cnt, ss / np.maximum(cnt - 1, 1)

    def quiet_pixels(self, values, stratum, grid, W: int, H: int, stats=None):
        """(H, W) bool: pixels whose whole neighbourhood the pilot saw without pupil variance.

        A pilot pixel is quiet where every stratum's within-pixel standard
        deviation is at most ``quiet_sd`` times the median cone radiance (the
        background level): an empty field, where only the cone is lit and no
        refracted light reaches it. Its cell of the pilot grid (``stride`` px
        square) is quiet when every cell within ``quiet_margin`` px is (the
        halo's outskirts, where the pilot's sparse samples can miss the rare
        refracted light that reaches the cone, stay loud). Nothing of the
        image depends on this but the number of samples a pixel gets.
        ``grid`` is the pilot's (stride, rows, cols); ``stats`` its
        :meth:`stratum_stats` when already computed.
        """
        import numpy as np
        from scipy.ndimage import maximum_filter
        st, rows, cols = grid
        cnt, var = self.stratum_stats(values, stratum) if stats is None else stats
        cone = np.where(stratum == 0, values, np.nan)
        with np.errstate(all="ignore"):
            level = float(np.nanmedian(cone)) if np.isfinite(cone).any() else 0.0
        sd = np.sqrt(np.where(cnt >= 2, var, 0.0)).max(axis=1).reshape(rows, cols)
        loud = ~(sd <= self.quiet_sd * max(level, 1e-12))
        m = -(-self.quiet_margin // st)                      # in pilot cells, rounded up
        near = maximum_filter(loud, size=2 * m + 1, mode="nearest")
        ry = np.minimum(np.arange(H) // st, rows - 1)
        rx = np.minimum(np.arange(W) // st, cols - 1)
        return ~near[ry[:, None], rx[None, :]]

    def plan_from_pilot(self, values, stratum, spp: int, frac_c: float, stats=None):
        """Neyman allocation from pilot samples.

        ``values`` (P, M): radiance of M uniform pupil samples at P pixels;
        ``stratum`` (P, M): 0 for the cone, 1 + i for annulus ring i. The cone
        gets n_c samples and ring i a share q_i of the annulus's samples,
        proportional to area x within-pixel standard deviation, each ring
        keeping ``defensive`` of its uniform share (so every part of the pupil
        keeps a positive density: unbiased whatever the pilot missed).
        ``stats``: :meth:`stratum_stats` of the pilot when already computed.
        """
        import numpy as np
        K = self.rings
        area = np.array([frac_c] + [(1.0 - frac_c) / K] * K)
        cnt, var = self.stratum_stats(values, stratum) if stats is None else stats
        ok = cnt >= 2
        n_ok = ok.sum(axis=0)
        sd = np.sqrt(np.where(ok, var, 0.0).sum(axis=0) / np.maximum(n_ok, 1))
        a = area * sd
        if a.sum() <= 0.0:
            return self.default_plan(spp)
        share_c = a[0] / a.sum()
        share_c = min(max(share_c, 0.5 * self.cone_fraction), 0.75)
        n_c = min(spp - 1, max(1, int(round(share_c * spp))))
        ar = a[1:]
        uni = np.full(K, 1.0 / K)
        q = uni if ar.sum() <= 0.0 else (1.0 - self.defensive) * ar / ar.sum() + self.defensive * uni
        return n_c, [float(v) for v in q / q.sum()]

    def _pilot(self, scene, sensor, seed_o):
        """Uniform pupil samples on a sparse pixel grid (the pilot of :meth:`plan_from_pilot`):
        (values (P, M), strata (P, M), grid (stride, rows, cols))."""
        import numpy as np
        W, H = sensor.width, sensor.height
        M = self.pilot_samples
        # at least ~1000 pilot pixels where the film is small
        st = max(1, min(self.pilot_stride, int(math.sqrt(W * H / 1024.0))))
        ys, xs = np.meshgrid(np.arange(st // 2, H, st), np.arange(st // 2, W, st), indexing="ij")
        pix = mi.UInt32((ys * W + xs).ravel().astype(np.uint32))
        P = dr.width(pix)
        n = P * M
        idx = dr.arange(mi.UInt32, n)
        p = dr.gather(mi.UInt32, pix, idx // M)
        v0, v1 = mi.sample_tea_32(seed_o ^ 0x2545F491, idx)
        rng = mi.PCG32(n, mi.UInt64(v0), mi.UInt64(v1))
        py = p // W
        px = p - py * W
        s2 = mi.Point2f((mi.Float(px) + rng.next_float32()) / W, (mi.Float(py) + rng.next_float32()) / H)
        na, na_c = sensor.na, sensor.na_c
        r2 = rng.next_float32() * (na * na)
        r = dr.sqrt(r2)
        sphi, cphi = dr.sincos(2.0 * math.pi * rng.next_float32())
        L = self.trace(scene, sensor.pupil_ray(s2, mi.Point2f(r * cphi, r * sphi)), rng, mi.Bool(True))
        ring = mi.UInt32(dr.clip((r2 - na_c * na_c) / (na * na - na_c * na_c) * self.rings,
                                 0, self.rings - 1))
        stratum = dr.select(r2 < na_c * na_c, mi.UInt32(0), ring + 1)
        dr.eval(L, stratum)
        return (np.asarray(L, dtype=np.float64).reshape(P, M), np.asarray(stratum).reshape(P, M),
                (st, ys.shape[0], ys.shape[1]))

    def _lattice(self, n_c: int, n_a: int) -> dict:
        """Opaque lattice sizes and generators of the two pupil strata (a new plan reuses the kernel)."""
        B = self.pupil_tile ** 2
        return {"nc": dr.opaque(mi.UInt32, n_c), "na": dr.opaque(mi.UInt32, n_a),
                "gc": dr.opaque(mi.UInt32, korobov_generator(n_c)),
                "ga": dr.opaque(mi.UInt32, korobov_generator(n_a)),
                "Gc": dr.opaque(mi.UInt32, tile_generator(n_c, B)),
                "Ga": dr.opaque(mi.UInt32, tile_generator(n_a, B))}

    def _pupil_unit(self, seed_o, px, py, j, W: int, lat: dict):
        """(in cone, x, y): sample j of pixel (px, py) on the unit square of its stratum.

        Samples 0 .. n_c - 1 of a pixel are the cone's, the rest the
        annulus's; each stratum's samples form a rank-1 lattice of n points
        and generator g, shifted by a uniform random vector (Cranley-Patterson
        rotation), so each sample is uniform on the square (unbiased). With
        ``pupil_tile`` = t > 1 the t x t pixels of a tile share one random
        shift, and pixel p (row-major rank in the tile) adds (p/m, p G/m) to
        it, m = t^2 n, G = :func:`tile_generator`: its set is still a shifted
        n-point lattice, uniform, and the tile's pixels together hold the
        m-point lattice, so the errors of neighbouring pixels cancel in what
        the diffraction PSF averages over them.
        """
        in_c = j < lat["nc"]
        k = dr.select(in_c, j, j - lat["nc"])
        N = dr.select(in_c, lat["nc"], lat["na"])
        g = dr.select(in_c, lat["gc"], lat["ga"])
        tl = self.pupil_tile
        stratum = dr.select(in_c, 0, 1)
        if tl > 1:
            tile = (py // tl) * ((W + tl - 1) // tl) + px // tl
            p_in = (py % tl) * tl + px % tl
            s0, s1 = mi.sample_tea_32(seed_o ^ 0x5BD1E995, tile * 2 + stratum)
            M = N * (tl * tl)
            G = dr.select(in_c, lat["Gc"], lat["Ga"])
            off_x = mi.Float(p_in) / mi.Float(M)
            off_y = mi.Float((p_in * G) % M) / mi.Float(M)
        else:
            s0, s1 = mi.sample_tea_32(seed_o ^ 0x5BD1E995, (py * W + px) * 2 + stratum)
            off_x = off_y = mi.Float(0.0)
        Nf = mi.Float(N)
        x = mi.Float(k) / Nf + mi.Float(s0 >> 8) * (1.0 / 16777216.0) + off_x
        y = mi.Float((k * g) % N) / Nf + mi.Float(s1 >> 8) * (1.0 / 16777216.0) + off_y
        return in_c, x - dr.floor(x), y - dr.floor(y)

    def _pass(self, scene, sensor, seed_o, spp: int, plan, pixels=None):
        """Mean radiance at ``spp`` samples with the pupil ``plan``: of every pixel
        (row-major), or of the pixels whose flat indices ``pixels`` (UInt32) lists.

        The plan's numbers enter as opaque values: a new plan reuses the kernel.
        """
        W, H = sensor.width, sensor.height
        n_pix = W * H if pixels is None else dr.width(pixels)
        n = n_pix * spp
        if n > 2 ** 32:
            raise ValueError(f"brightfield: {W}x{H} x {spp} spp = {n} samples exceeds 2^32")
        n_c, q = plan
        n_a = spp - n_c
        K = self.rings
        na, na_c = sensor.na, sensor.na_c
        frac_c = (na_c / na) ** 2
        lat = self._lattice(n_c, n_a)
        cdf = [0.0]
        for v in q:
            cdf.append(cdf[-1] + v)
        cdf[-1] = 1.0
        cdf_o = [dr.opaque(mi.Float, c) for c in cdf]
        wring_o = [dr.opaque(mi.Float, (1.0 - frac_c) / K / max(v, 1e-12) * spp / n_a) for v in q]
        wc_o = dr.opaque(mi.Float, frac_c * spp / n_c)
        r2b = self.ring_bounds(na, na_c)

        idx = dr.arange(mi.UInt32, n)
        slot = idx // spp
        j = idx - slot * spp
        pix = slot if pixels is None else dr.gather(mi.UInt32, pixels, slot)
        py = pix // W
        px = pix - py * W
        v0, v1 = mi.sample_tea_32(seed_o, pix * spp + j)
        rng = mi.PCG32(n, mi.UInt64(v0), mi.UInt64(v1))
        # film position: uniform jitter in the pixel (box filter)
        jx = rng.next_float32()
        jy = rng.next_float32()
        s2 = mi.Point2f((mi.Float(px) + jx) / W, (mi.Float(py) + jy) / H)
        in_c, x, y = self._pupil_unit(seed_o, px, py, j, W, lat)
        # annulus: x through the rings' CDF (piecewise-uniform density in r^2)
        r2_a = mi.Float(r2b[0])
        w_a = mi.Float(wring_o[0])
        for i in range(K):
            lo, hi = cdf_o[i], cdf_o[i + 1]
            here = (x >= lo) & (x < hi) if i < K - 1 else (x >= lo)
            t = (x - lo) / dr.maximum(hi - lo, 1e-12)
            r2_a = dr.select(here, r2b[i] + t * (r2b[i + 1] - r2b[i]), r2_a)
            w_a = dr.select(here, wring_o[i], w_a)
        r2 = dr.select(in_c, x * (na_c * na_c), r2_a)
        r = dr.safe_sqrt(dr.minimum(r2, na * na * 0.99999994))
        sphi, cphi = dr.sincos(2.0 * math.pi * y)
        ray = sensor.pupil_ray(s2, mi.Point2f(r * cphi, r * sphi))
        wgt = dr.select(in_c, wc_o, w_a)
        L = self.trace(scene, ray, rng, mi.Bool(True))
        L = dr.select(dr.isfinite(L), L, 0.0)
        return dr.block_sum(wgt * L, spp) * (1.0 / spp)

    def plan(self, scene, sensor, seed, spp: int):
        """The pupil plan of a frame, (n_cone, ring shares), from a pilot when
        enabled, and the quiet pixels' (H, W) mask from the same pilot
        (:meth:`quiet_pixels`), None where no pass would use it (no pilot,
        ``background_spp`` off or not below ``spp``): ``(plan, quiet)``.
        """
        if not self.pilot or spp < 4:
            return self.default_plan(spp), None
        seed_o = mi.UInt32(seed)
        dr.make_opaque(seed_o)
        vals, strata, grid = self._pilot(scene, sensor, seed_o)
        stats = self.stratum_stats(vals, strata)
        plan = self.plan_from_pilot(vals, strata, spp, (sensor.na_c / sensor.na) ** 2, stats)
        quiet = None
        if 2 <= self.background_spp < spp:
            quiet = self.quiet_pixels(vals, strata, grid, sensor.width, sensor.height, stats)
        return plan, quiet

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        spp = int(spp) if spp else int(sensor.sampler().sample_count())
        if (not isinstance(sensor, TelecentricSensor) or self.pupil != "strata" or spp < 2
                or sensor.na_c <= 0.0 or not develop):
            return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp, develop, evaluate)
        W, H = sensor.width, sensor.height
        with dr.suspend_grad():
            plan, quiet = self.plan(scene, sensor, seed, spp)
            self.last_plan = plan
            seed_o = mi.UInt32(seed)
            dr.make_opaque(seed_o)
            spp_q = self.background_spp
            self.last_quiet_fraction = 0.0 if quiet is None else float(quiet.mean())
            if quiet is None or not quiet.any():
                img = self._pass(scene, sensor, seed_o, spp, plan)
            else:
                import numpy as np
                flat = quiet.ravel()
                loud = mi.UInt32(np.flatnonzero(~flat).astype(np.uint32))
                calm = mi.UInt32(np.flatnonzero(flat).astype(np.uint32))
                n_c, q = plan
                plan_q = (min(spp_q - 1, max(1, int(round(n_c * spp_q / spp)))), q)
                img = dr.zeros(mi.Float, W * H)
                if dr.width(loud):
                    dr.scatter(img, self._pass(scene, sensor, seed_o, spp, plan, loud), loud)
                # the quiet pixels' own random streams (another seed)
                dr.scatter(img, self._pass(scene, sensor, seed_o ^ 0x68E31DA4, spp_q, plan_q, calm), calm)
            out = mi.TensorXf(img, shape=(H, W, 1))
            if evaluate:
                dr.eval(out)
            return out

    def to_string(self):
        return (f"BrightfieldIntegrator[max_depth={self.max_depth}, reflection={self.reflection}, "
                f"condenser={self.condenser}, cone_fraction={self.cone_fraction}, pupil={self.pupil}]")


mi.register_integrator("brightfield", lambda props: BrightfieldIntegrator(props))
