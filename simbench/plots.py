"""Figures for the reports, like the paper's (matplotlib, Agg, PNG).

Every function takes arrays (no dataset I/O here), draws one figure and
writes it to ``path``; it returns the path.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["calibration_run_figure", "global_model_figure", "trajectory_figure",
           "sharpness_series_figure", "frame_overlay_figure", "local_calibration_figure",
           "local_tracks_figure", "template_overlay_figure", "heatmap_figure", "estimates_figure",
           "contour_offset_figure", "runs_errors_figure", "paired_errors_figure", "magnitude_figure"]

DPI = 90


def _panel_grid(n: int, width: float, height: float, min_width: float = 0.0, extra_height: float = 0.0):
    """A figure of ``n`` panels, at most four a row (each ``width`` x ``height`` inches), the
    unused ones blank: (fig, the n axes in order)."""
    n = max(n, 1)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(max(width * cols, min_width), height * rows + extra_height),
                             squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    return fig, list(axes.ravel()[:n])


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def calibration_run_figure(path, stage_z, phi, focus_code: str, frames=None, frame_idx=()):
    """Paper Fig. 1: sharpness per frame and the stage trajectory of a calibration run."""
    n = len(phi)
    k = len(frame_idx)
    fig = plt.figure(figsize=(10, 4.2 + (1.8 if k else 0)))
    gs = fig.add_gridspec(2 if k else 1, max(k, 1), height_ratios=[1, 2.2] if k else [1])
    if k:   # one grey scale for all thumbnails, so they compare
        allpix = np.concatenate([np.asarray(frames[i], float).ravel() for i in frame_idx])
        vmin, vmax = np.percentile(allpix, [0.5, 99.5])
    for j, i in enumerate(frame_idx):
        a = fig.add_subplot(gs[0, j])
        a.imshow(frames[i], cmap="gray", vmin=vmin, vmax=vmax)
        a.set_title(f"frame {i}, z {stage_z[i]:+.1f} um", fontsize=8)
        a.axis("off")
    ax = fig.add_subplot(gs[-1, :])
    ax.plot(np.arange(n), phi, ".-", color="tab:blue", label=f"sharpness ({focus_code})")
    ax.set_xlabel("frame")
    ax.set_ylabel(f"{focus_code}", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(np.arange(n), stage_z, "-", color="tab:orange", label="stage z")
    ax2.set_ylabel("stage z (um)", color="tab:orange")
    ax.set_title("Calibration run: sharpness and stage trajectory (cf. paper Fig. 1)")
    return _save(fig, path)


def global_model_figure(path, calibration, stage_z, phi):
    """Paper Fig. 2: sum-of-Gaussians fit, data sets 1/2 with one-sided fits; inverses."""
    cal = calibration
    z = np.asarray(stage_z, float)
    phi = np.asarray(phi, float)
    fig, ax = plt.subplots(2, 1, figsize=(8, 7.5))
    zg = np.linspace(z.min(), z.max(), 600)
    s1 = z <= cal.z_s
    ax[0].plot(z[s1], phi[s1], "o", ms=3.5, color="tab:blue", label="data set 1 (z <= z_s)")
    ax[0].plot(z[~s1], phi[~s1], "s", ms=3.5, color="tab:green", label="data set 2 (z > z_s)")
    ax[0].plot(zg, cal.global_fit(zg), "k-", lw=1.5,
               label=f"sum of {cal.global_fit.n} Gaussians (eq. 4)")
    g1 = zg[zg <= cal.z_s]
    g2 = zg[zg > cal.z_s]
    ax[0].plot(g1, cal.side1(g1), "--", color="tab:blue", label="fitted line 1")
    ax[0].plot(g2, cal.side2(g2), "--", color="tab:green", label="fitted line 2")
    ax[0].axvline(cal.z_s, color="gray", lw=0.8)
    ax[0].text(cal.z_s, ax[0].get_ylim()[0], f" z_s = {cal.z_s:.2f}", fontsize=8, va="bottom")
    ax[0].set_xlabel("stage z (um)")
    ax[0].set_ylabel(f"sharpness ({cal.focus_code})")
    ax[0].legend(fontsize=7)
    ax[0].set_title("Global sharpness model from calibration (cf. paper Fig. 2, top)")
    for k, col in ((1, "tab:blue"), (2, "tab:green")):
        lo, hi = cal.phi_range(k) if callable(getattr(cal, "phi_range", None)) else (phi.min(), phi.max())
        pg = np.linspace(lo, hi, 300)
        ax[1].plot(pg, cal.invert(pg, k), "-", color=col, label=f"z_{k} = f_{k}^-1(phi)")
    ax[1].set_xlabel(f"sharpness ({cal.focus_code})")
    ax[1].set_ylabel("stage z (um)")
    ax[1].legend(fontsize=8)
    ax[1].set_title("Inverse sharpness models (cf. paper Fig. 2, bottom)")
    return _save(fig, path)


def sharpness_series_figure(path, phi, focus_code: str, title: str):
    """Paper Fig. 5: the sharpness of each frame of a sequence."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(phi, ".-", color="tab:blue")
    ax.set_xlabel("frame")
    ax.set_ylabel(focus_code)
    ax.set_title(title)
    return _save(fig, path)


