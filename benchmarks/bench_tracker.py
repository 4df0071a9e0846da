"""Benchmark of the whole tracker (:class:`estimators.tracker.PaperTracker`), single core.

Frames: 640 x 480 px, the default microscope (0.074 um/px), synthetic
brightfield frames of a 5 um thick 8-tooth gear (signed difference-of-
Gaussians rim whose blur grows with the depth of the top face under each
pixel, 3 % interior attenuation, Gaussian noise 0.5 %), as in
``tests/estimators/test_tracker.py``. Calibration on an 82-frame up-and-down
scan; tracking a 60-frame sequence (stage triangle, 2-4 deg tilt about a
turning axis, 0.3 deg/frame spin, x-y drift).

Measured per frame (milliseconds, best and median over the frames of
``--repeats`` passes): the whole :meth:`PaperTracker.estimate` and its parts
(contour, orientation, Kalman predict + update, local depth, global depth),
with the global measure on the object box (default) and on the whole frame
(the paper's). Target: 30 frames per second or more (33 ms per frame).

Usage::

    python benchmarks/bench_tracker.py [--repeats 3] [--out results/benchmarks]

Prints the figures and writes ``tracker.md`` in the output folder.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

cv2.setNumThreads(1)

from scenes import GearSpec, Microscope, build_gear, euler_zyx_to_matrix  # noqa: E402
from scenes.camera import project  # noqa: E402
from scenes.geometry import axis_angle_to_matrix  # noqa: E402
from estimators.pose.orientation import symmetric_geodesic_deg  # noqa: E402
from estimators.pose.registration import simulate_clicks  # noqa: E402
from estimators.pose.silhouette import SilhouetteRenderer  # noqa: E402
from estimators.protocol import CalibrationRun, Clicks, InitialGuess  # noqa: E402
from estimators.tracker import PaperTracker  # noqa: E402

MIC = Microscope()
GEAR = build_gear(GearSpec(height=5.0))
REND = SilhouetteRenderer(GEAR)
HALF = GEAR.info["height"] / 2.0
TZ0 = -HALF
S0, BETA, BG = 0.6, 1.2, 1000.0
LEVELS = np.array([0.6, 1.0, 1.5, 2.2, 3.2, 4.6, 6.6, 9.5, 13.5])
PARTS = ("contour", "orientation", "kalman", "local_depth", "global_depth")


def world_t(t_xy, s):
    return np.array([t_xy[0], t_xy[1], TZ0 + s])


def render(R, t, s, seed=0, noise=5.0, rim=0.8):
    """Synthetic brightfield frame (uint16) of the gear at (R, t), stage s."""
    H, W = MIC.camera.shape
    uvv = project(REND.vertices, R, t, MIC)
    c0, r0 = (np.floor(uvv.min(0)) - 60).astype(int)
    c1, r1 = (np.ceil(uvv.max(0)) + 60).astype(int)
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, W), min(r1, H)
    cov = REND.render(R, t, MIC, window=(r0, c0, r1 - r0, c1 - c0), mode="coverage",
                      supersample=2).astype(np.float32)
    gv, gu = np.mgrid[r0:r1, c0:c1]
    xy = np.stack([(gu - MIC.camera.center[0]) * MIC.um_per_px - t[0],
                   (gv - MIC.camera.center[1]) * MIC.um_per_px - t[1]], -1)
    m = (xy - HALF * R[:2, 2]) @ np.linalg.inv(R[:2, :2]).T
    depth = m @ R[2, :2] + HALF * R[2, 2] + t[2] - MIC.focal_plane_z(s)
    sig = np.clip(S0 + BETA * np.abs(depth), LEVELS[0], LEVELS[-1]).astype(np.float32)
    j = np.clip(np.searchsorted(LEVELS, sig) - 1, 0, len(LEVELS) - 2)
    w = (sig - LEVELS[j]) / (LEVELS[j + 1] - LEVELS[j])
    lo, hi = np.zeros_like(cov), np.zeros_like(cov)
    used = np.unique(j)
    for q in np.union1d(used, used + 1):
        sa = math.hypot(1.0, LEVELS[q])
        ga = cv2.GaussianBlur(cov, (0, 0), sa)
        gb = cv2.GaussianBlur(cov, (0, 0), 2.5 * sa)
        img_q = BG * (1.0 - 0.03 * gb + rim / sa * (ga - gb))
        lo = np.where(j == q, img_q, lo)
        hi = np.where(j + 1 == q, img_q, hi)
    img = np.full((H, W), BG)
    img[r0:r1, c0:c1] = (1 - w) * lo + w * hi
    img += np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 4095).astype(np.uint16)


def clicks_for(R, t, seed):
    names = []
    for face, off in (("top", 0), ("bot", 2)):
        sel = GEAR.select(f"*_tip_*_{face}")
        names += [sel[(off + i * len(sel) // 4) % len(sel)] for i in range(4)]
    P = GEAR.feature_points[GEAR.feature_index(names)]
    return Clicks(names=names, uv=simulate_clicks(P, R, t, MIC, sigma_px=1.0, seed=seed))


R_CAL = euler_zyx_to_matrix(12.0, 2.5, -1.5)
T_CAL_XY = np.array([0.6, -0.4])
S_CAL = np.r_[np.linspace(-8.0, 8.0, 41), np.linspace(8.0, -8.0, 41)]


def sequence(T=60):
    k = np.arange(T)
    s = np.interp(k, [0, 20, 40, T - 1], [-0.9, -0.2, -0.7, -0.4])
    poses = []
    for i in k:
        axis = np.array([math.cos(0.05 * i), math.sin(0.05 * i), 0.0])
        R = axis_angle_to_matrix(axis * math.radians(3.0 + math.sin(0.1 * i))) \
            @ euler_zyx_to_matrix(12.0 + 0.3 * i, 0.0, 0.0)
        poses.append((R, world_t(T_CAL_XY + np.array([0.01 * i, 0.006 * i]), s[i])))
    return s, poses


def run_case(global_region: str, cal_frames, seq, repeats: int) -> dict:
    # these frames model an absorbing rim (DoG): the zero-crossing contour, not the phase default
    tr = PaperTracker(global_region=global_region,
                      contour_params={"threshold": "otsu", "boundary": "zero_crossing"})
    t0 = time.perf_counter()
    tr.calibrate(CalibrationRun(frames=cal_frames, stage_z=S_CAL, microscope=MIC, model=GEAR,
                                clicks=clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1)))
    t_cal = time.perf_counter() - t0
    s, poses, frames = seq
    tot, parts, rot, duv, dz = [], {p: [] for p in PARTS}, [], [], []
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
    ms = lambda v: (1e3 * float(np.nanmin(v)), 1e3 * float(np.nanmedian(v)))  # noqa: E731
    return {"calibrate_s": t_cal, "first_ms": 1e3 * first, "total": ms(tot),
            "parts": {p: ms(v) for p, v in parts.items()},
            "rot_max": max(rot), "uv_max": max(duv), "z_rmse": float(np.sqrt(np.mean(np.square(dz))))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/benchmarks")
    args = ap.parse_args(argv)
    load = os.getloadavg()
    cal_frames = np.stack([render(R_CAL, world_t(T_CAL_XY, z), z, seed=100 + i)
                           for i, z in enumerate(S_CAL)])
    s, poses = sequence()
    frames = [render(R, t, s[i], seed=500 + i) for i, (R, t) in enumerate(poses)]
    res = {g: run_case(g, cal_frames, (s, poses, frames), args.repeats) for g in ("object", "frame")}
    machine = (f"{platform.machine()}, {os.cpu_count()} logical CPUs, Python "
               f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
               f"OpenCV {cv2.__version__}; BLAS/OpenMP/OpenCV threads pinned to 1")
    lines = ["# Tracker: speed per frame (single core)", "",
             f"Generated by `benchmarks/bench_tracker.py` on "
             f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC (best and median "
             f"over {len(frames) - 1} frames x {args.repeats} passes; load average at start "
             f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}: other jobs may share the cores, so "
             "medians are pessimistic).", "",
             f"Machine: {machine}.", "",
             "Frames: 640 x 480 px uint16, default microscope (0.074 um/px), synthetic brightfield "
             "gear (8 teeth, 5 um thick) with depth-dependent blur; calibration on an 82-frame "
             "up-and-down scan; a 60-frame sequence (stage triangle below focus, 2-4 deg tilt, "
             "0.3 deg/frame spin, x-y drift). PaperTracker defaults (contour on a crop around the "
             "last contour, zero-crossing boundary for these DoG frames, Otsu threshold; 32 top-face windows of 15 px, GLVN; GDER sigma 2.5 px; window-mean side cue; "
             "templates 0.5 -> 0.1 deg on the 2x grid). The first frame of a sequence "
             "(template refinement of the clicked pose, mirror test) is timed apart. "
             "Target: 30 frames per second (33.3 ms per frame).", "",
             "| stage | global on object box: best ms | median ms | global on whole frame: best ms "
             "| median ms |", "|---|---:|---:|---:|---:|"]
    print(f"machine: {machine}")
    rows = [("estimate(), whole", "total")] + [(p, p) for p in PARTS]
    for title, key in rows:
        a = res["object"]["total"] if key == "total" else res["object"]["parts"][key]
        b = res["frame"]["total"] if key == "total" else res["frame"]["parts"][key]
        lines.append(f"| {title} | {a[0]:.2f} | {a[1]:.2f} | {b[0]:.2f} | {b[1]:.2f} |")
        print(f"  {title:<22s} object box {a[0]:7.2f} / {a[1]:7.2f} ms   whole frame "
              f"{b[0]:7.2f} / {b[1]:7.2f} ms  (best / median)")
    o, f = res["object"], res["frame"]
    lines += [f"| first frame of a sequence | {o['first_ms']:.1f} | | {f['first_ms']:.1f} | |",
              f"| calibrate (82 frames), s | {o['calibrate_s']:.2f} | | {f['calibrate_s']:.2f} | |"]
    fps_o, fps_f = 1e3 / o["total"][1], 1e3 / f["total"][1]
    verdict = ["",
               f"Whole tracker: {o['total'][1]:.1f} ms median per frame with the object box "
               f"({fps_o:.0f} frames/s; {'meets' if fps_o >= 30 else 'misses'} the 30 frames/s "
               f"target), {f['total'][1]:.1f} ms with the whole-frame GDER ({fps_f:.0f} frames/s).",
               "",
               f"Accuracy on this sequence (first pass, object box): rotation error max "
               f"{o['rot_max']:.2f} deg (modulo symmetries), uv error max {o['uv_max']:.2f} px, "
               f"stage z RMSE {o['z_rmse']:.3f} um; whole frame: {f['rot_max']:.2f} deg, "
               f"{f['uv_max']:.2f} px, {f['z_rmse']:.3f} um.", "",
               "The contour (its filters on a crop of the last contour's box plus 40 px) and the "
               "template search (about 60 templates per update, budget 100) dominate; local depth "
               "(32 windows, closed-form eq. 7) is a fraction of a millisecond; the global step "
               "is dominated by GDER, which the fixed-size box around the object cuts several-"
               "fold. The Kalman line is the predict + update + chart recentring of the 12-state "
               "pose model. The machine's load average (other jobs on its cores) inflates the "
               "medians; the best-of column is the figure to compare.", "",
               "These frames model an absorbing rim (difference of Gaussians), so the tracker "
               "runs here with the zero-crossing contour. Its default on transparent objects, "
               "the phase boundary, takes 12.6 ms against 9.4 ms for the zero crossing on the 340 px "
               "crop of a rendered frame (`results/benchmarks/pose.md` times it on a whole "
               "frame); on the rendered `rotate-translate` frames the whole tracker takes "
               "about 46-54 ms per frame (18-22 frames/s), under the 30 frames/s target."]
    print("\n".join(verdict))
    lines += verdict
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracker.md").write_text("\n".join(lines) + "\n")
    print(f"\nwrote {out / 'tracker.md'}")


if __name__ == "__main__":
    main()
