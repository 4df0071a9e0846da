"""Render speed and Monte Carlo noise at 640x480, default optics and gear.

    python benchmarks/bench_render.py [--spp 4 16 64] [--frames 4]

Prints, per samples-per-pixel setting: seconds per frame (one process, the
Dr.Jit thread pool on all cores), the Monte Carlo noise after the PSF on the
object and on the background (two seeds, std of the difference / sqrt 2, as a
fraction of the background) beside the camera's shot noise; then the
speed-up of rendering a short trajectory with 2 worker processes over 1.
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
    from simbench.render import FrameRenderer, estimate_mc_noise, render_dataset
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
    spp = a.spp[len(a.spp) // 2]
    sc = scenario_from_dict({**base, "render": {"spp": spp}})
    times = {}
    for w in (1, 2):
        d = Path(tempfile.mkdtemp())
        try:
            t0 = time.perf_counter()
            render_dataset(sc, d / "ds", workers=w, progress=False, noise_check=False)
            times[w] = time.perf_counter() - t0
        finally:
            shutil.rmtree(d)
        print(f"{a.frames} frames at {spp} spp with {w} worker(s): {times[w]:.1f} s (incl. start-up)", flush=True)
    lines = [
        "# Render speed and Monte Carlo noise (640x480, default optics and gear)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        "produced by `python benchmarks/bench_render.py`.", "",
        "Stock `path` integrator with the telecentric sensor (pupil samples split between the "
        "condenser cone and the whole pupil). Noise: after the diffraction PSF, std of the "
        "difference of two seeds / sqrt(2), as a fraction of the background signal.", "",
        "| spp | s / frame | MC noise on object | MC noise on background | camera shot noise |",
        "|---:|---:|---:|---:|---:|",
    ]
    for spp_, dt, no, nb, cs in rows:
        lines.append(f"| {spp_} | {dt:.2f} | {no:.4f} | {nb:.4f} | {cs:.4f} |")
    lines += ["", f"Parallel processes, {a.frames} frames at {spp} spp, including process start-up: "
              f"1 worker {times[1]:.1f} s, 2 workers {times[2]:.1f} s "
              f"(speed-up {times[1] / times[2]:.2f}x).", ""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
