"""Benchmark of the 2-D position / registration / orientation / Kalman stages, single core.

Frame: 640 x 480 px, the default microscope (0.074 um/px; the gear is about
245 px across), a synthetic brightfield image of the gear (signed
difference-of-Gaussians rim, 2 % interior attenuation, Gaussian noise of 1 %)
at the paper's pose (eq. 9) unless stated.

Measured (best and median of repeats, milliseconds):

- contour extraction (:func:`estimators.pose.extract_contour`) on the frame;
- silhouette rendering: full frame (binary), and per template inside the
  orientation search (batch of 7, coarse 2x grid and full resolution);
- one orientation update while tracking: 40 frames of the gear turning by
  0.25 deg per frame about an oblique axis, each update starting from the
  previous estimate, masks from :func:`extract_contour` of brightfield frames;
  plus a first-frame update from the identity;
- orthographic registration from 32 and 8 simulated clicks (sigma 1 px);
- Kalman predict + update of the 12-state pose model.

Usage::

    python benchmarks/bench_pose.py [--budget 0.5] [--out results/benchmarks]

Prints the figures and writes ``pose.md`` in the output folder.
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


from scenes import Microscope, build_gear, euler_zyx_to_matrix  # noqa: E402
from scenes.geometry import axis_angle_to_matrix  # noqa: E402
from estimators.synthetic import dog_frame, tie_frame  # noqa: E402
from estimators.pose import (SilhouetteRenderer, TemplateOrientationEstimator, extract_contour,  # noqa: E402
                             register_orthographic, simulate_clicks, symmetric_geodesic_deg,
                             geodesic_deg, predict, update, pose_constant_velocity_model)

MIC = Microscope()
GEAR = build_gear()
REND = SilhouetteRenderer(GEAR)
R_EQ9 = euler_zyx_to_matrix(-2.2081, 2.1893, -0.6422)
T0 = np.array([1.37, -0.83, 0.0])


def brightfield(R, t, seed=0, noise=10.0):
    """Synthetic brightfield frame (float64, background 1000) of the gear at (R, t)."""
    cov = REND.render(R, t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=4)
    return dog_frame(cov, seed=seed, noise=noise)


def timeit(fn, budget: float, min_runs: int = 5):
    """(best, median) seconds of ``fn()`` over repeats filling ``budget`` seconds."""
    fn()
    ts, t_end = [], time.perf_counter() + budget
    while len(ts) < min_runs or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        if len(ts) > 2000:
            break
    return min(ts), float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=0.5, help="seconds per timed cell")
    ap.add_argument("--out", default="results/benchmarks", help="output folder for pose.md")
    args = ap.parse_args(argv)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    rows = []

    def row(name, best, med, note=""):
        rows.append((name, best * 1e3, med * 1e3, note))
        print(f"{name:<58s} {best * 1e3:9.3f} {med * 1e3:9.3f}  {note}")

    print(f"{'stage':<58s} {'best ms':>9s} {'median ms':>9s}")
    # ---------------------------------------------------------------- contour
    img = brightfield(R_EQ9, T0)
    truth = REND.render(R_EQ9, T0, MIC, shape=MIC.camera.shape, fill_holes=True)
    rr, cc = np.nonzero(truth)
    c = extract_contour(img)
    cerr = float(np.hypot(c.centroid[0] - cc.mean(), c.centroid[1] - rr.mean()))
    iou = float((c.mask & truth).sum() / (c.mask | truth).sum())
    b, m = timeit(lambda: extract_contour(img), args.budget)
    row("contour extraction, 640x480 frame", b, m,
        f"centroid error {cerr:.3f} px, mask IoU {iou:.4f} vs true silhouette")
    img16 = np.clip(img, 0, 4095).astype(np.uint16)
    b, m = timeit(lambda: extract_contour(img16), args.budget)
    row("contour extraction, 640x480 uint16 frame", b, m)
    # the phase boundary (the tracker's default) on a frame that obeys the TIE
    # (a pure phase object: I = I0 (1 + c laplacian(G * footprint)))
    cov = REND.render(R_EQ9, T0, MIC, shape=MIC.camera.shape, mode="coverage", supersample=2)
    tie = tie_frame(cov, c=3.0, blur=2.0, noise=10.0, seed=3)
    cp = extract_contour(tie, boundary="phase")
    cerr = float(np.hypot(cp.centroid[0] - cc.mean(), cp.centroid[1] - rr.mean()))
    iou = float((cp.mask & truth).sum() / (cp.mask | truth).sum())
    b, m = timeit(lambda: extract_contour(tie, boundary="phase"), args.budget)
    row("contour extraction, phase boundary, 640x480 TIE frame", b, m,
        f"centroid error {cerr:.3f} px, mask IoU {iou:.4f}, phase sign {cp.phase_sign:+d}")

    # ------------------------------------------------------------- silhouette
    b, m = timeit(lambda: REND.render(R_EQ9, T0, MIC, shape=MIC.camera.shape), args.budget)
    row("silhouette, full frame binary", b, m, f"{len(GEAR.mesh.faces)} faces")
    b, m = timeit(lambda: REND.render(R_EQ9, T0, MIC, shape=MIC.camera.shape, mode="coverage",
                                      supersample=4), args.budget)
    row("silhouette, full frame coverage (4 scanlines/row)", b, m)
    Rs = np.repeat(R_EQ9[None], 7, axis=0)
    win_f = (100, 180, 270, 270)
    win_c = (50, 90, 135, 135)
    b, m = timeit(lambda: REND._render(Rs, np.tile(T0, (7, 1)), MIC, win_c, "coverage", 1, True,
                                       0.5, copy=False), args.budget)
    row("template, coarse 2x grid 135x135, per template (batch 7)", b / 7, m / 7,
        "coverage + hole filling")
    b, m = timeit(lambda: REND._render(Rs, np.tile(T0, (7, 1)), MIC, win_f, "coverage", 1, True,
                                       1.0, copy=False), args.budget)
    row("template, full grid 270x270, per template (batch 7)", b / 7, m / 7,
        "coverage + hole filling")

    # ------------------------------------------------------------ orientation
    est = TemplateOrientationEstimator(GEAR, MIC)
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    w = np.radians(0.25) * axis
    Rg, frames, truths = R_EQ9.copy(), [], []
    for k in range(40):
        Rg = axis_angle_to_matrix(w) @ Rg
        cr = extract_contour(brightfield(Rg, T0, seed=100 + k))
        frames.append(cr)
        truths.append(Rg)
    Re, te = R_EQ9.copy(), T0.copy()
    ts, errs, ntpl = [], [], []
    for cr, Rt in zip(frames, truths):
        t0 = time.perf_counter()
        r = est.update(cr.mask, Re, te, centroid=cr.centroid)
        ts.append(time.perf_counter() - t0)
        Re, te = r.R, r.t
        errs.append(min(symmetric_geodesic_deg(r.R, Rt, GEAR.symmetries),
                        symmetric_geodesic_deg(r.R_twin, Rt, GEAR.symmetries)))
        ntpl.append(r.n_templates)
    row("orientation update, tracking (0.25 deg/frame, 40 frames)", min(ts), float(np.median(ts)),
        f"{np.mean(ntpl):.0f} templates/update; error mean {np.mean(errs):.3f}, "
        f"max {np.max(errs):.3f} deg (mod symmetry and mirror twin)")
    # the same updates three more times, for steadier figures
    for _ in range(3):
        Re, te = R_EQ9.copy(), T0.copy()
        for i, cr in enumerate(frames):
            t0 = time.perf_counter()
            r = est.update(cr.mask, Re, te, centroid=cr.centroid)
            ts.append(time.perf_counter() - t0)
            Re, te = r.R, r.t
    row("orientation update, tracking, 4 x 40 updates", min(ts), float(np.median(ts)))
    est0 = TemplateOrientationEstimator(GEAR, MIC, step_deg=2.0, directions="axes+diagonals")
    first = extract_contour(brightfield(R_EQ9, T0, seed=7))
    r0 = est0.update(first.mask, np.eye(3), np.zeros(3), centroid=first.centroid)
    e0 = min(symmetric_geodesic_deg(r0.R, R_EQ9, GEAR.symmetries),
             symmetric_geodesic_deg(r0.R_twin, R_EQ9, GEAR.symmetries))
    b, m = timeit(lambda: est0.update(first.mask, np.eye(3), np.zeros(3), centroid=first.centroid),
                  args.budget, min_runs=3)
    row("orientation, first frame from identity (2 deg, 18 moves)", b, m,
        f"{r0.n_templates} templates; error {e0:.3f} deg; ambiguous={r0.ambiguous}")

    # ----------------------------------------------------------- registration
    eight = [f"t{k:02d}_tip_a_top" for k in (0, 2, 4, 6)] + [f"t{k:02d}_tip_b_bot" for k in (1, 3, 5, 7)]
    for names, label in ((GEAR.select("tip"), "32 tip corners"),
                         (eight, "8 tip corners (4 top, 4 bottom)")):
        X = GEAR.feature_points[GEAR.feature_index(names)]
        uv = simulate_clicks(X, R_EQ9, T0, MIC, sigma_px=1.0, seed=3)
        reg = register_orthographic(X, uv, MIC)
        b, m = timeit(lambda: register_orthographic(X, uv, MIC), args.budget)
        row(f"registration, {label} clicked (sigma 1 px)", b, m,
            f"error {geodesic_deg(reg.R, R_EQ9):.3f} deg, rms {reg.rms_px:.2f} px, "
            f"ambiguous={reg.ambiguous}")

    # ----------------------------------------------------------------- Kalman
    km = pose_constant_velocity_model(0.04, 1e-3, 1e-3, 0.05, np.radians(0.5))
    x, P = np.zeros(12), np.eye(12)
    z = np.zeros(6)

    def kf_step():
        xp, Pp = predict(x, P, km.F, km.Q)
        update(xp, Pp, z, km.R, km.H)

    b, m = timeit(kf_step, args.budget)
    row("Kalman predict + update, 12-state pose model", b, m)

    # ----------------------------------------------------------------- report
    lines = [
        "# Pose stages: speed (single core)",
        "",
        f"Generated by `benchmarks/bench_pose.py` on {datetime.date.today().isoformat()} "
        f"(best and median of repeats, budget {args.budget} s per cell; load average at start "
        f"{load}: other jobs shared the 2 cores, so medians are pessimistic and best-of is the "
        "figure to compare).",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"OpenCV {cv2.__version__}; BLAS/OpenMP/OpenCV threads pinned to 1.",
        "",
        "Frame: 640 x 480 px, default microscope (0.074 um/px), synthetic brightfield gear at the "
        "paper's pose (eq. 9). Orientation defaults: dtheta 0.5 deg halved to 0.1 deg, 6 axis "
        "moves + 1 parabola move per poll, scored on the 2x coarse grid, final score and mirror "
        "test at full resolution. Target: one orientation update under 20 ms.",
        "",
        "| stage | best ms | median ms | notes |",
        "|---|---:|---:|---|",
    ]
    for name, bb, mm, note in rows:
        lines.append(f"| {name} | {bb:.3f} | {mm:.3f} | {note} |")
    lines.append("")
    write_report(args.out, "pose.md", lines)


if __name__ == "__main__":
    main()
