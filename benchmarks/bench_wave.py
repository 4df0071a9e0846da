"""Benchmark of the wave model (:mod:`simbench.wave`): a 100-plane stack at 640x480, both cores.

The calibration preset's first 100 frames (the flat default gear on its slide,
stage -12 .. 14 um and back), 64 condenser directions, slices of 0.2 um: the
time to voxelise the gear, to run the multislice (once per direction: the
stage moves the focal plane, not the object) and to image every plane (one
inverse FFT per plane and direction). Target (issue 16): under 5 minutes on
the 2 cores. Run it on a quiet machine.

Usage::

    python benchmarks/bench_wave.py [--frames 100] [--directions 64 256] [--out results/benchmarks]

Prints the figures and writes ``wave.md`` in the output folder.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--directions", type=int, nargs="+", default=[64],
                    help="condenser directions, one run each (default 64)")
    ap.add_argument("--out", type=Path, default=Path("results/benchmarks"))
    args = ap.parse_args(argv)
    from simbench.experiments import scenario_from_spec
    from simbench.wave.stack import WaveSettings, wave_frames
    sc = scenario_from_spec({"preset": "calibration"})
    rows, info = [], None
    for m in args.directions:
        t0 = time.perf_counter()
        _, info = wave_frames(sc, list(range(args.frames)), WaveSettings(directions=m))
        total = time.perf_counter() - t0
        sec = info["seconds"]
        rows.append(f"| {m} | {sec['voxelise']:.1f} | {sec['multislice']:.1f} | {sec['images']:.1f} | "
                    f"{total:.1f} | {(sec['multislice'] + sec['images']) / m:.2f} | "
                    f"{sec['images'] / m / args.frames * 1e3:.1f} | "
                    f"{'yes' if total < 300 else 'no'} ({total / 60:.1f} min) |")
        print(rows[-1], flush=True)
    lines = [f"# Wave model: a {args.frames}-plane stack at {sc.microscope.camera.width}x"
             f"{sc.microscope.camera.height} ({os.cpu_count()} cores)", "",
             f"{datetime.date.today().isoformat()}, {platform.processor() or platform.machine()}, "
             f"numpy {np.__version__}, scipy {scipy.__version__} (pocketfft, all cores). Written by "
             "`benchmarks/bench_wave.py`.", "",
             f"Grid {info['grid'][0]} x {info['grid'][1]} at {info['dx_um']:.4f} um, {info['slices']} slices of "
             f"{info['dz_um']:.3f} um. Seconds per stage; the multislice runs once per direction (the "
             "stage moves the focal plane, not the object), the imaging once per plane and direction.", "",
             "| directions | voxelise | multislice | image the planes | total | s per direction | "
             "ms per plane and direction | under 5 minutes |", "|---:|---:|---:|---:|---:|---:|---:|---|",
             *rows]
    print("\n".join(lines))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "wave.md").write_text("\n".join(lines) + "\n")
    print(f"\nwrote {args.out / 'wave.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