def trajectory_figure(path, truth, estimate, ylabel: str, title: str, valid=None, labels=("estimate", "ground truth")):
    """Paper Fig. 6: estimated against ground-truth trajectory, with the error below."""
    truth = np.asarray(truth, float)
    est = np.asarray(estimate, float)
    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    ax[0].plot(truth, "-", color="tab:orange", label=labels[1])
    ax[0].plot(est, ".-", color="tab:blue", ms=3, lw=0.8, label=labels[0])
    if valid is not None:
        bad = ~np.asarray(valid, bool)
        if bad.any():
            ax[0].plot(np.flatnonzero(bad), est[bad], "rx", ms=5, label="flagged invalid")
    ax[0].set_ylabel(ylabel)
    ax[0].legend(fontsize=8)
    ax[0].set_title(title)
    ax[1].plot(est - truth, ".-", color="tab:red", ms=3, lw=0.8)
    ax[1].axhline(0, color="gray", lw=0.6)
    ax[1].set_ylabel("error")
    ax[1].set_xlabel("frame")
    return _save(fig, path)


def frame_overlay_figure(path, frame, uv, labels=None, size: int = 15, title: str = ""):
    """Paper Fig. 3 (left): feature windows on a frame."""
    fig, ax = plt.subplots(figsize=(7.5, 5.8))
    ax.imshow(frame, cmap="gray")
    h = size / 2.0
    for k, (u, v) in enumerate(np.asarray(uv, float)):
        ax.add_patch(plt.Rectangle((u - h, v - h), size, size, fill=False, color="tab:orange", lw=0.8))
        if labels is not None:
            ax.text(u + h, v - h, labels[k], color="yellow", fontsize=5)
    ax.set_title(title)
    ax.axis("off")
    return _save(fig, path)


def local_calibration_figure(path, stage_z, phi, fits, names, max_panels: int = 8):
    """Paper Fig. 3 (right): per-feature sharpness and its single Gaussian."""
    F = min(len(names), max_panels)
    cols = 4
    rows = int(np.ceil(F / cols))
    fig, ax = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    zg = np.linspace(np.min(stage_z), np.max(stage_z), 300)
    for k in range(rows * cols):
        a = ax.flat[k]
        if k >= F:
            a.axis("off")
            continue
        a.plot(stage_z, phi[:, k], ".", ms=3)
        f = fits[k]
        if f is not None:
            a.plot(zg, f(zg), "k-", lw=1)
        a.set_title(names[k], fontsize=8)
        a.tick_params(labelsize=7)
    fig.suptitle("Local sharpness (GLVN) per feature and its single Gaussian (cf. paper Fig. 3)", fontsize=10)
    return _save(fig, path)


def local_tracks_figure(path, truth, estimate, names, max_panels: int = 6, title: str = ""):
    """Paper Fig. 7: per-feature estimated against true depth."""
    F = min(len(names), max_panels)
    fig, ax = plt.subplots(F, 1, figsize=(9, 1.7 * F + 0.6), sharex=True, squeeze=False)
    for k in range(F):
        a = ax[k, 0]
        a.plot(truth[:, k], "-", color="tab:orange", label="ground truth")
        a.plot(estimate[:, k], ".", color="tab:blue", ms=3, label="estimate")
        a.set_ylabel(names[k], fontsize=7)
        a.tick_params(labelsize=7)
    ax[0, 0].legend(fontsize=7)
    ax[0, 0].set_title(title)
    ax[-1, 0].set_xlabel("frame")
    return _save(fig, path)


