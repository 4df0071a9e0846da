"""Benchmark of the whole tracker (:class:`estimators.tracker.PaperTracker`), single core.

Frames: 640 x 480 px, the default microscope (0.074 um/px), synthetic
brightfield frames of a 5 um thick 8-tooth gear from
:mod:`estimators.synthetic` (as in ``tests/estimators/test_tracker.py``): a
signed difference-of-Gaussians rim whose blur grows with the depth of the top
face under each pixel, Gaussian noise 0.5 %. Two kinds: a **phase object**
(no attenuation: the frames obey the transport-of-intensity equation, as a
transparent gear's do), tracked with the tracker's defaults (phase boundary);
and an **absorbing rim** (3 % interior attenuation), tracked with the
zero-crossing contour. Calibration on an 82-frame up-and-down scan; tracking
a 60-frame sequence (stage triangle, 2-4 deg tilt about a turning axis, 0.3
deg/frame spin, x-y drift).

Measured per frame (milliseconds, best and median over the frames of
``--repeats`` passes): the whole :meth:`PaperTracker.estimate` and its parts
(contour, orientation, Kalman predict + update, local depth, global depth),
with the global measure on the object box (default) and, for the phase
object, on the whole frame (the paper's). Target: 30 frames per second or
more (33 ms per frame).

Usage::

    python benchmarks/bench_tracker.py [--repeats 3] [--out results/benchmarks]

Prints the figures and writes ``tracker.md`` in the output folder.
"""
from __future__ import annotations

import os

from _single_thread import write_report  # first: one thread for BLAS, OpenMP, OpenCV

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

from scenes.camera import project  # noqa: E402
from estimators import synthetic  # noqa: E402
from estimators.pose.orientation import symmetric_geodesic_deg  # noqa: E402
from estimators.protocol import CalibrationRun, InitialGuess  # noqa: E402
from estimators.synthetic import (GEAR, MIC, R_CAL, S_CAL, T_CAL_XY, clicks_for, render,  # noqa: E402
                                  world_t)
from estimators.tracker import PaperTracker  # noqa: E402

PARTS = ("contour", "orientation", "spin", "symmetry", "kalman", "local_depth", "global_depth")


def sequence(T=60):
    return synthetic.sequence(T, turns=(20, 40))


ZERO_CROSSING = {"threshold": "otsu", "boundary": "zero_crossing"}
# (title, frame kind, PaperTracker options)
CASES = [("phase object, defaults", "phase", {}),
         ("phase object, global on whole frame", "phase", {"global_region": "frame"}),
         ("absorbing rim, zero-crossing contour", "absorbing", {"contour_params": ZERO_CROSSING}),
         # as on rendered frames, whose defocused phase masks no template matches well
         ("phase object, templates rejected (spin cue)", "phase", {"min_template_score": 1.01})]
ABSORB = {"phase": 0.0, "absorbing": 0.03}


