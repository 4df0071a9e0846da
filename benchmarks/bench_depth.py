"""Benchmark of the depth estimators (paper II-C and II-D), single core.

Per frame (640 x 480):

- global depth step: the frame's focus measure (GDER, eq. 3, via the focus
  registry; sigma 1.0 px, the tracker's default, and 2.5 px, the paper
  estimator's) plus one :class:`GlobalDepthTracker` update (eqs. 5-6);
- local depth step for 24 features: projection of the CAD features with the
  pose, 15 x 15 window extraction, batched GLVN, eq. (7) for all features
  (closed form), i.e. one :meth:`LocalDepthTracker.update`; beside it the
  BFGS reference path of eq. (7).

Also the one-off calibration times. Targets: under 2 ms per frame for each
step.

Usage::

    python benchmarks/bench_depth.py [--repeats 200] [--out results/benchmarks]

Prints the figures and writes ``depth.md`` in the output folder: the median
and the best (minimum) of the repeated calls; the best is the figure least
disturbed by other processes on a shared machine.
"""
from __future__ import annotations

import os

from _single_thread import write_report  # first: one thread for BLAS, OpenMP, OpenCV

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy import ndimage  # noqa: E402


from scenes.camera import Microscope  # noqa: E402
from scenes.gear import build_gear  # noqa: E402
from scenes.geometry import euler_zyx_to_matrix  # noqa: E402
from estimators.focus import measure, measure_windows  # noqa: E402
from estimators.depth import (GlobalDepthTracker, LocalDepthCalibration,  # noqa: E402
                              LocalDepthTracker, calibrate_global, calibrate_local,
                              gaussian_sum, local_sharpness, solve_local_depth)

H, W, K, S = 480, 640, 24, 15


def _time(fn, repeats: int):
    """(median, best) wall time of ``fn()`` in ms (after two warm-up calls)."""
    fn()
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts), 1e3 * min(ts)


def _frames(n: int, seed: int = 0):
    """n textured 12-bit frames (uint16, 640 x 480)."""
    rng = np.random.default_rng(seed)
    base = ndimage.gaussian_filter(rng.random((H, W)), 1.5)
    base = (base - base.min()) / np.ptp(base)
    out = []
    for k in range(n):
        f = 1500 + 1200 * base + rng.normal(0, 20, (H, W))
        out.append(np.clip(f, 0, 4095).astype(np.uint16))
    return out