def template_overlay_figure(path, frame, contour_xy, template_mask, title: str = ""):
    """Paper Fig. 8: extracted contour and the matched template on the frame."""
    fig, ax = plt.subplots(figsize=(7.5, 5.8))
    ax.imshow(frame, cmap="gray")
    if template_mask is not None:
        ax.contour(template_mask.astype(float), levels=[0.5], colors="tab:cyan", linewidths=0.9)
    if contour_xy is not None and len(contour_xy):
        c = np.asarray(contour_xy, float)
        ax.plot(c[:, 0], c[:, 1], "-", color="tab:orange", lw=0.9)
    ax.set_title(title)
    ax.axis("off")
    return _save(fig, path)


def contour_offset_figure(path, cal_stage, cal_offset, curve_stage, curve_offset, seq_stage=None,
                          seq_offset=None, seq_used_stage=None, seq_used=None, title: str = ""):
    """The contour centroid's offset from the silhouette centroid (du, dv px) against
    the stage: the calibration frames' (dots) and their running median (line);
    optionally a sequence's true offsets at its true stage (crosses) and the
    offsets the tracker took off, at the stage it read them (blue dots)."""
    cal_offset = np.asarray(cal_offset, float).reshape(-1, 2)
    curve_offset = np.asarray(curve_offset, float).reshape(-1, 2)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for j, name in enumerate(("du", "dv")):
        a = ax[j]
        a.plot(cal_stage, cal_offset[:, j], ".", color="0.55", ms=4, label="calibration frames")
        a.plot(curve_stage, curve_offset[:, j], "-", color="k", lw=1.4, label="calibrated curve")
        if seq_offset is not None:
            so = np.asarray(seq_offset, float).reshape(-1, 2)
            a.plot(seq_stage, so[:, j], "x", color="tab:orange", ms=5, label="sequence (truth)")
        if seq_used is not None:
            su = np.asarray(seq_used, float).reshape(-1, 2)
            a.plot(seq_used_stage, su[:, j], ".", color="tab:blue", ms=4,
                   label="taken off (at the stage it was read at)")
        a.axhline(0, color="gray", lw=0.6)
        a.set_xlabel("stage z (um)")
        a.set_ylabel(f"{name} (px)")
    ax[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def heatmap_figure(path, values, row_labels, col_labels, title: str, cbar: str, fmt: str = "{:.2f}"):
    """An ablation grid as a heat map with the values written in."""
    v = np.asarray(values, float)
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(col_labels), 1.0 + 0.32 * len(row_labels)))
    im = ax.imshow(v, aspect="auto", cmap="viridis_r")
    ax.set_xticks(range(len(col_labels)), [str(c) for c in col_labels])
    ax.set_yticks(range(len(row_labels)), [str(r) for r in row_labels], fontsize=7)
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            if np.isfinite(v[i, j]):
                ax.text(j, i, fmt.format(v[i, j]), ha="center", va="center", fontsize=6, color="w")
    fig.colorbar(im, ax=ax, label=cbar)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def estimates_figure(path, result, title: str = "", stage_z=None):
    """What a run estimated, frame by frame, with no ground truth (recorded frames):
    stage z, image position u and v, and the rotation's angle from the first frame's;
    frames flagged invalid marked. ``stage_z``: a stage log to draw beside (optional)."""
    n = len(result.valid)
    f = np.arange(n)
    bad = ~np.asarray(result.valid, bool)
    R = np.asarray(result.R, float)
    ok = np.isfinite(R).all(axis=(1, 2))
    ang = np.full(n, np.nan)
    if ok.any():
        R0 = R[np.flatnonzero(ok)[0]]
        c = (np.einsum("kij,ij->k", R[ok], R0) - 1.0) / 2.0
        ang[ok] = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    rows = [("stage z (um)", np.asarray(result.stage_z, float)),
            ("u (px)", np.asarray(result.uv, float)[:, 0]), ("v (px)", np.asarray(result.uv, float)[:, 1]),
            ("rotation from frame 0 (deg)", ang)]
    fig, ax = plt.subplots(len(rows), 1, figsize=(9, 7.5), sharex=True)
    for a, (label, y) in zip(ax, rows):
        a.plot(f, y, ".-", color="tab:blue", ms=3, lw=0.8, label="estimate")
        if label.startswith("stage") and stage_z is not None:
            a.plot(f, np.asarray(stage_z, float), "-", color="tab:orange", lw=1.0, label="stage log")
        if bad.any():
            a.plot(f[bad], y[bad], "rx", ms=5, label="flagged invalid")
        a.set_ylabel(label, fontsize=8)
        if label.startswith("stage"):
            a.legend(fontsize=7)
    ax[0].set_title(title or "estimates per frame")
    ax[-1].set_xlabel("frame")
    return _save(fig, path)


