"""Which side of its focus a feature is: the window's mean grey level (ours, beyond the paper).

Eq. (7) inverts a window's sharpness, which is even about the feature's
focus: each frame has a solution either side, ``d = +-|d|``. The window's
*mean* grey level is not even: for a phase object the deviation from the
background is odd in defocus to first order (transport of intensity,
``I - I0 ~ -dz laplacian(phi)``), and on the bench's gear the mean of a
15 px tooth-corner window is asymmetric about the top face's sharpness peak:
it falls through the peak and on some windows turns back 1-3 um beyond it
(``docs/estimators.md``); where the two solutions' values are too close,
the feature abstains. So a second curve per feature,
calibrated on the same stage scan as its Gaussian, tells the two solutions
apart:

- :func:`window_mean_deviation`: the mean of each window relative to the
  frame's background, ``mean / median(frame) - 1`` (gain-invariant), by an
  integral image (one pass per frame, O(1) per window);
- :func:`calibrate_window_side`: per feature, the calibration samples of
  that statistic against the depth argument relative to the feature's
  focus, averaged where the up and down passes meet the same depth, lightly
  smoothed, with the scatter about the curve as its noise;
- :meth:`WindowSideCue.side_hint`: for each fresh feature the curve's value
  at ``+|d|`` and at ``-|d|``; the feature votes for the one nearer the
  measured mean, if the two differ by more than ``min_separation`` noise
  units; the weighted majority is the rigid body's side.

It holds where the curve is monotone across the peak and the object looks as
it did on the scan (same illumination, pose close to the calibrated one).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scenes.errors import ConfigError

__all__ = ["WindowSideCue", "window_mean_deviation", "calibrate_window_side",
           "calibrate_window_side_from_frames"]


def window_mean_deviation(frame, centers_uv, size: int = 15, background=None) -> np.ndarray:
    """Mean grey level of each window over the background, minus one: (K,), NaN off the image.

    Parameters
    ----------
    frame : (H, W) array
    centers_uv : (K, 2) array
        Window centres (u, v) = (col, row), px, rounded to the nearest pixel
        (as the sharpness windows are).
    size : int
        Window side (px), >= 2; placed as the sharpness windows are (the
        centre rounded, ``size // 2`` to its left and top).
    background : float, optional
        Background grey level (default: the frame's median, ignoring NaN;
        a frame without a positive median gives NaN for every window).
        A window holding a NaN pixel is NaN.
    """
    f = np.asarray(frame)
    if f.ndim != 2:
        raise ConfigError("frame", f.shape, "must be a 2-D grey-level image")
    if not (isinstance(size, (int, np.integer)) and size >= 2):
        raise ConfigError("size", size, "window side must be an integer >= 2 px")
    c = np.asarray(centers_uv, dtype=float).reshape(-1, 2)
    H, W = f.shape
    if background is None:
        sub = np.asarray(f[::4, ::4], dtype=float)
        fin = sub[np.isfinite(sub)]
        bg = float(np.median(fin)) if fin.size else float("nan")
        if not (np.isfinite(bg) and bg > 0):          # a blank or broken frame: no means
            return np.full(len(c), np.nan)
    else:
        bg = float(background)
        if not (np.isfinite(bg) and bg > 0):
            raise ConfigError("background", bg, "must be a finite grey level > 0")
    ok = np.all(np.isfinite(c), axis=1)
    cc = np.where(ok[:, None], c, 0.0)
    c0 = np.rint(cc[:, 0]).astype(np.int64) - size // 2
    r0 = np.rint(cc[:, 1]).astype(np.int64) - size // 2
    ok &= (c0 >= 0) & (r0 >= 0) & (c0 + size <= W) & (r0 + size <= H)
    if not ok.any():
        return np.full(len(c), np.nan)
    # the integral image of the windows' bounding box only
    ra, ca = int(r0[ok].min()), int(c0[ok].min())
    rb, cb = int(r0[ok].max()) + size, int(c0[ok].max()) + size
    S = cv2.integral(np.ascontiguousarray(f[ra:rb, ca:cb], dtype=np.float64))
    c0, r0 = np.where(ok, c0 - ca, 0), np.where(ok, r0 - ra, 0)
    tot = S[r0 + size, c0 + size] - S[r0, c0 + size] - S[r0 + size, c0] + S[r0, c0]
    return np.where(ok, tot / (size * size) / bg - 1.0, np.nan)


@dataclass
class WindowSideCue:
    """Per-feature calibrated window mean against depth relative to the feature's focus.

    Attributes
    ----------
    x : list of (n_i,) ndarray
        Sorted depth arguments relative to feature i's focus (the units of
        the depths passed to :meth:`side_hint`).
    m : list of (n_i,) ndarray
        The smoothed window mean deviation at ``x``.
    noise : (F,) ndarray
        Robust scatter (MAD) of the calibration samples about the curve.
    min_separation : float
        Noise units by which the curve's values at the two solutions must
        differ for the feature to vote.
    """

    x: list
    m: list
    noise: np.ndarray
    min_separation: float = 2.0

    def _packed(self):
        """All features' curves in one increasing table: feature i's arguments shifted
        by ``shift[i]`` past the previous feature's, so one ``np.interp`` serves all
        (built once; the per-frame query has no Python loop)."""
        pk = getattr(self, "_pack", None)
        if pk is None:
            F = len(self.x)
            lo, hi, shift = np.full(F, np.inf), np.full(F, -np.inf), np.zeros(F)
            xs, ms, edge = [], [], 0.0
            for i, (xi, mi) in enumerate(zip(self.x, self.m)):
                xi, mi = np.asarray(xi, float), np.asarray(mi, float)
                if xi.size < 2:
                    continue
                shift[i] = edge + 1.0 - xi[0]
                lo[i], hi[i] = xi[0], xi[-1]
                xs.append(xi + shift[i])
                ms.append(mi)
                edge = xi[-1] + shift[i]
            X = np.concatenate(xs) if xs else np.zeros(1)
            M = np.concatenate(ms) if ms else np.full(1, np.nan)
            pk = self._pack = (X, M, lo, hi, shift)
        return pk

    def predict(self, d: np.ndarray) -> np.ndarray:
        """The curve's value at depths ``d`` (F,), NaN outside each calibrated range."""
        d = np.asarray(d, float)
        X, M, lo, hi, shift = self._packed()
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(d) & (d >= lo) & (d <= hi)
        out = np.interp(np.where(inside, d + shift, X[0]), X, M)
        return np.where(inside, out, np.nan)

    def side_hint(self, d, measured) -> tuple[int | None, np.ndarray]:
        """The rigid body's side (+1 beyond focus, -1 nearer) from the window means.

        Parameters
        ----------
        d : (F,) array
            Fresh depths relative to each feature's focus (only ``|d|`` is
            used); NaN for none, 0 at the peak (no vote).
        measured : (F,) array
            The window means of this frame (:func:`window_mean_deviation`).

        Returns
        -------
        (hint, votes)
            ``hint`` +1, -1 or None (no feature decided, or a tie);
            ``votes`` (F,) in {-1, 0, +1}.
        """
        a = np.abs(np.asarray(d, float))
        m_obs = np.asarray(measured, float)
        if a.shape != m_obs.shape or a.shape != self.noise.shape:
            raise ConfigError("measured", m_obs.shape,
                              f"need one window mean per feature ({self.noise.shape[0]})")
        live = np.isfinite(a) & (a > 0) & np.isfinite(m_obs)
        mp = self.predict(np.where(live, a, np.nan))
        mm = self.predict(np.where(live, -a, np.nan))
        sep = np.abs(mp - mm) / np.maximum(self.noise, 1e-12)
        use = live & np.isfinite(mp) & np.isfinite(mm) & (sep >= self.min_separation)
        votes = np.zeros(a.shape, int)
        votes[use] = np.where(np.abs(m_obs[use] - mp[use]) <= np.abs(m_obs[use] - mm[use]), 1, -1)
        s = int(np.sign(votes.sum()))
        return (s if s != 0 else None), votes