def run_case(options: dict, cal_frames, seq, repeats: int) -> dict:
    tr = PaperTracker(**options)
    t0 = time.perf_counter()
    tr.calibrate(CalibrationRun(frames=cal_frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    t_cal = time.perf_counter() - t0
    s, poses, frames = seq
    tot, parts, rot, duv, dz, accepted = [], {p: [] for p in PARTS}, [], [], [], []
    for rep in range(repeats):
        tr.reset(InitialGuess(microscope=MIC, model=GEAR, clicks=clicks_for(*poses[0], seed=2),
                              stage_z=float(s[0])))
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            e = tr.estimate(f)
            dt = time.perf_counter() - t0
            if i == 0:          # the first frame also refines the clicked pose: timed apart
                first = dt
                continue
            tot.append(dt)
            for p in PARTS:
                parts[p].append(tr.timings.get(p, np.nan))
            if rep == 0:
                R, t = poses[i]
                rot.append(symmetric_geodesic_deg(e.R, R, GEAR.symmetries))
                duv.append(float(np.linalg.norm(e.uv - project(np.zeros((1, 3)), R, t, MIC)[0])))
                dz.append(e.stage_z - s[i])
                accepted.append(e.extra["template_searched"] and e.extra["template_accepted"])
    ms = lambda v: (1e3 * float(np.nanmin(v)), 1e3 * float(np.nanmedian(v)))  # noqa: E731
    return {"calibrate_s": t_cal, "first_ms": 1e3 * first, "total": ms(tot),
            "parts": {p: ms(v) for p, v in parts.items()},
            "rot_max": max(rot), "uv_max": max(duv), "z_rmse": float(np.sqrt(np.mean(np.square(dz)))),
            "accepted": float(np.mean(accepted))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/benchmarks")
    args = ap.parse_args(argv)
    load = os.getloadavg()
    s, poses = sequence()
    res, data = {}, {}
    for title, kind, options in CASES:
        if kind not in data:
            a = ABSORB[kind]
            data[kind] = (np.stack([render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i, absorb=a)
                                    for i, z in enumerate(S_CAL)]),
                          [render(R, t, s[i], seed=500 + i, absorb=a) for i, (R, t) in enumerate(poses)])
        cal_frames, frames = data[kind]
        res[title] = run_case(options, cal_frames, (s, poses, frames), args.repeats)
    machine = (f"{platform.machine()}, {os.cpu_count()} logical CPUs, Python "
               f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
               f"OpenCV {cv2.__version__}; BLAS/OpenMP/OpenCV threads pinned to 1")
    titles = [c[0] for c in CASES]
    lines = ["# Tracker: speed per frame (single core)", "",
             f"Generated by `benchmarks/bench_tracker.py` on "
             f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC (best and median "
             f"over {len(poses) - 1} frames x {args.repeats} passes; load average at start "
             f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}: other jobs may share the cores, so "
             "medians are pessimistic).", "",
             f"Machine: {machine}.", "",
             "Frames: 640 x 480 px uint16, default microscope (0.074 um/px), synthetic brightfield "
             "gear (8 teeth, 5 um thick) with depth-dependent blur (`estimators.synthetic`): a "
             "phase object (no attenuation, the frames obey the transport-of-intensity equation) "
             "and an absorbing rim (3 % attenuation); calibration on an 82-frame up-and-down "
             "scan; a 60-frame sequence (stage triangle below focus, 2-4 deg tilt, 0.3 deg/frame "
             "spin, x-y drift). PaperTracker defaults unless the column says otherwise (contour "
             "on a crop around the last detected region, phase boundary on the 2x2 grid, Otsu "
             "threshold; 32 top-face windows of 15 px, GLVN; GDER sigma 2.5 px on the object "
             "box; window-mean side cue; templates 0.5 -> 0.1 deg on the 2x grid, within 3 deg "
             "of the prediction). The first frame of a sequence (template refinement of the "
             "clicked pose, mirror test) is timed apart. Target: 30 frames per second (33.3 ms "
             "per frame).", "",
             "| stage | " + " | ".join(f"{t}: best ms | median ms" for t in titles) + " |",
             "|---|" + "---:|---:|" * len(titles)]
    print(f"machine: {machine}")
    rows = [("estimate(), whole", "total")] + [(p, p) for p in PARTS]
    for title, key in rows:
        vals = [res[t]["total"] if key == "total" else res[t]["parts"][key] for t in titles]
        lines.append(f"| {title} | " + " | ".join("n/a | n/a" if np.isnan(a) else f"{a:.2f} | {b:.2f}"
                                                 for a, b in vals) + " |")
        print(f"  {title:<22s} " + "   ".join(f"{a:7.2f} / {b:7.2f}" for a, b in vals)
              + "  ms (best / median)")
    lines += ["| first frame of a sequence | " + " | ".join(f"{res[t]['first_ms']:.1f} | "
                                                          for t in titles) + " |",
              "| calibrate (82 frames), s | " + " | ".join(f"{res[t]['calibrate_s']:.2f} | "
                                                         for t in titles) + " |"]
    verdict = [""]
    for t in titles:
        r = res[t]
        fps = 1e3 / r["total"][1]
        verdict.append(f"- {t}: {r['total'][1]:.1f} ms median per frame ({fps:.0f} frames/s; "
                       f"{'meets' if fps >= 30 else 'misses'} the 30 frames/s target); rotation "
                       f"error max {r['rot_max']:.2f} deg (modulo symmetries), uv error max "
                       f"{r['uv_max']:.2f} px, stage z RMSE {r['z_rmse']:.3f} um; template "
                       f"searched and accepted on {100 * r['accepted']:.0f} % of the frames.")
    verdict += ["",
                "The contour (its filters on a crop of the last detected region plus 40 px; the "
                "phase boundary adds the inverse Laplacian on the 2x2 grid) and the template "
                "search (about 60 templates per update, budget 100) dominate; local depth (32 "
                "windows, closed-form eq. 7) is about a millisecond; the global step is "
                "dominated by GDER, which the fixed-size box around the object cuts several-"
                "fold. The Kalman line is the predict + update + chart recentring of the "
                "12-state pose model (where the templates are rejected, also the silhouette "
                "at the prediction whose centroid offset and harmonic the measurement uses). "
                "Calibration includes the contour on every scan frame (the contour offset "
                "against the stage, `contour_bias=\"calibrated\"`: about 1 s of its 1.4 s). The machine's load average (other jobs on its cores) "
                "inflates the medians; the best-of column is the figure to compare.", "",
                "On rendered frames (the `orientation` and `rotate-translate` reports give the "
                "speed of each run) the phase mask of a gear several um from focus matches no "
                "silhouette well (IoU 0.7-0.85): the template search is skipped there "
                "(`template_search_margin`), so those frames cost less than these. The last "
                "column rejects every template as those frames do (its search still runs here, "
                "the masks scoring above the gate): the spin line is the rotation about the "
                "optical axis from the teeth's angular harmonic, empty where the templates are "
                "accepted. The symmetry line is the image's centre of 8-fold symmetry "
                "(`position=\"symmetry\"`); 0 on the frames its gates skip (a global branch "
                "still a guess, an asymmetry beyond the calibration's)."]
    print("\n".join(verdict))
    lines += verdict
    write_report(args.out, "tracker.md", lines)


if __name__ == "__main__":
    main()
