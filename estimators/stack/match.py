"""Matching one frame against a reference stack: depth, sub-pixel shift, their covariance.

Pure functions on a :class:`ReferenceStack` and a frame:

- :func:`locate`: the integer offset of the object in a frame, by the squared
  difference against every knot's image at every placement (binned, FFT);
- :func:`coarse_depth`: the scan position whose model image is nearest;
- :func:`refine`: Gauss-Newton on (z, du, dv) of the weighted squared
  difference between the frame, shifted in Fourier space, and the model
  image at z; the shift's Jacobian is the model's spatial gradient
  (inverse-compositional), the depth's the model's z-derivative.

The covariance of (z, du, dv) propagates the scan's own residual images
through the estimator's linearisation (a sandwich estimate): it carries the
noise's spatial correlation (the PSF blurs the Monte Carlo noise; a real
camera's pixels cross-talk) that a white-noise curvature would miss; the
model's own noise adds in proportion to its leverage h(z). A cost above what
the noise explains widens it further (the Birge ratio) and, beyond the
scan's own spread of costs, flags the frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.fft import next_fast_len
from scipy.signal import fftconvolve

from .covariance import information, linearisation, noise_covariance
from .model_error import model_error_variance
from .reference import ReferenceStack

__all__ = ["Match", "locate", "crop_box", "coarse_depth", "refine"]


@dataclass
class Match:
    """One frame's match.

    Attributes
    ----------
    z : float
        Stage position (um) whose model image the frame matches.
    offset : (2,) ndarray
        The object's shift from its place in the scan, (du, dv) px: integer
        part (the crop's placement) plus the fitted sub-pixel part.
    cov : (3, 3) ndarray
        Covariance of (z, du, dv), um and px.
    cost_ratio : float
        The frame's weighted mean squared residual over the noise's.
    iterations : int
    converged : bool
    reason : str
        "" or why the match is not to be trusted.
    """

    z: float
    offset: np.ndarray
    cov: np.ndarray
    cost_ratio: float
    iterations: int
    converged: bool
    reason: str = ""


def _bin(a: np.ndarray, k: int) -> np.ndarray:
    """Mean over k x k blocks of the last two axes (the remainder rows/columns dropped)."""
    h, w = a.shape[-2] // k * k, a.shape[-1] // k * k
    a = a[..., :h, :w]
    return a.reshape(*a.shape[:-2], h // k, k, w // k, k).mean(axis=(-3, -1))


def locate(ref: ReferenceStack, frame: np.ndarray) -> np.ndarray:
    """Integer (du, dv) that places the reference's box on the object in ``frame``.

    A search over the whole frame, for frames with no prior position: the
    squared difference between the frame and every knot's model image at
    every placement (by FFT correlation), on both binned k x k so that the
    box spans about 40 bins, then the best placement's neighbourhood at full
    resolution. The object's contrast flips through focus, so no single
    template would do.
    """
    frame = np.asarray(frame, dtype=float)
    r0, r1, c0, c1 = ref.box
    bh, bw = ref.box_shape
    k = max(1, min(bh, bw) // 40)
    M = ref.grid
    Mb = _bin(M.reshape(len(M), bh, bw), k)
    fb = _bin(frame, k)
    hb, wb = Mb.shape[1:]
    if fb.shape[0] < hb or fb.shape[1] < wb:
        raise ValueError(f"frame {frame.shape} is smaller than the reference's box {ref.box_shape}")
    shape = (fb.shape[0] + hb - 1, fb.shape[1] + wb - 1)
    F = np.fft.rfft2(fb, shape)
    T = np.fft.rfft2(Mb[:, ::-1, ::-1], shape)
    corr = np.fft.irfft2(F[None] * T, shape)[:, hb - 1:fb.shape[0], wb - 1:fb.shape[1]]
    f2 = fftconvolve(fb ** 2, np.ones((hb, wb)), mode="valid")
    ssd = f2[None] - 2 * corr + (Mb ** 2).sum(axis=(1, 2))[:, None, None]
    j, rb, cb = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
    # full resolution within +-k px of the binned optimum, at that knot's image: the same
    # squared difference at every placement of the window, by FFT
    m = M[j].reshape(bh, bw)
    R0, C0 = max(0, rb * k - k), max(0, cb * k - k)
    win = frame[R0:min(frame.shape[0], rb * k + k + bh), C0:min(frame.shape[1], cb * k + k + bw)]
    local = (fftconvolve(win ** 2, np.ones((bh, bw)), mode="valid")
             - 2 * fftconvolve(win, m[::-1, ::-1], mode="valid"))
    rr, cc = np.unravel_index(int(np.argmin(local)), local.shape)
    return np.array([C0 + cc - c0, R0 + rr - r0], dtype=float)


def crop_box(frame: np.ndarray, ref: ReferenceStack, offset, pad: int):
    """The frame's box at the integer offset with ``pad`` px around, or None if it leaves the frame."""
    r0, r1, c0, c1 = ref.box
    du, dv = int(round(offset[0])), int(round(offset[1]))
    R0, R1, C0, C1 = r0 + dv - pad, r1 + dv + pad, c0 + du - pad, c1 + du + pad
    if R0 < 0 or C0 < 0 or R1 > frame.shape[0] or C1 > frame.shape[1]:
        return None
    return np.asarray(frame[R0:R1, C0:C1], dtype=float)


def coarse_depth(ref: ReferenceStack, crop: np.ndarray) -> float:
    """The knot position of least weighted squared difference, refined by a parabola."""
    zg, M = ref.grid_z, ref.grid
    g = crop.ravel()
    cost = ((g - M) ** 2) @ ref.weights
    j = int(np.argmin(cost))
    if 0 < j < len(zg) - 1:
        c_m, c_0, c_p = cost[j - 1], cost[j], cost[j + 1]
        den = c_m - 2 * c_0 + c_p
        if den > 0:
            return float(zg[j] + 0.5 * (c_m - c_p) / den * (zg[1] - zg[0]))
    return float(zg[j])


class _Frame:
    """The frame around the box, shifted by sub-pixel amounts in Fourier space.

    A Fourier shift is all-pass: the frame's noise keeps its variance at every
    shift. An interpolating kernel (a cubic spline, say) smooths the noise by
    an amount that depends on the fractional shift, and the matching cost then
    prefers half-pixel shifts (pixel locking). The crop is extended by
    ``mirror`` px of its mirror image on every side (to a fast FFT length), so
    that the seam of its periodic continuation, where a step between opposite
    borders rings, lies that far from the box; it is re-cropped when the shift
    passes 1.5 px.
    """

    pad = 4
    mirror = 16

    def __init__(self, frame, ref, offset):
        self.frame, self.ref = frame, ref
        self.base = np.round(np.asarray(offset, dtype=float))
        self._load()

    def _load(self):
        crop = crop_box(self.frame, self.ref, self.base, self.pad)
        self.spec = None
        if crop is not None:
            m = self.mirror
            ext = np.pad(crop, [(m, next_fast_len(n + 2 * m, real=True) - n - m) for n in crop.shape],
                         mode="symmetric")
            self.shape = ext.shape
            self.spec = np.fft.rfft2(ext)
            self.fv = np.fft.fftfreq(ext.shape[0])[:, None]
            self.fu = np.fft.rfftfreq(ext.shape[1])[None, :]

    def sample(self, d):
        """(base, d, g): the frame at the box shifted by base + d, or g = None off the frame."""
        if np.any(np.abs(d) > 1.5):
            step = np.round(d)
            self.base, d = self.base + step, d - step
            self._load()
        if self.spec is None:
            return self.base, d, None
        h, w = self.ref.box_shape
        p = self.pad + self.mirror
        phase = np.exp(2j * np.pi * (self.fu * d[0] + self.fv * d[1]))
        g = np.fft.irfft2(self.spec * phase, s=self.shape)
        return self.base, d, g[p:p + h, p:p + w].ravel()


def _cost(ref, g, z):
    """(cost, r, J, w): weighted squared residual less the model noise's expected share."""
    m, J, w = linearisation(ref, z)
    r = g - m
    return float(w @ r ** 2) - w.size * ref.noise_ratio * ref.leverage(ref.clamp(z)), r, J, w


def refine(ref: ReferenceStack, frame: np.ndarray, offset, z0: float, *, max_iter: int = 12,
           tol: float = 0.1) -> Match:
    """Damped Gauss-Newton for (z, du, dv) from ``z0`` and the integer ``offset`` (du, dv).

    The cost is the weighted squared difference less the model noise's
    expected share ``P rho h(z)``: an interpolating model is less noisy between
    the scan's positions than at them, and a raw squared difference would pull
    every estimate towards the midpoints. A step that raises the cost is
    halved (up to 5 times); none that lowers it ends the search, as does a
    step below ``tol`` of each parameter's standard error (:func:`noise_covariance`):
    a search finer than the estimate's own uncertainty gains nothing.
    """
    src = _Frame(np.asarray(frame, dtype=float), ref, offset)
    d, z = np.zeros(2), float(z0)
    base, d, g = src.sample(d)
    if g is None:
        return Match(z, base, np.full((3, 3), np.nan), np.nan, 0, False, "object leaves the frame")
    C, r, J, w = _cost(ref, g, z)
    converged, it = False, 0
    for it in range(1, max_iter + 1):
        A = information(ref, z, J, w)
        grad = J.T @ (w * r)
        grad[0] -= 0.5 * w.size * ref.noise_ratio * ref.leverage(ref.clamp(z), 1)
        try:
            delta = -np.linalg.solve(A, grad)
        except np.linalg.LinAlgError:
            return Match(z, base + d, np.full((3, 3), np.nan), np.nan, it, False,
                         "the frame holds no information on depth or shift (singular match)")
        for _ in range(6):
            b2, d2, g2 = src.sample(base - src.base + d + delta[1:])
            if g2 is None:
                return Match(z, base + d, np.full((3, 3), np.nan), np.nan, it, False,
                             "object leaves the frame")
            C2, r2, J2, w2 = _cost(ref, g2, z + delta[0])
            if C2 <= C:
                break
            delta = 0.5 * delta
        else:
            converged = True                          # no step lowers the cost: at its minimum
            break
        z, base, d, C, r, J, w = z + float(delta[0]), b2, d2, C2, r2, J2, w2
        if np.all(np.abs(delta) < tol * np.sqrt(np.abs(np.diag(noise_covariance(ref, z, A))))):
            converged = True
            break
    lev = ref.leverage(ref.clamp(z))
    cost_ratio = float(np.mean(w * r ** 2) / (ref.noise_ratio * (1.0 + lev)))
    cov = noise_covariance(ref, z, information(ref, ref.clamp(z), J, w)) * max(1.0, cost_ratio)
    if ref.model_error is not None:          # the z model's own error between the scan's positions
        cov[np.diag_indices(3)] += model_error_variance(ref.model_error, z)
    return Match(z=z, offset=base + d, cov=cov, cost_ratio=cost_ratio, iterations=it,
                 converged=converged)
