"""Render noise at equal time: the bench's ``brightfield`` integrator against Mitsuba's ``path``.

    python benchmarks/bench_integrator.py [--path-spp 16 64 256] [--bf-spp 8 16 32 64 128]
                                          [--bias-seeds 16] [--quick]

Both integrators render the same 640x480 default scenario (default optics and
gear, the telecentric sensor, the same scene), one frame of the bench_render
ramp, with :class:`simbench.render.FrameRenderer` (``render.integrator``
"path" or "brightfield"). Per setting: seconds per frame (median of
``--repeats`` renders, the configurations interleaved so that both see the
same machine load) and the Monte Carlo noise after the PSF
(:func:`simbench.render.estimate_mc_noise`: independent seed pairs, per pair
the variance of the difference / 2, pooled over the pairs, on the object and
on the background, as fractions of the background). Settings above 64 spp are rendered as the mean of passes of at
most 64 spp (memory); their time is the sum of the passes.

Then, for each integrator, a power law noise = a t^b is fitted to its
(time, object noise) points, and the time each needs to reach the other's
noise is read off the fits: the speed-up at equal noise. The target: object
noise below half the camera's shot noise at mid grey, at no more than 2 s per
frame.

Bias check (a small crop at a tooth, many seeds): the mean images of
``path`` and of ``brightfield`` (default and variants: ``reflection="all"``,
``"none"``, ``condenser="disk"``) compared region by region and per pixel by
z-scores from the seed-to-seed scatter.

Writes results/benchmarks/integrator.md.
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

BASE = {"name": "bench-integrator", "seed": 1, "frames": 4, "fps": 10.0,
        "stage": {"kind": "ramp", "start": -3.0, "end": 3.0, "duration_s": 0.4}}
FRAME = 2
MAX_PASS_SPP = 64
CORES = os.cpu_count() or 1
#: seed pairs per noise figure (8: standard error ~3 % of the figure; the
#: scenario default of 4 scatters by ~5-10 % at 640x480, too coarse to read
#: the half-shot-noise target off a single setting)
PAIRS = 8
#: the faster settings (opt-in: a changed plugin default would change the frames of
#: every cached dataset without changing its scenario key)
FAST = {"pupil_tile": 8, "background_spp": 8}
#: series name -> (integrator, integrator options)
SERIES = {"path": ("path", {}), "brightfield": ("brightfield", {}),
          "brightfield+tiles+quiet": ("brightfield", FAST)}
BF_SERIES = ("brightfield", "brightfield+tiles+quiet")


NOTES = """## How `brightfield` works, and what it approximates

(Details and references to the code: the docstring of `simbench/integrator.py`.)

- **Pupil sampling** (the main noise source of the stock path tracer: which pupil
  directions the object refracts into the condenser cone). The integrator draws its own
  pupil samples for the telecentric sensor: two disjoint strata, the condenser disk and the
  annulus outside it, each a randomly shifted rank-1 lattice per pixel; an empty field is
  then noise-free. A per-frame pilot (128 uniform pupil samples on every 8th pixel in x and
  y, its own random stream, values discarded) measures each stratum's within-pixel
  deviation, the annulus cut into 64 equal-area rings, and a Neyman allocation sets the
  cone's share of the samples and a piecewise-uniform density over the rings (5 % of the
  uniform density kept everywhere). Unbiased: the plan does not depend on the image's
  samples and every part of the pupil keeps a positive density.
- **Pixel tiles**: the 8x8 pixels of a tile share one random lattice shift, each pixel
  offset by its own sub-cell of a 64x finer lattice (row-major rank p: (p/m, p G/m), m =
  64 n). Each pixel's samples are still a uniformly shifted lattice (unbiased, the same
  per-pixel variance), but the errors of neighbouring pixels cancel in the diffraction
  PSF's average over them: less noise after the PSF at the same time.