def runs_errors_figure(path, series: dict, floors: dict, labels: dict, title: str = ""):
    """Per-frame absolute error of every run, one panel per floored metric.

    ``series``: metric key -> {run label: (N,) error array}; ``floors``: metric
    key -> floor (drawn, with the divergence threshold twice above it);
    ``labels``: metric key -> axis label. The first run (the one whose other
    figures the report shows) is drawn bold.
    """
    keys = [k for k in series if series[k]]
    fig, axes = plt.subplots(len(keys), 1, figsize=(9, 2.4 * len(keys) + 0.6), sharex=True,
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        for j, (run, e) in enumerate(series[key].items()):
            e = np.abs(np.asarray(e, float))
            ax.plot(e, "-", lw=1.6 if j == 0 else 0.7, alpha=1.0 if j == 0 else 0.6,
                    color="black" if j == 0 else None, label=run if j < 12 else None)
        if key in floors:
            ax.axhline(floors[key], color="tab:green", lw=1, ls="--", label="floor")
            ax.axhline(2 * floors[key], color="tab:red", lw=0.8, ls=":", label="2 x floor")
        ax.set_ylabel(labels.get(key, key))
        ax.set_ylim(bottom=0)
    axes[0, 0].legend(fontsize=6, ncol=6, loc="upper left")
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("frame")
    return _save(fig, path)


def paired_errors_figure(path, panels: list, title: str = ""):
    """Per-frame errors of a baseline and a candidate, one panel per (scene, metric).

    ``panels``: dicts with ``label`` (the panel's title, e.g. its verdict), ``unit`` and
    ``base``/``cand`` ((runs, frames) arrays, NaN where not estimated): each run drawn
    thin, so that the pairing the comparison uses is what the eye sees.
    """
    fig, axes = _panel_grid(len(panels), 3.6, 2.6)
    for ax, p in zip(axes, panels):
        for k, (b, c) in enumerate(zip(np.atleast_2d(p["base"]), np.atleast_2d(p["cand"]))):
            ax.plot(b, color="tab:blue", lw=0.8, label="baseline" if k == 0 else None)
            ax.plot(c, color="tab:red", lw=0.8, ls="--", label="candidate" if k == 0 else None)
        ax.set_title(p["label"], fontsize=8)
        ax.set_xlabel("frame", fontsize=8)
        ax.set_ylabel(p["unit"], fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def magnitude_figure(path, panels: list, title: str = ""):
    """A score against a perturbation's magnitude, one panel per perturbation.

    ``panels``: dicts with ``label``, ``xlabel``, ``unit``, ``floor`` (a dashed line, or
    None) and ``lines`` (name -> (x, y) arrays; the clean scene at x = 0, NaN where a run
    gave no score).
    """
    fig, axes = _panel_grid(len(panels), 3.4, 2.6, min_width=6.0, extra_height=0.4)
    for ax, p in zip(axes, panels):
        for name, (x, y) in p["lines"].items():
            ax.plot(x, y, "o-", ms=3, lw=1, label=name)
        if p.get("floor") is not None:
            ax.axhline(p["floor"], color="k", ls="--", lw=0.8, label="floor")
        ax.set_title(p["label"], fontsize=8)
        ax.set_xlabel(p["xlabel"], fontsize=7)
        ax.set_ylabel(p["unit"], fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
