"""In-plane angle (spin) of an N-fold symmetric object from the N-th angular harmonic of its image.

A gear with N teeth seen along its axis is N-periodic in the polar angle
about its centre: the N-th angular Fourier coefficient of its image,

    c = sum_p w_p exp(-i N theta_p) / sum_p |w_p|

over the pixels p of an annulus holding the teeth (w the intensity less the
background, theta the polar angle about the centre), turns by N times any
rotation of the object about its axis. Comparing it with the same
coefficient of the CAD silhouette at the predicted pose gives the image's
rotation about the optical axis relative to the prediction (the spin, for a
gear whose axis is near the optical axis) without a template search.

Why it works where the silhouette templates do not: a defocused phase
object's contour is not its silhouette (the filled phase mask is eroded by
5-19 px on the `rotate-translate` frames, IoU 0.5-0.8 at the true pose) but
an erosion, a blur or a contrast that changes with defocus changes the
coefficient's magnitude, not its phase. The contrast of the teeth flips
sign through focus (bright teeth on one side, dark on the other), which
turns c by pi; the phase is therefore compared squared (angle of
``(c / c_template)**2``), so the spin is measured modulo 180/N deg (22.5 deg
for 8 teeth) and must be tracked from a prediction closer than 90/N deg.
On the `rotate-translate` frames (8 teeth, tilts up to 9 deg, 5-12 um from
focus) the error is 1.3 deg rms (the mask instead of the intensity: 1.6).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from scenes.camera import Microscope, project
from .blocks import block_mean

__all__ = ["SpinMeasurement", "symmetry_order", "image_rotation_sign", "angular_harmonic",
           "annulus_of", "measure_spin"]


@dataclass(frozen=True)
class SpinMeasurement:
    """Rotation of the object's image about the optical axis relative to a template.

    Attributes
    ----------
    delta_deg : float
        Rotation about the world's optical (z) axis that takes the template's
        pose to the image's (R_image = Rz(delta) R_template), in [-90/N,
        90/N) deg; NaN when not valid. For an object whose axis is near the
        optical axis this is its spin about its own axis; a rotation about
        the optical axis turns a parallel projection rigidly, whatever the
        tilt.
    sigma_deg : float
        Its standard deviation, ``sigma_scale_deg / amplitude`` (at least
        ``min_sigma_deg``).
    amplitude : float
        |c| of the image (0 to 1; the teeth's share of the annulus' contrast).
    template_amplitude : float
        |c| of the template silhouette.
    order : int
        N, the harmonic used.
    valid : bool
    reason : str
        Why not valid ("" if valid).
    """

    delta_deg: float
    sigma_deg: float
    amplitude: float
    template_amplitude: float
    order: int
    valid: bool
    reason: str = ""


def symmetry_order(symmetries) -> int:
    """N of an N-fold rotational symmetry about the model's z axis (1 if none).

    ``symmetries``: (S, 4, 4) or (S, 3, 3) model symmetries; the rotations
    that keep the z axis (R[2, 2] = 1) are counted, the identity included.
    """
    if symmetries is None:
        return 1
    S = np.asarray(symmetries, float)
    if S.size == 0:
        return 1
    S = S[:, :3, :3]
    return max(int(np.sum(S[:, 2, 2] > 1.0 - 1e-6)), 1)


def image_rotation_sign(microscope: Microscope) -> int:
    """+1 if a positive rotation about the world's z (optical) axis turns the
    image so that ``atan2(v, u)`` grows, else -1 (the pixel axes' handedness)."""
    d = math.radians(1.0)
    P = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [math.cos(d), math.sin(d), 0.0]])
    uv = project(P, np.eye(3), np.zeros(3), microscope)
    a, b = uv[1] - uv[0], uv[2] - uv[0]
    cross = a[0] * b[1] - a[1] * b[0]
    return 1 if cross >= 0 else -1


def angular_harmonic(weights: np.ndarray, center, order: int, r_min: float, r_max: float,
                     step: int = 1) -> complex:
    """``sum w exp(-i order theta) / sum |w|`` over the annulus r_min <= r <= r_max
    (px) about ``center`` = (u, v) in the array's own pixel coordinates; 0 if the
    annulus holds no weight. ``step``: on step x step block means (a harmonic
    of order N over an annulus of radius r needs far fewer samples than its
    pixels; plain subsampling would alias a rim 2-3 px wide: 0.4 deg of bias
    on the unit tests' TIE frames, block means 0.1 deg)."""
    step = max(int(step), 1)
    w = block_mean(weights, step, np.float64)
    h, wd = w.shape
    cu, cv = float(center[0]), float(center[1])
    off = 0.5 * (step - 1)                   # a block's centre in the full array's pixels
    du = np.arange(wd, dtype=np.float64) * step + off - cu
    dv = np.arange(h, dtype=np.float64) * step + off - cv
    r2 = du[None, :] ** 2 + dv[:, None] ** 2
    sel = (r2 >= r_min * r_min) & (r2 <= r_max * r_max) & (r2 > 0) & (w != 0)
    if not sel.any():
        return 0j
    rows, cols = np.nonzero(sel)
    e = (du[cols] - 1j * dv[rows]) / np.sqrt(r2[rows, cols])      # exp(-i theta)
    zn = e ** int(order)
    ws = w[rows, cols]
    return complex(np.dot(ws, zn) / max(float(np.sum(np.abs(ws))), 1e-300))