- **Quiet pixels**: where the pilot saw no variance in either stratum within 32 px (the
  empty field around the object: only the cone lit, nothing refracted reaching it), a pixel
  gets 8 samples instead of `spp` (its own pass and random stream). Unbiased (the class
  comes from the pilot's independent samples); about a quarter of the frame's time saved on
  the default frame, where 57 % of the pixels are quiet.
- **Fresnel**: deterministic refraction with weight T and the dielectric's eta^2 radiance
  scaling (the scene's own BSDF, sampled with sample1 = 1); total internal reflection
  followed exactly. Reflected branches heading towards the condenser: the first one of a
  path with R >= 0.1 (grazing reflections off the walls) is split (traced after the
  transmitted path, weight R), the others sampled with probability R (the stock choice). Reflected branches heading away from the condenser are
  dropped (second order in R: below the bias check's resolution, see the table; the
  `reflection=none` row shows what dropping all of them would cost).
- **Condenser**: an escaping ray is lit when its direction is inside the cone the condenser
  disk subtends from the field centre (ideal Koehler illumination; the stock integrator's
  disk at 1e4 um tilts this cone by field offset / 1e4 um, 0.2 % of the half-angle at the
  frame's corners). `condenser=disk` intersects the disk instead: same mean within the bias
  check's resolution, more background noise (its cone no longer matches the strata).
- Not modelled differently from the stock `path`, but different in variance only: no Russian
  roulette (paths end at `max_depth`), the emitter disk ends a path, non-dielectric surfaces
  are BSDF-sampled without emitter sampling.
- Tried and dropped (no gain): a soft cone edge, per-pixel sample counts from a pilot,
  a lattice for the in-pixel position, Neyman rings inside the cone, coherent ray tracing.
"""


def make_renderer(series: str, spp: int):
    from scenes.scenario import scenario_from_dict
    from simbench.render import FrameRenderer
    integrator, options = SERIES[series]
    passes = -(-spp // MAX_PASS_SPP)
    per = spp // passes
    render = {"spp": per, "integrator": integrator}
    if options:
        render["integrator_options"] = options
    sc = scenario_from_dict({**BASE, "render": render})
    r = FrameRenderer(sc)
    h = r.handle
    if passes > 1:
        single = h.render

        def render(seed, single=single, passes=passes):
            acc = None
            for k in range(passes):
                img = single((seed * 1009 + k) & 0x7FFFFFFF).astype(np.float64)
                acc = img if acc is None else acc + img
            return (acc / passes).astype(np.float32)
        h.render = render
    return r, per * passes


def frame_time(r) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process, all its threads) of one frame."""
    t0, c0 = time.perf_counter(), time.process_time()
    r.radiance(FRAME)
    return time.perf_counter() - t0, time.process_time() - c0


def fit_power(t, s):
    """log s = log a + b log t (least squares); returns (a, b)."""
    b, la = np.polyfit(np.log(t), np.log(s), 1)
    return float(np.exp(la)), float(b)


def time_for(noise, a, b):
    return float((noise / a) ** (1.0 / b))


ABLATION = [
    ("stock path (reference)", None),
    ("brightfield, the sensor's pupil mixture (Mitsuba render loop)", {"pupil": "sensor", "split_min_r": 0.0}),
    ("+ own pupil strata (cone / uniform annulus), no pilot", {"pilot": False, "split_min_r": 0.0}),
    ("+ pilot plan, 8 rings, 64 pilot samples", {"rings": 8, "pilot_samples": 64, "split_min_r": 0.0}),
    ("+ pilot plan, 32 rings, 64 pilot samples", {"rings": 32, "pilot_samples": 64, "split_min_r": 0.0}),
    ("+ pilot plan, 64 rings, 128 pilot samples", {"split_min_r": 0.0}),
    ("+ split only where R >= 0.1 (default)", {}),
    ("+ 8x8-pixel tiles share one pupil lattice (pupil_tile = 8)", {"pupil_tile": 8}),
    ("+ quiet pixels (the empty field) at 8 spp (background_spp = 8)", FAST),
    ("tiles + quiet, 4x4-pixel tiles", {**FAST, "pupil_tile": 4}),
    ("tiles + quiet, a quiet margin of one pilot cell (8 px)", {**FAST, "quiet_margin": 8}),
    ("default without splitting (split = 0)", {"split": 0}),
    ("default with reflection = all", {"reflection": "all"}),
    ("default with condenser = disk", {"condenser": "disk"}),
]


def ablation(spp: int, repeats: int):
    """Object noise and time of the integrator's parts at ``spp``, 640x480 frame."""
    from simbench.backend import mitsuba
    from simbench.render import estimate_mc_noise
    mi = mitsuba()
    r, _ = make_renderer("brightfield", spp)
    h = r.handle
    out = []
    for name, props in ABLATION:
        ig = mi.load_dict({"type": "path", "max_depth": 12} if props is None
                          else {"type": "brightfield", **props})

        def render(seed, ig=ig):
            return np.asarray(mi.render(h.scene, sensor=h.sensor, integrator=ig, spp=spp, seed=seed),
                              dtype=np.float32)[..., 0]
        h.render = render
        r.radiance(FRAME)
        ts = [frame_time(r) for _ in range(repeats)]
        n = estimate_mc_noise(r, FRAME, pairs=PAIRS)
        out.append((name, float(np.median([u for _, u in ts])) / CORES, n["mc_noise_object"],
                    n["mc_noise_background"]))
        print(f"ablation {spp} spp: {name}: {out[-1][1]:.2f} CPU s / cores, object {out[-1][2]:.4f}, "
              f"background {out[-1][3]:.5f}", flush=True)
    return out


def bias_check(n_seeds: int, spp_path: int, spp_bf: int):
    """Mean images on a 48x48 crop at a tooth (edge, wall halo) from ``n_seeds`` seeds."""
    from scenes.camera import Camera, Microscope, Optics
    from scenes.gear import build_gear
    from simbench.backend import mitsuba
    from simbench.scene import SceneHandle
    mi = mitsuba()
    opt = Optics()
    um = 0.074
    m = Microscope(optics=opt, camera=Camera(width=48, height=48, principal_point=(24 - 8.0 / um, 23.5),
                                             pixel_pitch_um=um * opt.magnification))
    model = build_gear()
    variants = [("path", None, spp_path), ("brightfield", {}, spp_bf),
                ("brightfield reflection=all", {"reflection": "all"}, spp_bf),
                ("brightfield reflection=none", {"reflection": "none"}, spp_bf),
                ("brightfield condenser=disk", {"condenser": "disk"}, spp_bf),
                ("brightfield+tiles+quiet", FAST, spp_bf)]
    h = SceneHandle.build(model, m, substrate=True, spp=spp_path)
    h.set_frame(np.eye(3), np.zeros(3), focal_z=0.0)
    out = {}
    for name, props, spp in variants:
        ig = mi.load_dict({"type": "path", "max_depth": 12} if props is None
                          else {"type": "brightfield", **props})
        imgs = []
        t0 = time.perf_counter()
        for s in range(n_seeds):
            imgs.append(np.asarray(mi.render(h.scene, sensor=h.sensor, integrator=ig, spp=spp,
                                             seed=1000 + s), dtype=np.float64)[..., 0])
        out[name] = (np.array(imgs), spp, time.perf_counter() - t0)
        print(f"bias check: {name} {spp} spp x {n_seeds} seeds, {out[name][2]:.1f} s", flush=True)
    ref, _, _ = out["path"]
    rows = []
    for name, (imgs, spp, _) in out.items():
        if name == "path":
            continue
        n = len(imgs)
        d = imgs.mean(0) - ref.mean(0)
        se = np.sqrt(imgs.var(0, ddof=1) / n + ref.var(0, ddof=1) / n)
        z = d / np.maximum(se, 1e-9)
        # 4x4 blocks of 12x12 px
        def blocks(a):
            return a.reshape(a.shape[0], 4, 12, 4, 12).mean(axis=(2, 4))
        bb, br = blocks(imgs), blocks(ref)
        bz = (bb.mean(0) - br.mean(0)) / np.sqrt(bb.var(0, ddof=1) / n + br.var(0, ddof=1) / n)
        tot, tref = imgs.mean(axis=(1, 2)), ref.mean(axis=(1, 2))
        dt = tot.mean() - tref.mean()
        set_ = np.sqrt(tot.var(ddof=1) / n + tref.var(ddof=1) / n)
        rows.append({"name": name, "spp": spp, "rel_diff": dt / tref.mean(), "rel_se": set_ / tref.mean(),
                     "z_total": dt / set_, "block_rel_max": float(np.abs(bb.mean(0) - br.mean(0)).max()
                                                                 / tref.mean()),
                     "block_z_max": float(np.abs(bz).max()), "pixel_z_rms": float(np.sqrt((z ** 2).mean())),
                     "pixel_z_gt4": float((np.abs(z) > 4).mean()),
                     "pixel_sd_ratio": float(np.sqrt(imgs.var(0, ddof=1).mean() / ref.var(0, ddof=1).mean()))})
        r = rows[-1]
        print(f"  {name}: crop mean {r['rel_diff']*100:+.3f} % +- {r['rel_se']*100:.3f} % (z {r['z_total']:+.1f}); "
              f"blocks max |d| {r['block_rel_max']*100:.2f} % max |z| {r['block_z_max']:.1f}; "
              f"pixel z rms {r['pixel_z_rms']:.2f}, |z|>4 {r['pixel_z_gt4']*100:.1f} %", flush=True)
    return rows, spp_path, n_seeds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--path-spp", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--bf-spp", type=int, nargs="+", default=[8, 16, 32, 48, 56, 64, 128])
    ap.add_argument("--fast-spp", type=int, nargs="+", default=[16, 32, 48, 64, 96],
                    help="spp of the brightfield+tiles+quiet series")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--bias-seeds", type=int, default=16)
    ap.add_argument("--bias-spp-path", type=int, default=1024)
    ap.add_argument("--bias-spp-bf", type=int, default=256)
    ap.add_argument("--ablation-spp", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="fewer settings (a smoke run)")
    ap.add_argument("--out", type=Path, default=Path("results/benchmarks/integrator.md"))
    a = ap.parse_args()
    if a.quick:
        a.path_spp, a.bf_spp, a.repeats, a.bias_seeds, a.ablation_spp = [16, 64], [16, 64], 1, 6, 8
        a.fast_spp = [16, 64]
        a.bias_spp_path, a.bias_spp_bf = 256, 64
    from simbench.render import estimate_mc_noise

    configs = ([("path", s) for s in a.path_spp] + [("brightfield", s) for s in a.bf_spp]
               + [("brightfield+tiles+quiet", s) for s in a.fast_spp])
    rends = {}
    for c in configs:
        rends[c] = make_renderer(*c)
        rends[c][0].radiance(FRAME)                     # compile (and warm up)
    times = {c: [] for c in configs}
    for _ in range(a.repeats):                         # interleaved: same load for both
        for c in configs:
            times[c].append(frame_time(rends[c][0]))
    rows = []
    for c in configs:
        r, spp = rends[c]
        n = estimate_mc_noise(r, FRAME, pairs=PAIRS)
        dt = float(np.median([w for w, _ in times[c]]))
        cpu = float(np.median([u for _, u in times[c]])) / CORES
        rows.append({"integrator": c[0], "spp": spp, "wall": dt, "t": cpu, "obj": n["mc_noise_object"],
                     "p95": n["mc_noise_object_p95"], "bg": n["mc_noise_background"],
                     "shot_mid": n["camera_shot_noise_mid_grey"], "shot_bg": n["camera_shot_noise_background"]})
        print(f"{c[0]:24s} {spp:4d} spp: {dt:6.2f} s/frame wall, {cpu:6.2f} CPU s / {CORES} cores  MC noise object {n['mc_noise_object']:.4f} "
              f"(p95 {n['mc_noise_object_p95']:.4f}) background {n['mc_noise_background']:.5f}", flush=True)
        del r
        rends[c] = None
    shot_mid = rows[0]["shot_mid"]
    target = 0.5 * shot_mid
    lo = min(y["obj"] for y in rows if y["integrator"] == "path")
    hi = max(y["obj"] for y in rows if y["integrator"] == "path")
    res = {}
    for key in ("t", "wall"):                          # CPU s / cores, and wall seconds
        label = "CPU s / cores" if key == "t" else "wall s"
        fits = {name: fit_power(*zip(*[(x[key], x["obj"]) for x in rows if x["integrator"] == name]))
                for name in ("path",) + BF_SERIES}
        res[key] = {"fits": fits, "path_at_target": time_for(target, *fits["path"])}
        for name in BF_SERIES:
            speed = [(x["spp"], x["obj"], x[key], time_for(x["obj"], *fits["path"]),
                      time_for(x["obj"], *fits["path"]) / x[key], lo <= x["obj"] <= hi)
                     for x in rows if x["integrator"] == name]
            met = [x for x in rows if x["integrator"] == name and x["obj"] < target and x[key] <= 2.0]
            res[key][name] = {"speed": speed, "met": [x["spp"] for x in met],
                              "at_target": time_for(target, *fits[name])}
            for spp, o, t, tp, sp, inside in speed:
                print(f"[{label}] noise {o:.4f}: {name} {t:.2f} s ({spp} spp), path {tp:.1f} s "
                      f"({'interpolated' if inside else 'extrapolated'}) -> {sp:.1f}x", flush=True)
            print(f"[{label}] target: MC noise on the object < {target:.4f} (half the shot noise at mid "
                  f"grey) at <= 2 s/frame: {name}: {'met at ' + str(met[0]['spp']) + ' spp' if met else 'not met'}"
                  f"; its fit reaches it at {res[key][name]['at_target']:.2f} s/frame, path at "
                  f"{res[key]['path_at_target']:.0f} s/frame", flush=True)

    abl = ablation(a.ablation_spp, a.repeats)
    bias_rows, bias_spp_path, bias_seeds = bias_check(a.bias_seeds, a.bias_spp_path, a.bias_spp_bf)

    load = os.getloadavg()
    lines = [
        "# Render noise at equal time: `brightfield` against the stock `path`", "",
        f"Machine: {platform.machine()}, {CORES} cores, Python {platform.python_version()}; load average at "
        f"the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}. Produced by "
        "`python benchmarks/bench_integrator.py`.", "",
        "The machine is shared with other work, so wall times vary from run to run (the stock path "
        "tracer's seconds per frame at 64 spp in render.md, timed on an idle machine, are about its "
        "CPU s / cores figure here). Two time measures, both per frame: **wall** seconds, and **CPU s / cores**, the "
        "CPU seconds of the rendering process (all Dr.Jit threads) over the number of cores: what the "
        "frame takes on this machine when nothing else runs. Both integrators were timed interleaved in "
        "one process (median of the repeats).", "",
        "Scene: 640x480, default optics and gear on its slide (the bench_render scenario, frame 2: focus "
        "at the gear's mid-height), the telecentric sensor, one scene for both. Noise: after the "
        f"diffraction PSF, per seed pair the std of the difference / sqrt 2, pooled over {PAIRS} "
        "independent pairs (jackknife standard error over the pairs), on the object (pixels whose "
        "smoothed mean departs from the background by > 2 %: gear and halo) and on the background, as "
        "fractions of the background signal (`simbench.render.estimate_mc_noise`). Settings above 64 spp: "
        "mean of passes of <= 64 spp, times summed.", "",
        "| integrator | spp | wall s / frame | CPU s / cores | MC noise on object | object p95 | "
        "MC noise on background |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for x in rows:
        lines.append(f"| {x['integrator']} | {x['spp']} | {x['wall']:.2f} | {x['t']:.2f} | {x['obj']:.4f} | "
                     f"{x['p95']:.4f} | {x['bg']:.5f} |")
    lines += ["", f"Camera shot noise: {rows[0]['shot_bg']:.4f} at the background level, {shot_mid:.4f} at "
              f"mid grey (half the full well); the target is MC noise on the object < {target:.4f}.", ""]
    lines += [f"`brightfield` is the plugin with its default options; `brightfield+tiles+quiet` sets "
              f"`[render.integrator_options]` {FAST} (8x8-pixel tiles sharing one pupil lattice, the "
              "empty field's pixels at 8 samples; see the notes below). The presets keep the defaults: a "
              "changed default would change the frames of every cached dataset without changing its "
              "scenario key.", ""]
    for key, label in (("t", "CPU s / cores"), ("wall", "wall s")):
        r = res[key]
        ap_, bp = r["fits"]["path"]
        lines += [f"### Equal noise, time in {label}", "",
                  f"Power-law fits noise = a t^b: path a = {ap_:.4f}, b = {bp:.3f}; "
                  + "; ".join(f"{n} a = {r['fits'][n][0]:.4f}, b = {r['fits'][n][1]:.3f}" for n in BF_SERIES)
                  + ". Path's time to each noise level read off its fit (extrapolated below its lowest "
                  "measured noise).", "",
                  "| series | spp | noise | s | path s to the same noise | speed-up |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name in BF_SERIES:
            for spp, o, t, tp, sp, inside in r[name]["speed"]:
                lines.append(f"| {name} | {spp} | {o:.4f} | {t:.2f} | {tp:.1f}"
                             f"{'' if inside else ' (extrapolated)'} | {sp:.1f}x |")
        lines.append("")
        for name in BF_SERIES:
            m = r[name]["met"]
            lines.append(f"- Target (object MC noise < {target:.4f} at <= 2 s/frame, {label}), {name}: "
                         f"**{'met' if m else 'not met'}**"
                         f"{' at ' + ', '.join(str(v) for v in m) + ' spp' if m else ' by a measured setting'}; "
                         f"its fit reaches {target:.4f} at {r[name]['at_target']:.2f} s "
                         f"(path's fit at {r['path_at_target']:.0f} s).")
        lines.append("")
    lines += [f"## What each part does ({a.ablation_spp} spp, same frame)", "",
              "Each row changes one thing (the brightfield rows cumulatively down to the default and on to "
              "tiles + quiet pixels, then one change from one of those); time in CPU s / cores.", "",
              "| variant | CPU s / cores | MC noise on object | MC noise on background |",
              "|---|---:|---:|---:|"]
    for name, t, o, b in abl:
        lines.append(f"| {name} | {t:.2f} | {o:.4f} | {b:.5f} |")
    lines += ["",
              "## Bias check", "",
              f"A 48x48 crop at 0.074 um/px centred 8 um off axis (a tooth: walls, tip, halo), gear on its "
              f"slide, focus at z = 0; {bias_seeds} seeds each; reference: `path` at {bias_spp_path} spp. "
              "Crop mean: relative difference of the means over the crop, +- its standard error; blocks: "
              "4x4 blocks of 12x12 px; pixel z: per-pixel difference over its standard error from the "
              "seed-to-seed scatter of both (rms ~1 and few |z| > 4 when unbiased; with this few seeds the "
              "z's are t-distributed, rms up to ~1.1). sd ratio: per-pixel seed-to-seed std of the variant "
              "over the reference's (raw radiance, no PSF) at their own spp.", "",
              "| variant | spp | crop mean diff | +- | z | block max abs diff | block max abs z | pixel z rms | "
              "pixel abs z > 4 | sd ratio |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in bias_rows:
        lines.append(f"| {r['name']} | {r['spp']} | {r['rel_diff']*100:+.3f} % | {r['rel_se']*100:.3f} % | "
                     f"{r['z_total']:+.1f} | {r['block_rel_max']*100:.2f} % | {r['block_z_max']:.1f} | "
                     f"{r['pixel_z_rms']:.2f} | {r['pixel_z_gt4']*100:.1f} % | {r['pixel_sd_ratio']:.2f} |")
    lines += ["", NOTES]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
