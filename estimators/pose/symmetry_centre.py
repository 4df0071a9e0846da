"""The centre of an N-fold symmetric object's image: the point about which it maps onto itself.

A gear with N teeth is unchanged by a turn of 360/N deg about its axis, and
so, near enough, is its image: the rims and halos of a defocused phase
object turn with the teeth. The centre c minimising

    sum_x (I(x) - I(R (x - c) + c))^2        (R: the turn by 360/N)

over an annulus that holds the teeth is found by Gauss-Newton (the residual
is linear in c through ``(1 - R) c``), on 3x3 block means of the frame with
a light blur. Unlike a thresholded contour's centroid it does not jump when
the contour takes the next rim: on the tilted gear's calibration scan its
offset from the model origin moves smoothly with defocus (+3 px 12 um
above focus to -5 px 14 um below, the up and down passes within 0.1-0.2
px of each other), where the contour centroid scatters by 1-3 px; the
tracker calibrates that offset against the stage as it does the contour's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .blocks import block_mean

__all__ = ["SymmetryCentre", "symmetry_centre"]


@dataclass(frozen=True)
class SymmetryCentre:
    """Result of :func:`symmetry_centre`.

    Attributes
    ----------
    uv : (2,) ndarray
        The centre (u, v) in frame pixels (NaN when not valid).
    valid : bool
    reason : str
        Why not valid ("" if valid).
    iterations : int
        Gauss-Newton steps taken.
    residual : float
        Final rms of the residual over the annulus, relative to the rms of
        the image there (0: perfectly symmetric).
    """

    uv: np.ndarray
    valid: bool
    reason: str = ""
    iterations: int = 0
    residual: float = math.nan


def symmetry_centre(frame, start, order: int, r_in: float, r_out: float, *,
                    background: float | None = None, step: int = 3, blur_px: float = 1.0,
                    max_iter: int = 10, tol_px: float = 0.02, max_move_px: float | None = None
                    ) -> SymmetryCentre:
    """The centre of N-fold rotational symmetry of the object's image near ``start``.

    Parameters
    ----------
    frame : (H, W) array
    start : (u, v)
        First guess (px), e.g. the contour centroid.
    order : int
        N >= 2 (the turn is 360/N deg).
    r_in, r_out : float
        The annulus (px from the centre) whose pixels are compared: it should
        hold the teeth and their rims.
    background : float, optional
        Subtracted first (default: the median of a 4x subsample).
    step : int
        Work on step x step block means (3: on the tilted gear's frames the
        calibrated centres predict a sequence's to 0.062 px at 3.7 ms per
        frame, 0.059 px at 6.7 ms with 2, 0.067 px at 2.7 ms with 4).
    blur_px : float
        Gaussian blur on the block-mean grid (its px), against pixel noise.
    max_iter, tol_px
        Gauss-Newton limits: stop when a step is below ``tol_px`` (frame px).
    max_move_px : float, optional
        Not valid if the centre ends farther than this from ``start``
        (default ``r_in / 2``).

    Returns
    -------
    SymmetryCentre
    """
    order = int(order)
    if order < 2:
        return SymmetryCentre(np.full(2, np.nan), False, "no rotational symmetry (order < 2)")
    if not (np.isfinite(r_in) and np.isfinite(r_out) and 0 <= r_in < r_out):
        return SymmetryCentre(np.full(2, np.nan), False, f"bad annulus ({r_in}, {r_out})")
    f = np.asarray(frame)
    H, W = f.shape
    u0, v0 = float(start[0]), float(start[1])
    if not (np.isfinite(u0) and np.isfinite(v0)):
        return SymmetryCentre(np.full(2, np.nan), False, "start not finite")
    step = max(int(step), 1)
    if max_move_px is None:
        max_move_px = 0.5 * r_in if r_in > 0 else 0.25 * r_out
    R_ = int(math.ceil(r_out + max_move_px)) + 2 * step + 2
    r0, c0 = int(round(v0)) - R_, int(round(u0)) - R_
    if r0 < 0 or c0 < 0 or r0 + 2 * R_ + 1 > H or c0 + 2 * R_ + 1 > W:
        return SymmetryCentre(np.full(2, np.nan), False, "the annulus reaches beyond the frame")
    if background is None:
        background = float(np.median(f[::4, ::4]))
    crop = f[r0:r0 + 2 * R_ + 1, c0:c0 + 2 * R_ + 1].astype(np.float32) - np.float32(background)
    img = block_mean(crop, step)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(blur_px))
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    h, w = img.shape
    off = 0.5 * (step - 1)                  # a block's centre in crop px
    to_grid = lambda u, v: ((u - c0 - off) / step, (v - r0 - off) / step)   # noqa: E731
    cx, cy = to_grid(u0, v0)
    cx0, cy0 = cx, cy
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    a = 2 * math.pi / order
    ca, sa = math.cos(a), math.sin(a)
    A = np.array([[1 - ca, sa], [-sa, 1 - ca]])      # d x' / d c = (1 - R)
    lo2, hi2 = (r_in / step) ** 2, (r_out / step) ** 2
    it, rel, converged = 0, math.nan, False
    for it in range(1, max_iter + 1):
        dx, dy = xx - cx, yy - cy
        r2 = dx * dx + dy * dy
        m = (r2 >= lo2) & (r2 <= hi2)
        mx = (ca * dx - sa * dy + cx).astype(np.float32)
        my = (sa * dx + ca * dy + cy).astype(np.float32)
        Ir = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Gx = cv2.remap(gx, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Gy = cv2.remap(gy, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        res = (img - Ir)[m].astype(np.float64)
        # d res / d c = -grad I(x') (1 - R)
        J = -np.stack([Gx[m], Gy[m]], 1).astype(np.float64) @ A
        JtJ = J.T @ J
        if not np.all(np.isfinite(JtJ)) or np.linalg.cond(JtJ) > 1e12:
            return SymmetryCentre(np.full(2, np.nan), False, "no gradient in the annulus (blank?)", it)
        delta = -np.linalg.solve(JtJ, J.T @ res)
        cx, cy = cx + delta[0], cy + delta[1]
        scale = float(np.sqrt(np.mean(img[m].astype(np.float64) ** 2)))
        rel = float(np.sqrt(np.mean(res ** 2)) / max(scale, 1e-12))
        if math.hypot(*delta) * step < tol_px:
            converged = True            # (rel is the residual before this last, tiny step)
            break
    u = c0 + off + cx * step
    v = r0 + off + cy * step
    moved = math.hypot(cx - cx0, cy - cy0) * step
    if not converged:
        return SymmetryCentre(np.full(2, np.nan), False,
                              f"no convergence in {max_iter} steps", it, rel)
    if not (np.isfinite(u) and np.isfinite(v)) or moved > max_move_px:
        return SymmetryCentre(np.full(2, np.nan), False,
                              f"the centre moved {moved:.1f} px from the start (more than "
                              f"{max_move_px:.1f})", it, rel)
    return SymmetryCentre(np.array([u, v]), True, "", it, rel)
