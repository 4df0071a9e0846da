"""Render the README's picture: the default gear at 640x480 through focus.

    python tools/focus_series_figure.py [--spp 64] [--out results/figures/focus_series.png]

Renders the 'focus-series' preset's frames (no camera noise, to show the
optics), one row of the raw camera frames and one row with the ground-truth
feature points overlaid.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=48)
    ap.add_argument("--out", type=Path, default=Path("results/figures/focus_series.png"))
    a = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scenes.scenario import load_scenario
    from simbench.render import FrameRenderer, frame_truth
    sc = load_scenario("focus-series").with_overrides(spp=a.spp)
    r = FrameRenderer(sc)
    p = r.poses
    n = sc.frames
    fig, ax = plt.subplots(2, n, figsize=(3.2 * n, 5.2))
    for i in range(n):
        adu, _ = r.frame(i)
        truth = frame_truth(sc, p, i)
        img = adu.astype(float) / (sc.microscope.camera.background_electrons / sc.microscope.camera.gain_e_per_adu)
        for row in (0, 1):
            axx = ax[row, i]
            axx.imshow(img, cmap="gray", vmin=0.3, vmax=1.7)
            axx.set_xticks([]); axx.set_yticks([])
        top = np.array(["_top" in nm for nm in sc.model.feature_names])
        uv = truth.feature_uv
        ax[1, i].plot(uv[top, 0], uv[top, 1], "+", color="tab:orange", ms=5, label="top corners")
        ax[1, i].plot(uv[~top, 0], uv[~top, 1], "x", color="tab:cyan", ms=4, label="bottom corners")
        zc = p.t[i, 2] - p.focal_z[i]
        ax[0, i].set_title(f"focal plane {-zc:+.1f} um\nfrom gear centre", fontsize=9)
    ax[1, 0].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"Transparent IP-L micro-gear (n 1.52) in water, 640x480, {sc.microscope.um_per_px:.3f} um/px, "
                 f"NA {sc.microscope.optics.na_objective} / condenser {sc.microscope.optics.na_condenser}, "
                 f"{a.spp} spp ({sc.render.integrator})", fontsize=10)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=72)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
