"""Render speed and Monte Carlo noise at 640x480, default optics and gear.

    python benchmarks/bench_render.py [--spp 4 16 64] [--frames 4]

Prints, per samples-per-pixel setting: seconds per frame (one process, the
Dr.Jit thread pool on all cores), the Monte Carlo noise after the PSF on the
object and on the background (independent seed pairs, per pair the std of the
difference / sqrt 2, pooled; as a fraction of the background) beside the camera's shot noise; then the
speed-up of parallel rendering over one thread: one process with Dr.Jit's
thread pool on all cores, and a dataset rendered by 1 and by 2 worker
processes.
Writes results/benchmarks/render.md.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, nargs="+", default=[4, 16, 64])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("results/benchmarks/render.md"))
    a = ap.parse_args()
    from scenes.scenario import scenario_from_dict
    from simbench.render import NOISE_PAIRS, FrameRenderer, estimate_mc_noise, render_dataset
    base = {"name": "bench-render", "seed": 1, "frames": a.frames, "fps": 10.0,
            "stage": {"kind": "ramp", "start": -3.0, "end": 3.0, "duration_s": a.frames / 10.0}}
    rows = []
    for spp in a.spp:
        sc = scenario_from_dict({**base, "render": {"spp": spp}})
        r = FrameRenderer(sc)
        r.radiance(0)                                  # compile
        t0 = time.perf_counter()
        for i in range(a.frames):
            r.radiance(i)
        dt = (time.perf_counter() - t0) / a.frames
        n = estimate_mc_noise(r, a.frames // 2)
        rows.append((spp, dt, n["mc_noise_object"], n["mc_noise_background"],
                     n["camera_shot_noise_background"]))
        print(f"spp {spp:4d}: {dt:6.2f} s/frame  MC noise object {n['mc_noise_object']:.4f} "
              f"background {n['mc_noise_background']:.4f}  camera shot {n['camera_shot_noise_background']:.4f}",
              flush=True)
    # parallel rendering: the serial baseline (one process, one thread) against the two ways to
    # use both cores (one process, Dr.Jit's thread pool on all cores; one process per core)
    import drjit as dr
    spp = a.spp[len(a.spp) // 2]
    n_par = max(8, 2 * a.frames)
    sc = scenario_from_dict({**base, "frames": n_par, "render": {"spp": spp},
                             "stage": {**base["stage"], "duration_s": n_par / 10.0}})
    steady = {}
    for threads in (1, os.cpu_count() or 1):
        r = FrameRenderer(sc, threads=threads)
        r.frame(0)                                   # kernels compiled: timed apart
        t0 = time.perf_counter()
        for i in range(1, n_par):
            r.frame(i)
        steady[threads] = (time.perf_counter() - t0) / (n_par - 1)
        print(f"1 process, {threads} thread(s): {steady[threads]:.2f} s/frame (steady state)", flush=True)
    dr.set_thread_count(os.cpu_count() or 1)
    times = {}
    for w in (1, 2):
        d = Path(tempfile.mkdtemp())
        try:
            t0 = time.perf_counter()
            render_dataset(sc, d / "ds", workers=w, progress=False, noise_check=False)
            times[w] = time.perf_counter() - t0
        finally:
            shutil.rmtree(d)
        print(f"{n_par} frames at {spp} spp with {w} worker process(es): {times[w]:.1f} s "
              "(incl. start-up)", flush=True)
    lines = [
        "# Render speed and Monte Carlo noise (640x480, default optics and gear)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        "produced by `python benchmarks/bench_render.py`.", "",
        "Stock `path` integrator with the telecentric sensor (pupil samples split between the "
        "condenser cone and the whole pupil). Noise: after the diffraction PSF, per seed pair "
        f"the std of the difference / sqrt(2), pooled over {NOISE_PAIRS} independent pairs, as a "
        "fraction of the background signal.", "",
        "| spp | s / frame | MC noise on object | MC noise on background | camera shot noise |",
        "|---:|---:|---:|---:|---:|",
    ]
    for spp_, dt, no, nb, cs in rows:
        lines.append(f"| {spp_} | {dt:.2f} | {no:.4f} | {nb:.4f} | {cs:.4f} |")
    nc = os.cpu_count() or 1
    lines += ["", f"Parallel rendering, {spp} spp, {n_par} frames: one process with one Dr.Jit thread "
              f"{steady[1]:.2f} s per frame, with {nc} threads {steady[nc]:.2f} s "
              f"(speed-up {steady[1] / steady[nc]:.2f}x on {nc} cores; steady state, kernels "
              "compiled). A whole dataset (`render_dataset`, process start-up, scene load and "
              f"kernel compilation included): 1 worker process with {nc} threads {times[1]:.1f} s, "
              f"2 worker processes with {max(1, nc // 2)} thread{'s' if nc // 2 > 1 else ''} each "
              f"{times[2]:.1f} s (speed-ups {n_par * steady[1] / times[1]:.2f}x and "
              f"{n_par * steady[1] / times[2]:.2f}x over the serial steady state): one process "
              "already fills the cores, and each extra "
              "process pays its own start-up, so worker processes pay off on longer datasets and on "
              "machines with more cores than one thread pool uses well.", ""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
