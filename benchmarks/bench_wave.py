"""Benchmark of the wave model (:mod:`simbench.wave`): a 100-plane stack at 640x480, both cores.

The calibration preset's first 100 frames (the flat default gear on its slide,
stage -12 .. 14 um and back), 64 condenser directions, slices of 0.2 um: the
time to voxelise the gear, to run the multislice (once per direction: the
stage moves the focal plane, not the object) and to image every plane (one
inverse FFT per plane and direction). Target (issue 16): under 5 minutes on
the 2 cores. Run it on a quiet machine.

Usage::

    python benchmarks/bench_wave.py [--frames 100] [--directions 64] [--out results/benchmarks]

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
    ap.add_argument("--directions", type=int, default=64)
    ap.add_argument("--out", type=Path, default=Path("results/benchmarks"))
    args = ap.parse_args(argv)
    from simbench.experiments import scenario_from_spec
    from simbench.wave.stack import WaveSettings, wave_frames
    sc = scenario_from_spec({"preset": "calibration"})
    settings = WaveSettings(directions=args.directions)
    t0 = time.perf_counter()
    imgs, info = wave_frames(sc, list(range(args.frames)), settings)
    total = time.perf_counter() - t0
    sec = info["seconds"]
    per_dir = (sec["multislice"] + sec["images"]) / args.directions
    lines = [f"# Wave model: a {args.frames}-plane stack at {sc.microscope.camera.width}x"
             f"{sc.microscope.camera.height} ({os.cpu_count()} cores)", "",
             f"{datetime.date.today().isoformat()}, {platform.processor() or platform.machine()}, "
             f"numpy {np.__version__}, scipy {scipy.__version__} (pocketfft, all cores).", "",
             f"Grid {info['grid'][0]} x {info['grid'][1]} at {info['dx_um']:.4f} um, {info['slices']} slices of "
             f"{info['dz_um']:.3f} um, {args.directions} condenser directions.", "",
             "| stage | seconds |", "|---|---:|",
             f"| voxelise the gear (once) | {sec['voxelise']:.1f} |",
             f"| multislice, all directions | {sec['multislice']:.1f} |",
             f"| image {args.frames} planes, all directions | {sec['images']:.1f} |",
             f"| total | {total:.1f} |", "",
             f"Per direction: {per_dir:.2f} s ({sec['multislice'] / args.directions:.2f} s multislice, "
             f"{sec['images'] / args.directions / args.frames * 1e3:.1f} ms per plane). "
             f"{'Meets' if total < 300 else 'Misses'} the 5-minute target "
             f"({total / 60:.1f} min)."]
    print("\n".join(lines))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "wave.md").write_text("\n".join(lines) + "\n")
    print(f"\nwrote {args.out / 'wave.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
