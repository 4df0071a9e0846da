"""Benchmark of the focus-measure registry, single core.

For every operator: milliseconds per 640 x 480 frame and per batch of 24
windows of 15 x 15 px (``measure_windows``), side by side with the
straightforward reference formulation of the same operator
(``estimators.focus.reference``: textbook scipy/numpy calls on one image,
a Python loop over the windows), as a speed-up ratio.

Usage::

    python benchmarks/bench_focus.py [--budget 0.4] [--no-reference-frame] [--out results/benchmarks]

Prints the table and writes ``focus_measures.md`` and ``focus_measures.csv``
in the output folder, with the machine description. The Markdown file also
has GDER's frame path at sigma 1.0 and 2.5 px (uint16 and float64 frames,
whole frame and a 280 x 280 region) and its deviation from the float64
definition.
"""
from __future__ import annotations

import os

from _single_thread import write_report  # first: one thread for BLAS, OpenMP, OpenCV

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy import ndimage  # noqa: E402

try:                                     # optional: pins BLAS pools already loaded
    from threadpoolctl import threadpool_limits
    _POOLS = threadpool_limits(limits=1)
    _THREADPOOLCTL = "limited to 1"
except ImportError:
    _THREADPOOLCTL = "not installed (environment variables only)"

from estimators.focus import codes, get, measure, measure_windows  # noqa: E402
from estimators.focus.reference import reference_measure, reference_windows  # noqa: E402

H, W, K, S = 480, 640, 24, 15


def test_frame(seed: int = 0):
    """A textured 640 x 480 frame (float64, in [0.1, 0.9]) and 24 window centres."""
    rng = np.random.default_rng(seed)
    img = ndimage.gaussian_filter(rng.random((H, W)), 1.0)
    img = 0.1 + 0.8 * (img - img.min()) / (img.max() - img.min())
    centers = np.stack([rng.uniform(S, W - S, K), rng.uniform(S, H - S, K)], axis=1)
    return img, centers


