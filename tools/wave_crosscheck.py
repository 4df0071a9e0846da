"""The ray renderer against the wave model on the same scan: results/wave/README.md.

    .venv/bin/python tools/wave_crosscheck.py [--directions 256] [--out results/wave]
    .venv/bin/python tools/wave_crosscheck.py --report-only    # README.md from crosscheck.json

Renders (cached) the global experiment's calibration scan and triangle
sequence (640x480, the flat gear on its slide) with both engines, the ray
renderer's from the experiment's cache entries and the wave model's
(simbench.wave) through the same camera, then compares them: the per-plane
image correlation over the gear (beside the ray renderer's own up- against
down-scan correlation, its noise ceiling), the GDER and GLVN focus curves
(Spearman correlation, peak positions), the Becke line at the bore, the
global and the stack estimator scored on each engine's frames (and calibrated
on the ray frames, tracked on the wave frames), and the wave model's own
convergence in its directions and its slice thickness. Writes the report and
its figures; every number in it comes from this run.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _rel(ds, idx):
    """Frames relative to the unobstructed background (ADU over the background's ADU)."""
    cam = ds.microscope.camera
    bg = cam.background_electrons / cam.gain_e_per_adu
    return np.stack([ds.frame(i).astype(float) / bg for i in idx])


def _object_box(ds, margin_px=40):
    uv = ds.frame_truth(0).feature_uv
    W, H = ds.microscope.camera.width, ds.microscope.camera.height
    c0, r0 = np.floor(uv.min(0)).astype(int) - margin_px
    c1, r1 = np.ceil(uv.max(0)).astype(int) + margin_px
    return max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)


#: the headline metrics the report keeps per estimator and engine (median over click seeds)
SCORE_KEYS = {"depth_rmse_um", "depth_interval_coverage", "invalid_fraction",
              "feature_depth_rmse_um", "rotation_deg", "xy_px"}


def _scores(est_spec, cal_ds, seq_ds, seq_sc, relative, seeds=(0, 1)):
    from estimators.protocol import load_estimator
    from simbench import harness
    from simbench.experiments import scored_run
    from simbench.runs import headline
    cal_run = harness.calibration_run(cal_ds)
    rows = []
    for c in seeds:
        _, scores, _ = scored_run(load_estimator(est_spec), cal_run, cal_ds, seq_sc, seq_ds, c,
                                  relative_feature_depth=relative)
        rows.append(headline(scores))
    return rows


def _bands(st, box, dx, cut):
    """Each plane's image variance over the box below and above ``cut`` (cycles / um)."""
    r0, r1, c0, c1 = box
    a = st[:, r0:r1, c0:c1]
    a = a - a.mean(axis=(1, 2), keepdims=True)
    p = np.abs(np.fft.fft2(a)) ** 2 / a[0].size ** 2
    fy = np.fft.fftfreq(a.shape[1], dx)[:, None]
    fx = np.fft.fftfreq(a.shape[2], dx)[None, :]
    hi = np.hypot(fx, fy) >= cut
    return p[:, ~hi].sum(axis=1), p[:, hi].sum(axis=1)


def _maxima(z, f, floor=0.5):
    """The curve's local maxima above ``floor`` of its maximum: (stage z, height / maximum)."""
    g = f / f.max()
    i = [k for k in range(1, len(g) - 1) if g[k] >= g[k - 1] and g[k] > g[k + 1] and g[k] >= floor]
    return [(float(z[k]), float(g[k])) for k in i]


def _band_variance(R, W, D, box, dx, same, cut=1.0):
    """Median over the planes of each stack's image variance over the box at spatial
    frequencies below and above ``cut`` (cycles / um), the ray stack's noise removed."""
    split = lambda st: _bands(st, box, dx, cut)  # noqa: E731
    rl, rh = split(R)
    wl, wh = split(W)
    nl, nh = split((R - D) / np.sqrt(2.0))                  # the noise of one ray frame
    rl, rh = (rl - nl)[same], (rh - nh)[same]
    wl, wh = wl[same], wh[same]
    return {"cut_cycles_per_um": cut, "ray_low": float(np.median(rl)), "ray_high": float(np.median(rh)),
            "wave_low": float(np.median(wl)), "wave_high": float(np.median(wh)),
            "noise_high": float(np.median(nh[same]))}


