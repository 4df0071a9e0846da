"""Phase from one defocused brightfield frame: the transport-of-intensity equation.

A transparent object is a phase object: in focus it is nearly invisible, out
of focus its edges show the dark and bright Becke lines. For small defocus
``dz`` the transport-of-intensity equation (TIE; Teague, JOSA 73, 1983;
Paganin and Nugent, PRL 80, 1998) links the intensity change to the phase
``phi`` of the light leaving the object, for a uniform illumination ``I0``:

    I(dz) - I0 = -(dz / k) I0 laplacian(phi),        k = 2 pi n / lambda.

So the deviation from the background is a Laplacian, and solving the
Poisson equation recovers the phase up to the factor ``-dz I0 / k``:

    psi = laplacian^-1 (I - I0) = -(dz I0 / k) phi.

For a slab of uniform index the phase is proportional to its thickness, so
``psi`` is a *filled* picture of the object: a plateau over its silhouette,
zero on the background, whatever the Becke lines' balance. Its sign is the
sign of ``-dz`` (for an object denser than the medium, ``phi > 0``): the
sign tells on which side of focus the object is, which the sharpness alone
cannot.

The inverse Laplacian is computed in Fourier space with a Tikhonov term,
``-1 / (4 pi^2 (|f|^2 + f0^2))`` with ``f0 = 1 / reg_px``: structures larger
than about ``reg_px`` pixels are attenuated (the low frequencies the
frame's background level and illumination gradients spoil). Frames are
zero-padded (the deviation of the background is about zero), to a fast FFT
length, so the wrap-around of the FFT does not fold one border onto the other.

Under partially coherent illumination the frame is also blurred by the
condenser cone (radius ``|dz| tan(theta_c)``); the blur commutes with the
Laplacian, so ``psi`` is the blurred phase, and its half level still falls on
straight edges. Beyond the TIE's small-defocus range (thick, waveguiding
walls, large defocus) the map is no longer a clean plateau; it stays filled
in practice (see ``docs/estimators.md``).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import fft as sfft

__all__ = ["tie_phase", "ObjectPhase", "object_phase", "phase_side"]


def tie_phase(deviation, reg_px: float = 400.0, pad_px: int = 32) -> np.ndarray:
    """The TIE phase map ``laplacian^-1 (I - I0)`` of one frame (Tikhonov-regularised).

    Parameters
    ----------
    deviation : (M, N) array
        The frame minus its background, ``I - I0`` (grey levels).
    reg_px : float
        Regularisation length (px), > 0: spatial frequencies below
        ``1 / reg_px`` are damped. Larger keeps the plateau of large objects
        flatter and lets more low-frequency background through.
    pad_px : int
        Zero padding on each side before the FFT (px), >= 0: it keeps the
        opposite borders from touching; the inverse Laplacian is long-ranged,
        so the crop should hold background all round (the callers keep a
        margin).

    Returns
    -------
    (M, N) float32 ndarray
        ``psi``: ``-(dz I0 / k) phi`` in grey levels x px^2 (the Laplacian in
        pixel units), the same shape as ``deviation``.

    Raises
    ------
    ValueError
        Not a finite 2-D array, or bad ``reg_px`` / ``pad_px``.
    """
    d = np.asarray(deviation, dtype=np.float32)
    if d.ndim != 2 or min(d.shape) < 2:
        raise ValueError(f"deviation: expected a 2-D array, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("deviation: contains NaN/inf")
    if not (np.isfinite(reg_px) and reg_px > 0):
        raise ValueError(f"reg_px: must be a finite length > 0 px, got {reg_px!r}")
    if not (isinstance(pad_px, (int, np.integer)) and pad_px >= 0):
        raise ValueError(f"pad_px: must be an integer >= 0 px, got {pad_px!r}")
    H, W = d.shape
    fh = sfft.next_fast_len(H + 2 * pad_px, real=True)
    fw = sfft.next_fast_len(W + 2 * pad_px, real=True)
    buf = np.zeros((fh, fw), np.float32)
    buf[pad_px:pad_px + H, pad_px:pad_px + W] = d
    spec = sfft.rfft2(buf, workers=1)
    fy = sfft.fftfreq(fh).astype(np.float32)[:, None]
    fx = sfft.rfftfreq(fw).astype(np.float32)[None, :]
    f0 = np.float32(1.0 / reg_px)
    spec *= np.float32(-1.0 / (4.0 * np.pi ** 2)) / (fx * fx + fy * fy + f0 * f0)
    out = sfft.irfft2(spec, s=(fh, fw), workers=1)
    return np.ascontiguousarray(out[pad_px:pad_px + H, pad_px:pad_px + W], dtype=np.float32)


@dataclass
class ObjectPhase:
    """The phase map of one object, levelled on its surroundings.

    Attributes
    ----------
    psi : (M, N) float32 ndarray
        ``sign * (tie_phase - background plane)``: the object's plateau is
        positive whichever side of focus it is on.
    sign : int
        +1 when the raw plateau is positive: the object is nearer the
        objective than focus (for an object denser than its medium); -1
        beyond it.
    snr : float
        Median of ``psi`` over the object over the robust spread (MAD) of
        ``psi`` on the surroundings; a sign with an snr below a few is not to
        be trusted (near focus the deviation, and the plateau, vanish).
    """

    psi: np.ndarray
    sign: int
    snr: float


def object_phase(deviation, region, reg_px: float = 800.0, ring_px: int = 4):
    """The TIE phase of the object in ``region`` of a crop, levelled and signed.

    Parameters
    ----------
    deviation : (M, N) array
        A crop of the frame minus its background, with background around the
        object.
    region : (M, N) bool or uint8 array
        Where the object is (filled); its surroundings are the pixels more
        than ``ring_px`` px outside it (the crop's border if there are fewer
        than 50 of those).
    reg_px : float
        Regularisation length of :func:`tie_phase` (px).
    ring_px : int
        Gap between the region and its surroundings (px), >= 0.

    Returns
    -------
    ObjectPhase or None
        None when the region or its surroundings are too small (< 8 px).

    Notes
    -----
    Two levellings, both against the surroundings, which are flat in truth:
    the deviation's median there is subtracted before the inversion (an
    offset would come back as a bowl centred on the crop: the inverse
    Laplacian of a constant), and a plane fitted to the map there after it
    (the inverse Laplacian integrates the noise twice, a 1/f^2 spectrum whose
    lowest frequencies tilt the map across the object).
    """
    d = np.asarray(deviation, dtype=np.float32)
    reg = np.asarray(region).astype(np.uint8)
    if reg.shape != d.shape:
        raise ValueError(f"region: shape {reg.shape} differs from the deviation's {d.shape}")
    if not (isinstance(ring_px, (int, np.integer)) and ring_px >= 0):
        raise ValueError(f"ring_px: must be an integer >= 0 px, got {ring_px!r}")
    inside = reg.astype(bool)
    # distance to the region (Euclidean, 3x3 mask): cheaper than a large dilation
    dist = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 3)
    ring = dist > ring_px
    if int(ring.sum()) < 50:
        ring = np.zeros_like(inside)
        ring[[0, -1], :] = True
        ring[:, [0, -1]] = True
        ring &= ~inside
    if int(ring.sum()) < 8 or int(inside.sum()) < 8:
        return None
    rr, cc = np.nonzero(ring)
    step = max(1, rr.size // 20000)          # the statistics of the surroundings from a sample
    rr, cc = rr[::step], cc[::step]
    psi = tie_phase(d - np.float32(np.median(d[rr, cc])), reg_px=reg_px)
    v = psi[rr, cc].astype(np.float64)
    A = np.stack([np.ones(rr.size), cc - cc.mean(), rr - rr.mean()], axis=1)
    # least squares (a ring along one border only is collinear: lstsq, not solve)
    coef = np.linalg.lstsq(A, v, rcond=None)[0]
    plane_x = (coef[1] * (np.arange(psi.shape[1]) - cc.mean())).astype(np.float32)
    plane_y = (coef[0] + coef[2] * (np.arange(psi.shape[0]) - rr.mean())).astype(np.float32)
    psi -= plane_y[:, None]
    psi -= plane_x[None, :]
    vr = psi[rr, cc]
    base = float(np.median(vr))
    spread = 1.4826 * float(np.median(np.abs(vr - base)))
    sign = 1 if float(np.mean(psi[inside])) >= base else -1
    p = np.float32(sign) * (psi - np.float32(base))
    plateau = float(np.median(p[inside]))
    snr = plateau / spread if spread > 0 else float("inf")
    return ObjectPhase(psi=p, sign=int(sign), snr=float(snr))


def phase_side(frame, mask, background=None, margin_px: int = 64, ring_px: int = 32,
               reg_px: float = 800.0) -> tuple[int, float]:
    """The side of focus of the object covering ``mask``, from the sign of its phase.

    Parameters
    ----------
    frame : (M, N) array
        Grey-level frame.
    mask : (M, N) bool array
        The object's filled footprint (e.g. its silhouette at the current pose).
    background : float, optional
        Background grey level (default: the frame's median).
    margin_px : int
        Background kept around the mask's bounding box (px), >= 1.
    ring_px : int
        Gap between the mask and the background the map is levelled on (px):
        most of the defocus halo should lie inside it (the halo of a gear 10
        um out of focus under the default condenser reaches about 36 px; 32
        px keeps enough background in the default margin).
    reg_px : float
        See :func:`tie_phase`.

    Returns
    -------
    (sign, snr) : (int, float)
        ``sign`` +1 nearer the objective than focus, -1 beyond, 0 if it
        cannot be measured (empty mask, no background around it); ``snr`` as
        in :class:`ObjectPhase` (NaN with sign 0).
    """
    f = np.asarray(frame, dtype=np.float32)
    m = np.asarray(mask, dtype=bool)
    if f.ndim != 2 or m.shape != f.shape:
        raise ValueError(f"mask: shape {m.shape} must equal the frame's {f.shape} (2-D)")
    if not (isinstance(margin_px, (int, np.integer)) and margin_px >= 1):
        raise ValueError(f"margin_px: must be an integer >= 1 px, got {margin_px!r}")
    if not m.any():
        return 0, float("nan")
    bg = float(np.median(f[::4, ::4])) if background is None else float(background)
    if not np.isfinite(bg):
        raise ValueError(f"background: must be finite, got {background!r}")
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    H, W = f.shape
    r0, r1 = max(rows[0] - margin_px, 0), min(rows[-1] + margin_px + 1, H)
    c0, c1 = max(cols[0] - margin_px, 0), min(cols[-1] + margin_px + 1, W)
    ph = object_phase(f[r0:r1, c0:c1] - np.float32(bg), m[r0:r1, c0:c1], reg_px=reg_px,
                      ring_px=ring_px)
    if ph is None:
        return 0, float("nan")
    return ph.sign, ph.snr