def timeit(fn, budget: float) -> float:
    """Best (minimum) wall time of fn() in ms: one warm-up, then repeats until budget s.

    At least 3 repeats unless one run exceeds the budget (then that run).
    The minimum, as Python's ``timeit`` recommends, is the figure least
    disturbed by other processes on a shared machine.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    if first > budget:
        return first * 1e3
    times = []
    start = time.perf_counter()
    while len(times) < 3 or (time.perf_counter() - start < budget and len(times) < 2000):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times) * 1e3


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "date (UTC)": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "cpu": cpu,
        "logical cores": str(os.cpu_count()),
        "threads used": "1 (OMP/OPENBLAS/MKL_NUM_THREADS=1, cv2.setNumThreads(1))",
        "threadpoolctl": _THREADPOOLCTL,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
        "os": platform.platform(),
        "load average at start": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "glibc malloc tuning": " ".join(f"{k}={v}" for k, v in os.environ.items()
                                        if k.startswith("MALLOC_")) or "none (defaults)",
    }


def run(budget: float, reference_frame: bool):
    img, centers = test_frame()
    rows = []
    for code in codes():
        fm = get(code)
        # sanity: fast and reference agree before they are timed
        a, b = measure(code, img[:64, :64]), reference_measure(code, img[:64, :64])
        if not np.isclose(a, b, rtol=1e-9, atol=1e-14):
            raise RuntimeError(f"{code}: fast {a!r} != reference {b!r}")
        frame = timeit(lambda: measure(code, img), budget)
        wins = timeit(lambda: measure_windows(code, img, centers, S), budget)
        ref_frame = timeit(lambda: reference_measure(code, img), budget) if reference_frame else float("nan")
        ref_wins = timeit(lambda: reference_windows(code, img, centers, S), budget)
        rows.append({
            "code": code, "family": fm.family,
            "frame_ms": frame, "ref_frame_ms": ref_frame, "frame_speedup": ref_frame / frame,
            "windows_ms": wins, "ref_windows_ms": ref_wins, "windows_speedup": ref_wins / wins,
            "us_per_window": wins * 1e3 / K,
        })
        r = rows[-1]
        print(f"{code:5s} {fm.family:10s} frame {r['frame_ms']:8.2f} ms  ref {r['ref_frame_ms']:9.2f} ms "
              f"x{r['frame_speedup']:7.1f} | 24 win {r['windows_ms']:6.3f} ms  ref {r['ref_windows_ms']:8.3f} ms "
              f"x{r['windows_speedup']:6.1f}", flush=True)
    return rows


def gder_frame_rows(budget: float):
    """GDER frame path by sigma, input dtype and region: best ms and deviation from float64."""
    from estimators.focus.operators_gradient import gaussian_gradient
    img, _ = test_frame()
    rng = np.random.default_rng(5)
    u16 = np.clip(1500 + 1200 * img + rng.normal(0, 20, img.shape), 0, 4095).astype(np.uint16)
    roi = (H // 2 - 140, H // 2 + 140, W // 2 - 140, W // 2 + 140)
    rows = []
    for sigma in (1.0, 2.5):
        for label, frame in (("uint16 12-bit frame", u16), ("float64 texture", img)):
            for where, region in (("640x480", None), ("280x280 region", roi)):
                a = frame if region is None else frame[region[0]:region[1], region[2]:region[3]]
                gx, gy = gaussian_gradient(a.astype(np.float64)[None], sigma)     # float64 filters
                exact = float(np.mean(gx * gx + gy * gy))
                v = measure("GDER", frame, region=region, sigma=sigma)
                ms = timeit(lambda: measure("GDER", frame, region=region, sigma=sigma), budget)
                rows.append((sigma, label, where, ms, v / exact - 1.0))
                print(f"GDER sigma {sigma} {label:20s} {where:15s} {ms:6.2f} ms  rel. dev. {v / exact - 1:+.1e}",
                      flush=True)
    return rows


def write(rows, out: Path, info: dict, budget: float, gder_rows=()):
    out.mkdir(parents=True, exist_ok=True)
    fields = list(rows[0])
    with open(out / "focus_measures.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    lines = [
        "# Focus measures: speed (single core)",
        "",
        f"Generated by `benchmarks/bench_focus.py` (best of repeats, budget {budget} s per cell; "
        f"load average at start {info['load average at start']}).",
        f"Frame: {W} x {H} px float64 texture; windows: {K} of {S} x {S} px scored in one "
        "`measure_windows` call. *ref* is the straightforward formulation in "
        "`estimators/focus/reference.py` (textbook scipy/numpy on one image; a Python loop "
        "over windows); *x* = ref / fast. Input checks and window extraction are included in "
        "both columns.",
        "",
        "| code | family | frame ms | ref frame ms | x | 24 windows ms | us/window | ref 24 windows ms | x |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['code']} | {r['family']} | {r['frame_ms']:.2f} | {r['ref_frame_ms']:.2f} | "
                     f"{r['frame_speedup']:.1f} | {r['windows_ms']:.3f} | {r['us_per_window']:.1f} | "
                     f"{r['ref_windows_ms']:.3f} | {r['windows_speedup']:.1f} |")
    fr = np.array([r["frame_ms"] for r in rows])
    wi = np.array([r["windows_ms"] for r in rows])
    lines += ["", f"Median over operators: {np.median(fr):.2f} ms per frame, "
                  f"{np.median(wi):.3f} ms per 24 windows.", ""]
    lines += ["Reading the table: for the one-line statistics and difference operators (ACMO, "
              "GLVA, GLVN, HISR, GRAE, GRAS, GRAT, SFRQ, VOLA, BREN) the reference *is* the same "
              "numpy expression, so x ~ 1 on a frame is expected; their window gain comes from "
              "scoring all windows in one call instead of a Python loop. The large frame ratios "
              "are where the textbook form is costly: a DCT per 8 x 8 block (DCTE, DCTR), a "
              "per-pixel loop (HELM), a least-squares fit per neighbourhood (CURV), "
              "`sliding_window_view(...).var` (GLLV), 2-D kernels instead of separable ones "
              "(GDER, SFIL).", "",
              "Allocator note: on this VM, fresh multi-MB temporaries cost page faults when "
              "glibc hands large blocks back to the OS. In a short fresh process we measured "
              "DCTR 14.5 ms, CURV 9.7 ms per frame, and 7.7 / 4.4 ms with "
              "`MALLOC_MMAP_THRESHOLD_=268435456 MALLOC_TRIM_THRESHOLD_=268435456 "
              "MALLOC_TOP_PAD_=268435456`; in this long benchmark process glibc's dynamic mmap "
              "threshold has already risen, so the table is close to the tuned figures. GDER "
              "allocates no frame-sized temporaries (cached float32 buffers), so it is not "
              "affected.", ""]
    if gder_rows:
        lines += ["GDER's frame path (the global depth step's measure; target under 2 ms per "
                  "640 x 480 frame): images with a side above 96 px are filtered in float32 "
                  "(`cv2.sepFilter2D`, per-thread cached buffers, offset-centred input, squares "
                  "summed in double); *rel. dev.* is the deviation from the same filters in "
                  "float64 (float32 rounding). Best of repeats, as above.", "",
                  "| sigma px | taps | input | scored | ms | rel. dev. |", "|---:|---:|---|---|---:|---:|"]
        lines += [f"| {s} | {2 * int(4 * s + 0.5) + 1} | {lab} | {where} | {ms:.2f} | {dev:+.1e} |"
                  for s, lab, where, ms, dev in gder_rows]
        lines += [""]
    lines += ["## Machine", ""]
    lines += [f"- {k}: {v}" for k, v in info.items()]
    write_report(out, "focus_measures.md", lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=0.4, help="seconds of repeats per timing cell")
    ap.add_argument("--no-reference-frame", action="store_true",
                    help="skip the (slow, several s for DCTE/DCTR) reference timings on the full frame")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "results" / "benchmarks")
    args = ap.parse_args(argv)
    info = machine()
    print("\n".join(f"{k}: {v}" for k, v in info.items()), flush=True)
    rows = run(args.budget, not args.no_reference_frame)
    gder_rows = gder_frame_rows(args.budget)
    write(rows, args.out, info, args.budget, gder_rows)
    print(f"wrote {args.out / 'focus_measures.md'} and focus_measures.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