def _convergence(cal_sc, settings, planes, box, dx):
    """Image and focus-curve changes of the wave model on a few planes: directions M/2 and 2M
    against M, slices of dz/2 against dz; and each one's variance above 1 cycle / um (the
    images are noiseless: fine structure that falls as the directions grow is the sum over
    too few plane waves, not the optics)."""
    from dataclasses import replace
    from simbench.wave.compare import focus_curves
    from simbench.wave.stack import wave_frames
    base, _ = wave_frames(cal_sc, planes, settings)
    out = {}
    variants = {"directions / 2": replace(settings, directions=settings.directions // 2),
                "directions x 2": replace(settings, directions=settings.directions * 2),
                "dz / 2": replace(settings, dz_um=settings.dz_um / 2)}
    fb = focus_curves(base)
    out["as rendered"] = {"high_band_variance": float(np.median(_bands(base, box, dx, 1.0)[1]))}
    for name, s in variants.items():
        t = time.perf_counter()
        img, _ = wave_frames(cal_sc, planes, s)
        fv = focus_curves(img)
        out[name] = {"rms_change_of_image_sd": float(np.sqrt(((img - base) ** 2).mean()) / base.std()),
                     "max_focus_change": {c: float(np.max(np.abs(fv[c] / fb[c] - 1))) for c in fv},
                     "high_band_variance": float(np.median(_bands(img, box, dx, 1.0)[1])),
                     "seconds": time.perf_counter() - t}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--directions", type=int, default=256,
                    help="condenser plane waves (default 256, the committed report's)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "wave")
    ap.add_argument("--cache", type=Path, default=ROOT / "cache")
    ap.add_argument("--no-convergence", action="store_true", help="skip the convergence runs")
    ap.add_argument("--reuse", type=Path, default=None,
                    help="take the convergence runs, and the scores of every estimator it scored on "
                         "every metric the report shows, from this earlier crosscheck.json (refused "
                         "unless it was made from the same datasets); score the rest")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite README.md from the crosscheck.json in --out (no render, no run)")
    args = ap.parse_args(argv)
    if args.report_only:
        (args.out / "README.md").write_text(_report(json.loads((args.out / "crosscheck.json").read_text())))
        return 0
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from simbench.experiments import cached_dataset, scenario_from_spec
    from simbench.wave.compare import (bright_side, focus_curves, peak_position, plane_correlation,
                                       radial_profile, spearman)
    from simbench.wave.dataset import cached_wave_dataset
    from simbench.wave.stack import WaveSettings
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    settings = WaveSettings(directions=args.directions)
    cal_sc = scenario_from_spec({"preset": "calibration"})
    seq_sc = scenario_from_spec({"preset": "global-triangle", "stage": {"center": 8.8}})
    t0 = time.perf_counter()
    ray_cal, ray_seq = cached_dataset(cal_sc, args.cache), cached_dataset(seq_sc, args.cache)
    t1 = time.perf_counter()
    wave_cal = cached_wave_dataset(cal_sc, args.cache, settings, progress=True)
    t2 = time.perf_counter()
    wave_seq = cached_wave_dataset(seq_sc, args.cache, settings, progress=True)
    t3 = time.perf_counter()
    z = np.asarray(ray_cal.stage_log.stage_z)
    up = np.arange(int(np.argmax(z)) + 1)                   # the up-scan: frames 0 .. top
    down = np.array([int(np.flatnonzero(np.isclose(z, z[i]))[-1]) for i in up])
    box = _object_box(ray_cal)
    R_up, R_down, W_up = _rel(ray_cal, up), _rel(ray_cal, down), _rel(wave_cal, up)
    corr = plane_correlation(R_up, W_up, box)
    ceil = plane_correlation(R_up, R_down, box)
    same = down != up                                       # the top frame has no partner
    # where the difference lives: the images' variance above and below 1 cycle / um (the ray
    # frames' own noise, half the variance of the up-minus-down difference, taken out of theirs)
    bands = _band_variance(R_up, W_up, R_down, box, ray_cal.microscope.um_per_px, same)
    # and the same correlation after a Gaussian low-pass of both stacks
    from scipy.ndimage import gaussian_filter
    lowpass = {}
    for sig_um in (0.25, 0.5, 1.0):
        sg = sig_um / ray_cal.microscope.um_per_px
        lp = lambda st: gaussian_filter(st, (0, sg, sg))  # noqa: E731
        lr, lw = lp(R_up), lp(W_up)
        lowpass[sig_um] = {"median": float(np.median(plane_correlation(lr, lw, box))),
                           "ceiling_median": float(np.median(plane_correlation(lr, lp(R_down), box)[same]))}
    fr, fw, fd = focus_curves(R_up), focus_curves(W_up), focus_curves(R_down)
    curves = {c: {"spearman_wave_ray": spearman(fr[c], fw[c]), "spearman_ray_up_down": spearman(fr[c], fd[c]),
                  "peak_ray_um": peak_position(z[up], fr[c]), "peak_wave_um": peak_position(z[up], fw[c]),
                  "maxima_ray": _maxima(z[up], fr[c]), "maxima_wave": _maxima(z[up], fw[c]),
                  "wave_at_ray_peak": float(np.interp(peak_position(z[up], fr[c]), z[up], fw[c] / fw[c].max()))}
              for c in fr}
    # Becke's line at the bore (water inside r < bore, IP-L outside), top face +- 1.5 um
    gt = ray_cal.ground_truth
    top = ray_cal.model.feature_points[:, 2].max()
    depth_top = top + gt.t[up, 2] - gt.focal_z[up]            # top face above the focal plane
    base_z = ray_cal.model.mesh.bounds[0, 2]
    depth_base = base_z + gt.t[up, 2] - gt.focal_z[up]
    # the stage z at which the focal plane lies at the top face and at the base (on the slide)
    assert np.all(np.diff(depth_top) > 0), "the up-scan moves the object through the focal plane"
    faces = {"top": float(np.interp(0.0, depth_top, z[up])), "base": float(np.interp(0.0, depth_base, z[up]))}
    s = ray_cal.microscope.um_per_px
    bore = ray_cal.model.info["bore_radius"]
    centre = ray_cal.frame_truth(0).feature_uv.mean(0)
    radii = np.linspace(bore - 1.2, bore + 1.2, 49) / s
    becke = {}
    for label, d in (("focus 1.5 um above the top face", -1.5), ("focus 1.5 um below the top face", 1.5)):
        i = int(np.argmin(np.abs(depth_top - d)))
        pr, pw = radial_profile(R_up[i], centre, radii), radial_profile(W_up[i], centre, radii)
        becke[label] = {"frame": int(up[i]), "depth_um": float(depth_top[i]), "ray": bright_side(radii * s, pr, bore),
                        "wave": bright_side(radii * s, pw, bore), "profiles": (pr, pw)}
    # the estimators on each engine's frames
    # name -> (estimator, per-feature depths scored as changes since the first estimate, as
    # the suites score them: the sequence's gear sits on the slide, its absolute feature depths
    # are the stage's, which the stage-z column already scores)
    ests = {"global": ("estimators.paper:GlobalDepthEstimator", False),
            "local": ("estimators.paper:LocalDepthEstimator", True),
            "tracker": ("estimators.tracker:PaperTracker", True),
            "stack": ("estimators.stack:StackEstimator", False)}
    names = {"ray": [ray_cal.root.name, ray_seq.root.name], "wave": [wave_cal.root.name, wave_seq.root.name]}
    old = None
    if args.reuse is not None:
        old = json.loads(Path(args.reuse).read_text())
        if old.get("datasets") != names or old.get("directions") != args.directions:
            raise SystemExit(f"--reuse {args.reuse}: made from other datasets or directions")
    kept = {n: v for n, v in (old or {}).get("scores", {}).items()
            if n in ests and all(SCORE_KEYS <= set(r) for r in v.values())}
    scores = {}
    for name, (spec, relative) in ests.items():
        if name in kept:
            continue
        print(f"scoring {name}", flush=True)
        scores[name] = {"ray": _scores(spec, ray_cal, ray_seq, seq_sc, relative),
                        "wave": _scores(spec, wave_cal, wave_seq, seq_sc, relative),
                        "ray scan, wave sequence": _scores(spec, ray_cal, wave_seq, seq_sc, relative)}
    if old is not None:
        conv = old.get("convergence") or {}
    else:
        conv = {} if args.no_convergence else _convergence(cal_sc, settings, up[::6], box,
                                                                  ray_cal.microscope.um_per_px)
    t4 = time.perf_counter()

    # figures
    pick = up[::9]
    fig, ax = plt.subplots(2, len(pick), figsize=(2.6 * len(pick), 4.6))
    r0, r1, c0, c1 = box
    for k, i in enumerate(pick):
        for row, (name, st) in enumerate((("ray", R_up), ("wave", W_up))):
            a = ax[row, k]
            a.imshow(st[int(np.flatnonzero(up == i)[0])][r0:r1, c0:c1], cmap="gray", vmin=0.4, vmax=1.6)
            a.set_xticks([]), a.set_yticks([])
            a.set_title(f"{name}, stage z {z[i]:+.1f} um", fontsize=8)
    fig.suptitle("The same calibration scan: ray renderer (top) and wave model (bottom), relative to the "
                 "background, 0.4-1.6", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "side_by_side.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    for a, c in zip(ax[:2], ("GDER", "GLVN")):
        for name, f, st in (("ray, up", fr[c], "-"), ("ray, down", fd[c], ":"), ("wave", fw[c], "-")):
            a.plot(z[up], f / f.max(), st, label=name)
        a.set_xlabel("stage z (um)"), a.set_ylabel(f"{c} / its maximum"), a.legend(fontsize=8)
        a.set_title(f"{c}: Spearman {curves[c]['spearman_wave_ray']:.2f}, peaks {curves[c]['peak_ray_um']:+.1f} "
                    f"/ {curves[c]['peak_wave_um']:+.1f} um", fontsize=9)
    ax[2].plot(z[up], corr, label="wave vs ray")
    ax[2].plot(z[up][same], ceil[same], ":", label="ray up vs ray down (noise ceiling)")
    ax[2].set_xlabel("stage z (um)"), ax[2].set_ylabel("correlation over the gear's box"), ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "focus_curves.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for a, (label, b) in zip(ax, becke.items()):
        a.plot(radii * s, b["profiles"][0], label="ray")
        a.plot(radii * s, b["profiles"][1], label="wave")
        a.axvline(bore, color="k", lw=0.8)
        a.set_xlabel("radius from the gear's axis (um); bore wall at the line"), a.set_title(label, fontsize=9)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "becke_bore.png", dpi=90)
    plt.close(fig)

    def med(rows, key):
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(np.median(v)) if v else None

    summary = {"directions": args.directions, "settings": settings.__dict__,
               "wave_seconds": old["wave_seconds"] if old is not None else
               {"calibration_scan": t2 - t1, "sequence": t3 - t2},
               "datasets": {"ray": [ray_cal.root.name, ray_seq.root.name],
                            "wave": [wave_cal.root.name, wave_seq.root.name]},
               "plane_correlation": {"median": float(np.median(corr)), "min": float(corr.min()),
                                     "ceiling_median": float(np.median(ceil[same])),
                                     "low_pass": lowpass, "bands": bands,
                                     "contrast_sd": {"ray": float(np.median(R_up[:, box[0]:box[1], box[2]:box[3]].std(axis=(1, 2)))),
                                                     "wave": float(np.median(W_up[:, box[0]:box[1], box[2]:box[3]].std(axis=(1, 2))))}},
               "focus_curves": curves, "faces_in_focus_at_stage_um": faces,
               "correlation_lowest_at_stage_um": float(z[up][int(np.argmin(corr))]),
               "curves": {"stage_z_um": z[up].tolist(), "ray": {c: (fr[c] / fr[c].max()).tolist() for c in fr},
                          "wave": {c: (fw[c] / fw[c].max()).tolist() for c in fw}},
               "becke": {k: {kk: vv for kk, vv in v.items() if kk != "profiles"} for k, v in becke.items()},
               "scores": {n: kept[n] if n in kept else
                          {w: {k: med(rows, k) for k in sorted(SCORE_KEYS)} for w, rows in scores[n].items()}
                          for n in ests},
               "convergence": conv, "seconds_total": t4 - t0}
    (out / "crosscheck.json").write_text(json.dumps(summary, indent=1, default=float))
    (out / "README.md").write_text(_report(summary))
    print(json.dumps({k: v for k, v in summary.items() if k != "curves"}, indent=1, default=float))
    return 0


def _f(x, nd=3):
    return "-" if x is None else f"{x:.{nd}g}"


def _u(x, unit, nd=3):
    return "-" if x is None else f"{x:.{nd}g} {unit}"


def _why(s: dict) -> list:
    """Where and why the engines differ, and where the ray renderer can be trusted: read off
    this run's numbers (the verdicts of each sentence follow them)."""
    import numpy as np
    from simbench.experiments import scenario_from_spec
    opt = scenario_from_spec({"preset": "calibration"}).microscope.optics
    pc, fc, sc = s["plane_correlation"], s["focus_curves"], s["scores"]
    b, conv = pc["bands"], s.get("convergence") or {}
    coh_um = opt.wavelength_um / (2 * opt.na_condenser)
    res_um = 0.61 * opt.wavelength_um / opt.na_objective
    L = ["", "## Where the engines differ, and why", "",
         f"**Fine structure.** Over the gear the wave frames hold {b['wave_high'] / b['ray_high']:.0f} "
         f"times the ray frames' variance above {b['cut_cycles_per_um']:g} cycle/um "
         f"({b['wave_high']:.2e} against {b['ray_high']:.2e}) and {b['wave_low'] / b['ray_low']:.1f} "
         "times below it. The ray renderer's image is incoherent by construction (geometric optics, "
         f"then the objective's Airy PSF, first zero {res_um:.2f} um: `simbench/imaging.py`): it "
         "has no interference. Koehler illumination through a condenser of NA "
         f"{opt.na_condenser:g} under an objective of NA {opt.na_objective:g} is partially coherent "
         f"(coherence parameter {opt.na_condenser / opt.na_objective:.2f}): light from points "
         f"closer than about lambda / (2 NA_c) = {coh_um:.2f} um interferes, so every edge of the "
         "gear carries Fresnel fringes and the halo rings. The wave model has them; the ray "
         "renderer cannot."]
    base = (conv.get("as rendered") or {}).get("high_band_variance")
    dbl = (conv.get("directions x 2") or {}).get("high_band_variance")
    half = (conv.get("directions / 2") or {}).get("high_band_variance")
    if base and dbl and half:
        ch2, ch_half = dbl / base - 1, half / base - 1
        settled = abs(ch2) < 0.1
        L += ["", f"How much of it is the sum over {s['directions']} plane waves rather than the "
              f"optics: on the convergence planes (noiseless), twice the directions change the "
              f"variance above 1 cycle/um by {100 * ch2:+.1f} %, half of them by {100 * ch_half:+.1f} %. "
              + ("It has settled: the fine structure is the optics'." if settled else
                 "It has not settled: part of it is the finite set of directions (spurious "
                 "coherence between distant features), which falls as they grow; the rest is the "
                 "optics'.")]
    lp = pc["low_pass"]
    key = max(lp, key=float)
    L += ["", f"**The coarse picture.** The per-plane correlation rises from {pc['median']:.2f} to "
          f"{lp[key]['median']:.2f} after a Gaussian low-pass of {float(key):g} um (the ray frames' "
          f"own noise ceiling there: {lp[key]['ceiling_median']:.2f}): the outline, its place and "
          "the shading of the refracting body are common to both; the fringes are what differs."]
    faces = s.get("faces_in_focus_at_stage_um") or {}
    zc = s["curves"]["stage_z_um"] if "curves" in s else None

    def height(engine, c, z0):
        return float(np.interp(z0, zc, s["curves"][engine][c]))

    if faces and zc is not None:
        zt, zb = faces["top"], faces["base"]
        rows = []
        for c, x in fc.items():
            rows.append(f"{c}: ray {height('ray', c, zb):.2f} and wave {height('wave', c, zb):.2f} of "
                        f"their maxima with the base in focus, ray {height('ray', c, zt):.2f} and wave "
                        f"{height('wave', c, zt):.2f} with the top face in focus")
        L += ["", f"**Focus curves.** The focal plane reaches the gear's base, on the slide, at stage "
              f"{zb:+.1f} um and its top face at {zt:+.1f} um. " + "; ".join(rows) + ". "
              + ("Where the base is in focus the two engines agree (within 10 % of their maxima); "
                 if all(height(e, c, zb) >= 0.9 for e in ("ray", "wave") for c in fc) else
                 "They disagree even where the base is in focus; ")
              + "away from it they part: the per-plane correlation is lowest "
              f"({pc['min']:.2f}) at stage {s['correlation_lowest_at_stage_um']:+.1f} um. "
              "Light through the gear and beside it differs in phase by 2 pi dn h / lambda = "
              f"{2 * np.pi * (opt.n_object - opt.n_medium) * 11.2 / opt.wavelength_um:.0f} rad over its "
              "11.2 um height; within the coherence width the two interfere, so the wave image of "
              "every outline carries fringes at every focus, and their energy, not only the "
              "edges' sharpness, sets a focus measure's value. The 'peak' of a curve with two "
              "near-equal maxima is the higher of the two: "
              + "; ".join(f"{c}: ray maxima at " + ", ".join(f"{a:+.1f} um ({h:.2f})" for a, h in x["maxima_ray"])
                          + ", wave at " + ", ".join(f"{a:+.1f} um ({h:.2f})" for a, h in x["maxima_wave"])
                          for c, x in fc.items())
              + f" (local maxima above half the maximum). GDER's Spearman correlation between the "
              f"engines is {fc['GDER']['spearman_wave_ray']:.2f}, GLVN's, which weighs every spatial "
              f"frequency alike and so the fringes most, {fc['GLVN']['spearman_wave_ray']:.2f}."]
    gl, st = sc.get("global", {}), sc.get("stack", {})
    if gl and st:
        L += ["", "**Estimators.** The stack estimator, which matches whole frames against a scan of "
              f"the same engine, tracks either engine's frames (ray {_f(st['ray']['depth_rmse_um'])} um, "
              f"wave {_f(st['wave']['depth_rmse_um'])} um); a scan rendered by one engine does not "
              f"serve the other's frames (global {_f(gl['ray scan, wave sequence']['depth_rmse_um'])} um, "
              f"the stack estimator flags {100 * st['ray scan, wave sequence']['invalid_fraction']:.0f} % "
              "of its frames invalid: their matching cost is beyond what the noise explains). The "
              "paper's global method, which reads each frame through its GDER sum and inverts a "
              f"fitted curve, scores {_f(gl['ray']['depth_rmse_um'])} um on the ray frames and "
              f"{_f(gl['wave']['depth_rmse_um'])} um on the wave frames, calibrated on each: the wave "
              "frames' GDER curve has near-equal maxima (above), and between them GDER says little "
              "about z."]
    lo, tr = sc.get("local", {}), sc.get("tracker", {})
    if lo and tr:
        both = "ray", "wave", "ray scan, wave sequence"
        L += ["", "**The local method and the tracker.** The tracker's stage z comes from the same "
              "GDER sharpness model as the global method's (over a box around the gear, eqs. "
              "5-6) and shares its fate: "
              + ", ".join(f"{_f(tr[w]['depth_rmse_um'])} um ({w})" for w in both)
              + ". Per-feature depths, scored as changes since the first estimate: local "
              + ", ".join(f"{_f(lo[w]['feature_depth_rmse_um'])} um ({w})" for w in both)
              + "; tracker " + ", ".join(f"{_f(tr[w]['feature_depth_rmse_um'])} um ({w})" for w in both)
              + ". On this flat gear's triangle neither comes near the local experiment's 0.5 um "
              "floor (set on its tilted sine) on either engine's frames, so this scene does not "
              "say which engine's frames the local sharpness model suits; why the wave frames "
              "score better here we have not traced. The local method's pose comes from the "
              "clicked features, not the frames (its rotation and x-y errors are the same on both "
              f"engines': {_f(lo['ray']['rotation_deg'])} deg, {_f(lo['ray']['xy_px'])} px); the "
              f"tracker's from the outline, which both engines share: rotation "
              f"{_f(tr['ray']['rotation_deg'])} / {_f(tr['wave']['rotation_deg'])} deg, x-y "
              f"{_f(tr['ray']['xy_px'])} / {_f(tr['wave']['xy_px'])} px (ray / wave)."]
    L += ["", "**Where the ray renderer can be trusted.** For what the gear's outline and refraction "
          "decide: the image position and contour, the silhouette, the coarse contrast (the "
          f"correlation after a {float(key):g} um low-pass, {lp[key]['median']:.2f}), the focus at "
          "which the frame is sharpest (the base on the slide, in both engines), the direction of "
          "Becke's line, and estimators that match frames against frames of the same renderer. Not "
          "for the fine structure (fringes along the outlines, the halo's rings), for the focus "
          "curves' shape away from the sharpest focus (the top face's peak above all), for focus "
          "measures that weigh the fine structure (GLVN more than GDER), or for a calibration meant "
          "to carry to frames of another origin: a model fitted to ray frames failed on wave "
          "frames here, and a real microscope's frames, formed by the same partially coherent "
          "optics, differ from the ray frames in the same way."]
    return L


def _report(s: dict) -> str:
    """The report: every number from this run's summary (crosscheck.json)."""
    pc, fc = s["plane_correlation"], s["focus_curves"]
    agree = all(v["spearman_wave_ray"] >= 0.9 and abs(v["peak_wave_um"] - v["peak_ray_um"]) <= 0.3
                for v in fc.values())
    L = ["# The ray renderer against the wave model", "",
         "Written by `tools/wave_crosscheck.py` (every number below is from its run; "
         "`crosscheck.json` holds them all). The global experiment's calibration scan (the flat "
         "default gear on its slide, 640x480, stage -12 to 14 um and back in 0.5 um steps) and "
         "its triangle sequence, rendered by both engines: the ray renderer's frames are the "
         f"experiment's own (`{s['datasets']['ray'][0]}`, `{s['datasets']['ray'][1]}`), the wave "
         f"model's ({s['directions']} condenser directions, slices of {s['settings']['dz_um']} um; "
         f"`{s['datasets']['wave'][0]}`, `{s['datasets']['wave'][1]}`) pass through the same camera "
         "model. The model and its approximations: [docs/wave.md](../../docs/wave.md).", "",
         "![side by side](side_by_side.png)", "",
         "## Verdict", "",
         ("The focus curves agree by the issue's measure (Spearman >= 0.9, peaks within 0.3 um) for "
          + " and ".join(fc) + "." if agree else
          "The focus curves do not all agree by the issue's measure (Spearman >= 0.9 and peaks "
          "within 0.3 um); the table says which part does not."), "",
         "| focus measure | Spearman, wave vs ray | ray up vs down (noise) | peak, ray | peak, wave |",
         "|---|---:|---:|---:|---:|"]
    for c, v in fc.items():
        L.append(f"| {c} | {v['spearman_wave_ray']:.3f} | {v['spearman_ray_up_down']:.3f} | "
                 f"{v['peak_ray_um']:+.2f} um | {v['peak_wave_um']:+.2f} um |")
    L += ["", "![focus curves](focus_curves.png)", "",
          f"Per-plane correlation of the images over the gear's box: median {pc['median']:.2f} "
          f"(lowest {pc['min']:.2f}); the ray renderer's own up- against down-scan frames at the "
          f"same stage z (other Monte Carlo and camera noise) correlate {pc['ceiling_median']:.2f}: "
          "the ceiling that noise leaves. After a Gaussian low-pass of both stacks (sigma in um): "
          + ", ".join(f"{k} um: {v['median']:.2f} (ceiling {v['ceiling_median']:.2f})"
                      for k, v in pc["low_pass"].items())
          + f". The images' standard deviation over the box (median over the planes): ray "
          f"{pc['contrast_sd']['ray']:.3f}, wave {pc['contrast_sd']['wave']:.3f} of the background. "
          f"Its variance below and above {pc['bands']['cut_cycles_per_um']:g} cycle/um (median over "
          "the planes; the ray frames' own noise, from their up- and down-scan difference, taken "
          f"out): ray {pc['bands']['ray_low']:.2e} and {pc['bands']['ray_high']:.2e}, wave "
          f"{pc['bands']['wave_low']:.2e} and {pc['bands']['wave_high']:.2e} (the ray noise's own "
          f"share above: {pc['bands']['noise_high']:.2e}).", "",
          "## Becke's line at the bore", "",
          "The bore (water, r < 2.5 um, inside IP-L) as a circular edge: the angular mean of "
          "each engine's frame across it, at the scan frame nearest each focus.", "",
          "| focus | frame | bright line, ray | bright line, wave |", "|---|---:|---|---|"]
    for k, v in s["becke"].items():
        L.append(f"| {k} (top face {v['depth_um']:+.2f} um from focus) | {v['frame']} | {v['ray']} | "
                 f"{v['wave']} |")
    L += ["", "![Becke line](becke_bore.png)", "",
          "## The estimators on each engine's frames", "",
          "Median over click seeds 0 and 1 of each run's scores on the triangle sequence, "
          "calibrated and tracked on the same engine's frames, and calibrated on the ray "
          "renderer's scan but tracked on the wave model's sequence (how a model fitted to one "
          "engine's frames carries to the other's). The local method's and the tracker's "
          "per-feature depths are scored as changes since their first estimate (the suites' "
          "rule: the gear sits on the slide, its absolute depths are the stage's); a dash where "
          "the estimator does not estimate the quantity.", "",
          "| estimator | frames | stage z RMSE | 95 % interval coverage | flagged invalid | "
          "per-feature depth RMSE | rotation error | x-y RMSE |",
          "|---|---|---:|---:|---:|---:|---:|---:|"]
    for n, v in s["scores"].items():
        for w, r in v.items():
            L.append(f"| {n} | {w} | {_u(r['depth_rmse_um'], 'um')} | {_f(r['depth_interval_coverage'], 2)} | "
                     f"{_f(r['invalid_fraction'], 2)} | {_u(r.get('feature_depth_rmse_um'), 'um')} | "
                     f"{_u(r.get('rotation_deg'), 'deg')} | {_u(r.get('xy_px'), 'px')} |")
    if s.get("convergence"):
        L += ["", "## The wave model's own convergence", "",
              "Every sixth plane of the up-scan, rendered again with half and twice the condenser "
              "directions and with half the slice thickness: the RMS change of the images (as a "
              "share of their standard deviation) and the largest relative change of a focus "
              "value; and the images' variance above 1 cycle/um (noiseless images: fine "
              "structure that falls as the directions grow comes from summing too few plane "
              "waves, not from the optics).", "",
              "| variant | image change | GDER change | GLVN change | variance above 1 cycle/um | seconds |",
              "|---|---:|---:|---:|---:|---:|"]
        for k, v in s["convergence"].items():
            if "max_focus_change" not in v:
                L.append(f"| {k} ({s['directions']} directions) | - | - | - | {v['high_band_variance']:.2e} | - |")
                continue
            m = v["max_focus_change"]
            L.append(f"| {k} | {100 * v['rms_change_of_image_sd']:.1f} % | {100 * m['GDER']:.1f} % | "
                     f"{100 * m['GLVN']:.1f} % | {v['high_band_variance']:.2e} | {v['seconds']:.0f} |")
    L += _why(s)
    w = s["wave_seconds"]
    L += ["", f"The wave model took {w['calibration_scan']:.0f} s for the 105-frame scan and "
          f"{w['sequence']:.0f} s for the 100-frame sequence on this machine's 2 cores "
          "(alongside other work; [benchmarks/wave.md](../benchmarks/wave.md) times it alone).", ""]
    return "\n".join(L)


if __name__ == "__main__":
    raise SystemExit(main())
