"""Where each feature of a rigid object is in focus during a calibration scan.

The CAD model says where feature i must be in focus relative to the others:
at ``k s_i = C - z_i`` (``z_i`` its world height at the calibration pose,
``k`` the axial scale). :func:`focus_offset` finds the common offset ``C``
from the window sharpness of every model feature, so that each feature's
single-Gaussian fit can be restricted to the scan range around its own face's
peak (a window on a transparent object also sees the faces above and below).

Why the result is more than an argmax. A window sharpness curve peaks once
per face its window holds. Where the two faces' corners share windows (the
walls are upright) and only one face shows a peak, the score is symmetric
under swapping the faces: it has two maxima a gear height apart whose scores
differ by rounding alone, and an argmax would follow the last bits of the
frames from one machine to the next. The score's own noise (from the scatter
of each window's curve about its neighbours) says which maxima the data
cannot tell apart; among those, the one where the features being fitted are
sharpest at their own predicted focus wins.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import find_peaks

__all__ = ["FocusOffset", "focus_offset", "TIE_SIGMAS"]

#: maxima whose scores differ by less than this many standard errors of the
#: difference are tied (a two-sided 3-sigma rule: a tie is called wrongly
#: about once in 370 draws of pure noise)
TIE_SIGMAS = 3.0


@dataclass
class FocusOffset:
    """The common focus offset C of a rigid object's features.

    Attributes
    ----------
    C : float
        Offset (um): feature i is in focus at ``k s = C - z_i``.
    candidates : (M,) ndarray
        The score's maxima tied with the best (C among them), um.
    scores : (M,) ndarray
        The matched-filter score at each candidate.
    fitted_scores : (M,) ndarray
        The fitted features' part of the score at each candidate (NaN where
        no ``fitted`` features were given).
    noise : float
        Standard error of one score (from each window's sample scatter).
    decided_by : str
        ``"matched filter"`` (one maximum stands out) or ``"fitted features"``
        (tied maxima, the fitted features' sharpness chose).
    """

    C: float
    candidates: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fitted_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    noise: float = float("nan")
    decided_by: str = "matched filter"

    def to_dict(self) -> dict:
        return {"C": float(self.C), "candidates": [float(c) for c in self.candidates],
                "scores": [float(v) for v in self.scores],
                "fitted_scores": [None if not np.isfinite(v) else float(v)
                                  for v in self.fitted_scores],
                "noise": float(self.noise), "decided_by": self.decided_by}


def _normalised(phi, order):
    p = phi[order]
    with np.errstate(invalid="ignore", divide="ignore"):
        lo, hi = np.nanmin(p, axis=0), np.nanmax(p, axis=0)
        return (p - lo) / np.maximum(hi - lo, 1e-300)


def _sample_noise(p) -> np.ndarray:
    """Per-feature standard deviation of the normalised samples, in scan order:
    the robust scatter of their fourth differences (which a curve smooth on
    the scale of four samples does not reach; white noise gives 70 sigma^2;
    the scan's turning point is one outlier the median ignores)."""
    with np.errstate(invalid="ignore"):
        d4 = p[:-4] - 4 * p[1:-3] + 6 * p[2:-2] - 4 * p[3:-1] + p[4:]
        mad = np.nanmedian(np.abs(d4 - np.nanmedian(d4, axis=0)), axis=0)
    return np.where(np.isfinite(mad), 1.4826 * mad / np.sqrt(70.0), 0.0)


def focus_offset(phi, zk, zw, fitted=None) -> FocusOffset:
    """The common offset C of the features' focus positions ``k s_i = C - z_i``.

    The C maximising the windows' summed, normalised sharpness at
    ``k s = C - z_i`` (a matched filter over every feature's window); where
    several maxima tie within the score's noise, the one where the
    ``fitted`` features are sharpest.

    Parameters
    ----------
    phi : (T, F) ndarray
        Window sharpness of F features over a calibration scan (NaN allowed).
    zk : (T,) ndarray
        k times the stage positions (um).
    zw : (F,) ndarray
        The features' world heights at the calibration pose (um).
    fitted : (F,) bool or int index array, optional
        The features whose own fits C serves (default: all).

    Returns
    -------
    FocusOffset
    """
    phi = np.asarray(phi, float)
    zk = np.asarray(zk, float).ravel()
    zw = np.asarray(zw, float).ravel()
    if phi.ndim != 2 or phi.shape != (len(zk), len(zw)):
        raise ValueError(f"phi shape {phi.shape} must be (T, F) = ({len(zk)}, {len(zw)})")
    F = len(zw)
    mine = np.zeros(F, bool)
    mine[np.arange(F) if fitted is None else np.asarray(fitted)] = True
    order = np.argsort(zk, kind="stable")
    zs, p = zk[order], _normalised(phi, order)
    grid = np.linspace(zs[0] + zw.max(), zs[-1] + zw.min(), 400)
    per = np.zeros((len(grid), F))
    for i in range(F):
        ok = np.isfinite(p[:, i])
        if ok.sum() >= 2:
            per[:, i] = np.interp(grid - zw[i], zs[ok], p[ok, i], left=0.0, right=0.0)
    score = per.sum(axis=1)
    # in scan order: sorted by z, an up-and-down scan's samples come in pairs
    # and the difference stencil would see the curve's slope
    noise = float(np.sqrt(np.sum(_sample_noise(_normalised(phi, np.arange(len(zk)))) ** 2)))
    # maxima that stand out of the noise (a bump on a peak's shoulder is that peak)
    band = TIE_SIGMAS * np.sqrt(2.0) * noise
    inner, _ = find_peaks(score, prominence=max(band, 1e-12))
    peaks = np.unique(np.r_[inner, int(np.argmax(score))])
    tied = peaks[score[peaks] >= score.max() - band]
    fitted_score = per[tied][:, mine].sum(axis=1)
    if len(tied) == 1:
        j, how = int(tied[0]), "matched filter"
    else:
        j, how = int(tied[np.argmax(fitted_score)]), "fitted features"
    return FocusOffset(C=float(grid[j]), candidates=grid[tied], scores=score[tied],
                       fitted_scores=fitted_score, noise=noise, decided_by=how)
