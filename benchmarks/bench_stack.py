"""Benchmark of the reference-stack estimator (:mod:`estimators.stack`), single core.

A calibration scan of the synthetic gear (:func:`estimators.synthetic.render`,
640 x 480, noise 2 DN, stage -6..6 um in 0.5 um steps, up and down: 50 frames), then
frames at random stage positions and sub-pixel shifts. Timed: building the
reference (once), and per frame the whole-frame search (:func:`locate`), the
refinement (:func:`refine`, its start at the nearest knot included) and :meth:`StackEstimator.estimate` on a sequence
(the stage sweeping, the object drifting by up to 2 px: the search starts at
the last position), with a reference of the scan's orientation only and with
spin (the frame turned by three Fourier shears at every step). Target (issue
13): 100 frames per second on one core.

Usage::

    python benchmarks/bench_stack.py [--frames 30] [--out results/benchmarks]

Prints the figures and writes ``stack.md`` in the output folder: the median
and the best (minimum) per call.
"""
from __future__ import annotations

import os

from _single_thread import write_report  # first: one thread for BLAS, OpenMP, OpenCV

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from estimators import synthetic as syn  # noqa: E402
from estimators.stack import StackEstimator, build_reference, locate, refine  # noqa: E402


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, 1e3 * (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", default="results/benchmarks")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    R, t = np.eye(3), np.zeros(3)
    up = np.arange(-6.0, 6.0 + 1e-9, 0.5)
    zs = np.concatenate([up, up[::-1]])
    scan = np.stack([syn.render(R, t, s, seed=i, noise=2.0) for i, s in enumerate(zs)])
    ref, ms_build = _timed(lambda: build_reference(scan, zs))
    est = StackEstimator(spin=False)
    est.reference = ref
    turned = StackEstimator()
    turned.reference = build_reference(scan, zs, spin=True)
    seq, seq_spin = ("estimate, a sequence (search from the last position)",
                     "estimate with spin, a sequence")
    rows = {"locate (whole-frame search)": [], "refine (Gauss-Newton)": [], seq: [], seq_spin: []}
    errs = []
    for k in range(args.frames):            # a sequence: the stage and the object drift
        s = -5 + 10 * k / max(1, args.frames - 1)
        shift = np.array([2.0 * np.sin(0.3 * k), 1.5 * np.cos(0.2 * k)])
        frame = syn.render(R, np.array([*shift * syn.MIC.um_per_px, 0.0]), s, seed=1000 + k, noise=2.0)
        off, ms = _timed(lambda: locate(ref, frame))
        rows["locate (whole-frame search)"].append(ms)
        _, ms = _timed(lambda: refine(ref, frame, off))        # from the nearest knot there
        rows["refine (Gauss-Newton)"].append(ms)
        e, ms = _timed(lambda: est.estimate(frame))
        rows[seq].append(ms)
        errs.append(e.stage_z - s)
        _, ms = _timed(lambda: turned.estimate(frame))
        rows[seq_spin].append(ms)
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
               f"Python {platform.python_version()}, numpy {np.__version__}, "
               f"scipy {scipy.__version__}; single thread; load average before the run {load:.2f}")
    bh, bw = ref.box_shape
    lines = ["# Reference-stack estimator: speed per frame (single core)", "",
             f"Measured {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC by "
             f"`benchmarks/bench_stack.py --frames {args.frames}`; median and best (minimum) per call.", "",
             f"Machine: {machine}.", "",
             f"Synthetic gear (`estimators.synthetic`), 640x480, scan of {len(zs)} frames "
             f"({ref.basis.n + 1} positions 0.5 um apart, both directions), reference box {bw}x{bh} px. "
             f"Building the reference: {ms_build:.0f} ms. Stage z error on these frames: rms "
             f"{np.sqrt(np.mean(np.square(errs))):.4f} um.", "",
             "Target (issue 13): 100 frames per second on one core (10 ms per frame).", "",
             "| step | median ms | best ms |", "|---|---:|---:|"]
    print(f"machine: {machine}")
    for k, v in rows.items():
        med, best = statistics.median(v), min(v)
        print(f"  {k:<34s} {med:9.2f} ms  (best {best:8.2f})")
        lines.append(f"| {k} | {med:.2f} | {best:.2f} |")
    med, med_spin = statistics.median(rows[seq]), statistics.median(rows[seq_spin])
    verdict = ["", f"Per frame of a sequence: {med:.1f} ms median, {1e3 / med:.1f} frames per second "
               f"({med_spin:.1f} ms, {1e3 / med_spin:.1f} frames per second with spin): "
               + ("meets" if max(med, med_spin) <= 10 else "misses") + " the target. The whole-frame "
               "search (every knot's image at every placement, FFT on bins, then full resolution "
               "around the best) runs only where the match at the last position fails; the "
               "refinement shifts the frame by FFT at every iteration (with spin, three passes of "
               "one-dimensional FFTs, one per shear), and the first frame's search is most of a "
               "frame's cost where it runs."]
    print("\n".join(verdict))
    write_report(args.out, "stack.md", lines + verdict)


if __name__ == "__main__":
    main()