def annulus_of(silhouette: np.ndarray, step: int = 1) -> tuple:
    """(centroid (u, v), r_in, r_out) of a filled silhouette's outer outline (px):
    the nearest and farthest outline pixel from its centroid (on every
    ``step``-th row and column, in the full array's pixel units)."""
    step = max(int(step), 1)
    m = (np.asarray(silhouette)[::step, ::step] > 0.5).astype(np.uint8)
    v, u = np.nonzero(m)
    if len(u) == 0:
        raise ValueError("annulus_of: empty silhouette")
    cu, cv = float(u.mean()), float(v.mean())
    cs = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0]
    c = max(cs, key=len).reshape(-1, 2).astype(np.float64)
    r = np.hypot(c[:, 0] - cu, c[:, 1] - cv) * step
    return (cu * step, cv * step), float(r.min()), float(r.max())


def measure_spin(frame, template, center, microscope: Microscope, order: int,
                 *, background: float | None = None, sigma_scale_deg: float = 0.15,
                 min_sigma_deg: float = 0.3, min_amplitude: float = 0.02,
                 step: int = 2) -> SpinMeasurement:
    """Spin of the object in ``frame`` relative to a template silhouette.

    Parameters
    ----------
    frame : (H, W) array
        The brightfield frame.
    template : (h, w) array
        Filled CAD silhouette at the predicted orientation (coverage, on any
        window: only its own centroid is used, so its position need not be
        the object's).
    center : (u, v)
        The object's centre in the frame (px; the contour centroid).
    microscope : Microscope
        For the sense of rotation of the pixel axes.
    order : int
        N (>= 2), the object's rotational symmetry about its axis.
    background : float, optional
        The frame's background level (default: median of a 4x subsample).
    sigma_scale_deg, min_sigma_deg, min_amplitude
        The noise model and the validity gate (see :class:`SpinMeasurement`).
    step : int
        Sample every step-th row and column (2: a quarter of the pixels).

    The annulus runs from the template outline's nearest radius less their
    difference to its farthest plus it (for a gear: from the root radius
    less the tooth height to the tip radius plus it), where the teeth and
    their rims are.
    """
    order = int(order)
    if order < 2:
        return SpinMeasurement(math.nan, math.inf, 0.0, 0.0, order, False,
                               "no rotational symmetry about the model axis")
    f = np.asarray(frame)
    H, W = f.shape
    try:
        (tu, tv), r_in, r_out = annulus_of(template, step)
    except ValueError as exc:
        return SpinMeasurement(math.nan, math.inf, 0.0, 0.0, order, False, str(exc))
    m = max(r_out - r_in, 3.0)
    lo, hi = max(r_in - m, 0.0), r_out + m
    c_t = angular_harmonic(template, (tu, tv), order, lo, hi, step)
    if abs(c_t) < 1e-6:
        return SpinMeasurement(math.nan, math.inf, 0.0, abs(c_t), order, False,
                               "the template has no N-th harmonic (no teeth in the annulus)")
    cu, cv = float(center[0]), float(center[1])
    if not (np.isfinite(cu) and np.isfinite(cv)):
        return SpinMeasurement(math.nan, math.inf, 0.0, abs(c_t), order, False, "centre not finite")
    R_ = int(math.ceil(hi)) + 1
    r0, r1 = max(int(cv) - R_, 0), min(int(cv) + R_ + 1, H)
    c0, c1 = max(int(cu) - R_, 0), min(int(cu) + R_ + 1, W)
    if r1 - r0 < 3 * step or c1 - c0 < 3 * step:
        return SpinMeasurement(math.nan, math.inf, 0.0, abs(c_t), order, False,
                               "the annulus lies outside the frame")
    if background is None:
        background = float(np.median(f[::4, ::4]))
    crop = f[r0:r1, c0:c1].astype(np.float64) - float(background)
    c_o = angular_harmonic(crop, (cu - c0, cv - r0), order, lo, hi, step)
    amp = abs(c_o)
    if not (amp >= min_amplitude):
        return SpinMeasurement(math.nan, math.inf, amp, abs(c_t), order, False,
                               f"tooth harmonic {amp:.3f} below {min_amplitude:g}")
    # an image turned by alpha (atan2(v, u) grows) has c_o = c_t exp(-i N alpha);
    # squared: the teeth's contrast flips sign through focus (c turns by pi)
    dphi = float(np.angle((c_o / c_t) ** 2))
    delta = -image_rotation_sign(microscope) * math.degrees(dphi) / (2 * order)
    sigma = max(sigma_scale_deg / amp, min_sigma_deg)
    return SpinMeasurement(delta, sigma, amp, abs(c_t), order, True)