def _global_case(repeats: int):
    a, b, c = np.array([1000.0, 450.0]), np.array([0.0, -4.0]), np.array([3.0, 2.5])
    rng = np.random.default_rng(1)
    zc = np.concatenate([np.linspace(-10, 8, 150), np.linspace(8, -10, 150)])
    phic = gaussian_sum(zc, a, b, c) * (1 + 0.01 * rng.normal(size=zc.size))
    t_cal = _time(lambda: calibrate_global(zc, phic), max(3, repeats // 40))
    cal = calibrate_global(zc, phic)
    tr = GlobalDepthTracker(cal, z0=-6.0)
    frames = _frames(8)
    phis = gaussian_sum(np.linspace(-6, 6, 64), a, b, c)
    state = {"k": 0}

    def focus_only(sigma=1.0):
        state["k"] += 1
        return measure("GDER", frames[state["k"] % 8], sigma=sigma)

    def update_only():
        state["k"] += 1
        return tr.update(phis[state["k"] % 64])

    def step(sigma=1.0):
        state["k"] += 1
        phi = measure("GDER", frames[state["k"] % 8], sigma=sigma)
        return tr.update(phis[state["k"] % 64] + 1e-9 * phi)

    frames_f = [f.astype(np.float64) for f in frames]
    # the gear (18 um tip diameter = 243 px) with a margin: a 280 x 280 box
    roi = (H // 2 - 140, H // 2 + 140, W // 2 - 140, W // 2 + 140)

    def step_roi(sigma=1.0):
        state["k"] += 1
        phi = measure("GDER", frames[state["k"] % 8], region=roi, sigma=sigma)
        return tr.update(phis[state["k"] % 64] + 1e-9 * phi)

    def focus_float(sigma=1.0):
        state["k"] += 1
        return measure("GDER", frames_f[state["k"] % 8], sigma=sigma)

    out = {"calibrate_global (300 samples, N<=4, sides N<=3)": t_cal}
    for s in (1.0, 2.5):
        out.update({
            f"GDER sigma {s} on a 640x480 uint16 frame": _time(lambda: focus_only(s), repeats),
            f"GDER sigma {s} on a 640x480 float64 frame": _time(lambda: focus_float(s), repeats),
        })
    out["GlobalDepthTracker.update"] = _time(update_only, repeats * 10)
    for s in (1.0, 2.5):
        out.update({
            f"global step (GDER sigma {s} uint16 + update)": _time(lambda: step(s), repeats),
            f"global step, GDER sigma {s} on the gear's 280x280 box + update":
                _time(lambda: step_roi(s), repeats),
        })
    return out


def _local_case(repeats: int):
    model = build_gear()
    names = model.select("tip") + model.select("root")
    names = [n for n in names if n.endswith("_top")][:K]
    P = model.feature_points[model.feature_index(names)]
    mic = Microscope()
    R = euler_zyx_to_matrix(10.0, 6.0, -4.0)
    t = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(2)
    F = len(names)
    cal = LocalDepthCalibration(
        feature_names=names, a=rng.uniform(2, 4, F), b=rng.uniform(-0.5, 0.5, F),
        c=rng.uniform(1.5, 2.5, F), offset=np.zeros(F), rmse=np.full(F, 0.02),
        r2=np.ones(F), n_points=np.full(F, 60), success=np.ones(F, bool),
        depth_range=np.tile([-5.0, 5.0], (F, 1)))
    frames = _frames(8, seed=3)
    tr = LocalDepthTracker(cal, model, mic, z0=0.5)
    state = {"k": 0}
    from scenes.camera import project
    uv = project(P, R, t, mic)

    def windows_glvn():
        state["k"] += 1
        return local_sharpness(frames[state["k"] % 8], uv, S, "GLVN")

    def windows_registry():
        state["k"] += 1
        return measure_windows("GLVN", frames[state["k"] % 8], uv, S)

    phi = cal.model(np.linspace(-1, 1, F))
    z_prev = np.linspace(-1, 1, F) + 0.05

    def solve_closed():
        return solve_local_depth(phi, cal, z_prev)

    def solve_bfgs():
        return solve_local_depth(phi, cal, z_prev, method="bfgs")

    def step():
        state["k"] += 1
        return tr.update(frames[state["k"] % 8], R, t)

    zc = np.linspace(-4, 4, 60)
    phic = cal.model(zc[:, None]) * (1 + 0.01 * rng.normal(size=(60, F)))
    t_cal = _time(lambda: calibrate_local(phic, zc), max(3, repeats // 40))
    return {
        f"calibrate_local ({F} features x 60 frames)": t_cal,
        f"{F} windows 15x15 + GLVN (local_sharpness)": _time(windows_glvn, repeats),
        f"{F} windows 15x15 + GLVN (registry measure_windows)": _time(windows_registry, repeats),
        f"eq. (7) closed form, {F} features": _time(solve_closed, repeats * 5),
        f"eq. (7) BFGS reference, {F} features": _time(solve_bfgs, max(10, repeats // 10)),
        f"local step ({F} features: project + windows + GLVN + solve)": _time(step, repeats),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--out", default="results/benchmarks")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    g = _global_case(args.repeats)
    loc = _local_case(args.repeats)
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
               f"Python {platform.python_version()}, numpy {np.__version__}, "
               f"scipy {scipy.__version__}, OpenCV {cv2.__version__}; single thread; "
               f"load average before the run {load:.2f}")
    lines = ["# Depth estimators: speed per frame (single core)", "",
             f"Measured {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC by "
             f"`benchmarks/bench_depth.py --repeats {args.repeats}`; median and best (minimum) of "
             "repeated calls (the best is the figure least disturbed by other processes on a "
             "shared machine).", "",
             f"Machine: {machine}.", "",
             "Targets: global step and local step each under 2 ms per 640x480 frame.", "",
             "| step | median ms | best ms |", "|---|---:|---:|"]
    print(f"machine: {machine}")
    for title, res in (("global depth (II-C)", g), ("local depth (II-D)", loc)):
        print(f"\n{title}")
        lines.append(f"| **{title}** | | |")
        for k, (med, best) in res.items():
            print(f"  {k:<66s} {med:9.3f} ms  (best {best:8.3f})")
            lines.append(f"| {k} | {med:.3f} | {best:.3f} |")

    def verdict_of(med, best):
        if med < 2:
            return "meets the 2 ms target"
        return "best meets the 2 ms target, median misses it" if best < 2 else "misses the 2 ms target"

    gsteps = [(s, g[f"global step (GDER sigma {s} uint16 + update)"]) for s in (1.0, 2.5)]
    ls = [v for k, v in loc.items() if k.startswith("local step")][0]
    verdict = [""] + [
        f"Global step, GDER sigma {s}: {med:.2f} ms median, {best:.2f} ms best per frame "
        f"({verdict_of(med, best)})." for s, (med, best) in gsteps] + [
        f"Local step: {ls[0]:.3f} ms median, {ls[1]:.3f} ms best per frame ({verdict_of(*ls)}).", "",
        "The global step is dominated by the focus measure on the whole frame "
        "(the registry's GDER, see `bench_focus.py`): on frames it filters in float32 with "
        "`cv2.sepFilter2D` into per-thread cached buffers (see "
        "`estimators.focus.operators_gradient.gder`), so its cost grows with the kernel "
        "length (9 taps at sigma 1.0, 21 at 2.5). The tracker update itself costs "
        "microseconds; restricting the measure to the object's bounding box "
        "(``global_sharpness(..., region=...)``) cuts it about in proportion to the area "
        "(the 280x280 lines). The local step is dominated by the "
        "window cut and the batched GLVN; the closed-form eq. (7) is tens of "
        "microseconds for all features, the BFGS reference path orders of magnitude "
        "more."]
    print("\n".join(verdict))
    lines += verdict
    write_report(args.out, "depth.md", lines)


if __name__ == "__main__":
    main()