def calibrate_window_side(means, depth_arg, b, min_separation: float = 2.0,
                          smooth: int = 3) -> WindowSideCue:
    """Calibrate the window-mean curves from a stage scan.

    Parameters
    ----------
    means : (K, F) array
        Window mean deviation per calibration frame and feature (NaN where
        a window was off the image).
    depth_arg : (K,) array
        The depth argument of the frames (the one the feature Gaussians were
        fitted against, e.g. ``k * stage_z``).
    b : (F,) array
        Each feature's fitted focus in the same units (NaN: not calibrated;
        its curve is left empty).
    min_separation : float
        See :class:`WindowSideCue` (> 0).
    smooth : int
        Odd running-mean length over the depth-sorted curve (1: none).

    Returns
    -------
    WindowSideCue
    """
    M = np.asarray(means, float)
    z = np.asarray(depth_arg, float).ravel()
    b = np.asarray(b, float).ravel()
    if M.ndim != 2 or M.shape != (z.size, b.size):
        raise ConfigError("means", M.shape, f"must be (frames={z.size}, features={b.size})")
    if not (np.isfinite(min_separation) and min_separation > 0):
        raise ConfigError("min_separation", min_separation, "must be a finite number > 0")
    if not (isinstance(smooth, (int, np.integer)) and smooth >= 1 and smooth % 2 == 1):
        raise ConfigError("smooth", smooth, "must be an odd integer >= 1")
    xs, ms, noise = [], [], np.full(b.size, np.nan)
    for i in range(b.size):
        ok = np.isfinite(M[:, i]) & np.isfinite(z)
        if not np.isfinite(b[i]) or ok.sum() < 4:
            xs.append(np.zeros(0))
            ms.append(np.zeros(0))
            continue
        x = z[ok] - b[i]
        key = np.round(x, 6)
        ux, inv = np.unique(key, return_inverse=True)         # both passes at one depth: averaged
        mu = np.bincount(inv, weights=M[ok, i]) / np.bincount(inv)
        if smooth > 1 and mu.size >= smooth:
            pad = smooth // 2
            ker = np.ones(smooth) / smooth
            mu_s = np.convolve(np.pad(mu, pad, mode="edge"), ker, mode="valid")
        else:
            mu_s = mu
        resid = M[ok, i] - np.interp(x, ux, mu_s)
        noise[i] = max(1.4826 * float(np.median(np.abs(resid - np.median(resid)))), 1e-9)
        xs.append(ux.astype(float))
        ms.append(mu_s)
    return WindowSideCue(x=xs, m=ms, noise=noise, min_separation=float(min_separation))


def calibrate_window_side_from_frames(frames, centers_uv, size: int, depth_arg, b, **kw):
    """:func:`calibrate_window_side` on the windows at ``centers_uv`` of every frame of a
    scan; returns (cue, the window means (K, F))."""
    means = np.stack([window_mean_deviation(f, centers_uv, size) for f in frames])
    return calibrate_window_side(means, depth_arg, b, **kw), means
