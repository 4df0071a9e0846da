"""The contour's offset from the object, as a function of the stage position.

The filled contour of a transparent object is not its silhouette: the dark
rims and bright halos of a defocused phase object sit beside the walls that
make them, and for a tilted gear they sit more on one side, by an amount
that changes with defocus (on the bench's tilted gear the contour centroid
moves by 5 px, from +1 px 10 um above focus to -4 px 5 um below). A
calibration scan of the static object in a known pose (the operator's clicks)
measures that offset at every stage position; while tracking, the offset at
the current stage position is taken off the centroid. It holds for the
calibration's orientation (the offset's direction follows the tilt), so the
tracker applies it only near that orientation.

The measured offsets scatter by 1-3 px from frame to frame (the contour
takes one rim or the next), so the curve is a running median over a stage
window: robust to those jumps, and unbiased where the offset changes
linearly inside the window, except within a window of the scan's ends,
where the window is one-sided (about slope x window / 2 there) and the
curve is then held beyond the scan.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.errors import ConfigError

__all__ = ["ContourOffsetCurve", "fit_contour_offset"]


@dataclass(frozen=True)
class ContourOffsetCurve:
    """Contour centroid minus the silhouette centroid (px), against stage z.

    Attributes
    ----------
    stage_z : (M,) ndarray
        Increasing stage positions of the table (um).
    offset_px : (M, 2) ndarray
        Smoothed offset (du, dv) at each (px).
    window_um : float
        Half width of the running median's stage window.
    n_samples : (M,) ndarray
        Calibration frames inside each position's window.
    """

    stage_z: np.ndarray
    offset_px: np.ndarray
    window_um: float
    n_samples: np.ndarray

    def __call__(self, stage_z: float) -> np.ndarray:
        """The offset (2,) at ``stage_z``, held at the end values outside the table."""
        s = float(stage_z)
        if not np.isfinite(s):
            raise ValueError(f"ContourOffsetCurve: stage_z must be finite, got {stage_z!r}")
        return np.array([np.interp(s, self.stage_z, self.offset_px[:, 0]),
                         np.interp(s, self.stage_z, self.offset_px[:, 1])])

    def to_dict(self) -> dict:
        return {"stage_z": self.stage_z.tolist(), "offset_px": self.offset_px.tolist(),
                "window_um": self.window_um, "n_samples": self.n_samples.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "ContourOffsetCurve":
        s = np.asarray(d["stage_z"], float).ravel()
        off = np.asarray(d["offset_px"], float)
        n = np.asarray(d["n_samples"], int).ravel()
        if off.shape != (len(s), 2) or n.shape != s.shape or len(s) < 2:
            raise ConfigError("contour_offset", (s.shape, off.shape, n.shape),
                              "needs stage_z (M,), offset_px (M, 2) and n_samples (M,), M >= 2")
        if not np.all(np.diff(s) > 0):
            raise ConfigError("contour_offset.stage_z", s.tolist()[:5], "must increase")
        return cls(stage_z=s, offset_px=off, window_um=float(d["window_um"]), n_samples=n)


def fit_contour_offset(stage_z, offset_px, *, window_um: float = 1.0,
                       min_samples: int = 3) -> ContourOffsetCurve:
    """Running median of measured contour offsets over a stage window.

    Parameters
    ----------
    stage_z : (N,) array
        Stage position of each calibration frame (um); up and down passes
        may repeat positions.
    offset_px : (N, 2) array
        Contour centroid minus the expected silhouette centroid of each
        frame (px); NaN rows (no contour) are skipped.
    window_um : float
        Half width of the window (um).
    min_samples : int
        Positions with fewer valid frames inside the window are left out.

    Raises
    ------
    ConfigError
        Shapes that disagree, a window that is not positive, or fewer than
        two usable positions.
    """
    s = np.asarray(stage_z, float).ravel()
    off = np.asarray(offset_px, float)
    if off.shape != (len(s), 2):
        raise ConfigError("offset_px", off.shape, f"must be (N, 2) with N = len(stage_z) = {len(s)}")
    if not (np.isfinite(window_um) and window_um > 0):
        raise ConfigError("window_um", window_um, "must be a finite distance > 0 um")
    ok = np.isfinite(s) & np.all(np.isfinite(off), axis=1)
    s, off = s[ok], off[ok]
    grid = np.unique(s)
    inside = np.abs(grid[:, None] - s[None, :]) <= window_um + 1e-9        # (M, N)
    n = inside.sum(1)
    keep = n >= max(int(min_samples), 1)
    if keep.sum() < 2:
        raise ConfigError("offset_px", f"{len(s)} finite rows of {len(ok)}",
                          f"fewer than 2 stage positions have {min_samples} valid contour offsets "
                          f"within +-{window_um:g} um")
    grid, inside, n = grid[keep], inside[keep], n[keep]
    vals = np.where(inside[:, :, None], off[None, :, :], np.nan)        # (M, N, 2)
    med = np.nanmedian(vals, axis=1)
    return ContourOffsetCurve(stage_z=grid, offset_px=med, window_um=float(window_um),
                              n_samples=n.astype(int))
