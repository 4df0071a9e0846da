"""Matching one frame against a reference stack: depth, sub-pixel shift, their covariance.

Pure functions on a :class:`ReferenceStack` and a frame:

- :func:`locate`: the integer offset of the object in a frame, by the squared
  difference against every knot's image at every placement (binned, FFT);
- :func:`coarse_depth`: the scan position whose model image is nearest;
- :func:`coarse_spin`: with spin, the spin and knot nearest the frame on a
  grid, binned (where Gauss-Newton from the last spin does not settle);
- :func:`refine`: Gauss-Newton on (z, du, dv) of the weighted squared
  difference between the frame, shifted in Fourier space, and the model
  image at z; the shift's Jacobian is the model's spatial gradient
  (inverse-compositional), the depth's the model's z-derivative. Where the
  reference has spin, the frame is also rotated (three Fourier shears) and
  the spin about the optical axis is a fourth parameter.

The covariance of (z, du, dv) propagates the scan's own residual images
through the estimator's linearisation (a sandwich estimate): it carries the
noise's spatial correlation (the PSF blurs the Monte Carlo noise; a real
camera's pixels cross-talk) that a white-noise curvature would miss, at the
noise's level at z (it changes through focus); the model's own noise adds. A cost above what
the noise explains widens it further (the Birge ratio) and, beyond the
scan's own spread of costs, flags the frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft
from scipy.fft import next_fast_len
from scipy.signal import fftconvolve

from scenes.geometry import rot_z
from .covariance import information, linearisation, noise_covariance
from .model_error import model_error_variance
from .reference import ReferenceStack

__all__ = ["Match", "locate", "coarse_depth", "coarse_spin", "refine", "rotation_matrix",
           "frame_mask"]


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
    cov : (n, n) ndarray
        Covariance of (z, du, dv), um and px, and with spin of phi (rad).
    cost_ratio : float
        The frame's weighted mean squared residual over the noise's.
    iterations : int
    converged : bool
    reason : str
        "" or why the match is not to be trusted.
    spin : float
        The image's rotation (rad) about the reference's centre, counter-clockwise
        in (u, v) (0 where the reference has no spin). A scan point x lies in the
        frame at ``centre + offset + R(spin) (x - centre)``.
    """

    z: float
    offset: np.ndarray
    cov: np.ndarray
    cost_ratio: float
    iterations: int
    converged: bool
    reason: str = ""
    spin: float = 0.0


def _search_bin(ref: ReferenceStack) -> int:
    """The searches' bin size (px): the box about 40 bins across."""
    return max(1, min(ref.box_shape) // 40)


def _bin(a: np.ndarray, k: int) -> np.ndarray:
    """Mean over k x k blocks of the last two axes (the remainder rows/columns dropped)."""
    h, w = a.shape[-2] // k * k, a.shape[-1] // k * k
    a = a[..., :h, :w]
    return a.reshape(*a.shape[:-2], h // k, k, w // k, k).mean(axis=(-3, -1))


def _gain(f: np.ndarray, on: np.ndarray, T: np.ndarray, S: np.ndarray, bg: float,
          min_on: float) -> np.ndarray:
    """How much better templates T (J, h, w) explain the frame ``f`` than its flat
    background ``bg`` does, at every placement: ``sum on [(f - t)^2 - (f - bg)^2]``
    over the pixels ``on`` (the frame's own, not its padding; weights in [0, 1]),
    lower is better; inf where less than ``min_on`` of the support weights S (h, w)
    lie on them. By FFT correlation: ``on * (t^2 - bg^2) - 2 (on f) * (t - bg)``.

    A plain squared difference cannot rank placements that put part of the box off
    the frame: fewer pixels cost less, and a box over empty background matches a
    faint defocused template best. The difference to the background's cost is the
    log-likelihood ratio of "the object here" against "nothing here": a placement
    gains only by the object it finds.
    """
    h, w = T.shape[1:]
    shape = (f.shape[0] + h - 1, f.shape[1] + w - 1)
    cut = (slice(h - 1, f.shape[0]), slice(w - 1, f.shape[1]))
    flip = (slice(None), slice(None, None, -1), slice(None, None, -1))
    onf = np.fft.rfft2(on, shape)
    a = np.fft.irfft2(onf[None] * np.fft.rfft2((T ** 2 - bg ** 2)[flip], shape), shape)
    b = np.fft.irfft2(np.fft.rfft2(on * f, shape)[None] * np.fft.rfft2((T - bg)[flip], shape), shape)
    kept = np.fft.irfft2(onf * np.fft.rfft2(S[::-1, ::-1], shape), shape)[cut] / S.sum()
    gain = (a - 2 * b)[(slice(None),) + cut]
    gain[:, kept < min_on] = np.inf
    return gain


def locate(ref: ReferenceStack, frame: np.ndarray, min_on_frame: float = 0.5) -> np.ndarray:
    """Integer (du, dv) that places the reference's box on the object in ``frame``.

    A search over the whole frame, for frames with no prior position: every
    knot's model image at every placement (by FFT correlation), scored by how
    much better it explains the frame than the frame's flat background
    (its median) does (:func:`_gain`), on both binned k x k so that the box
    spans about 40 bins, then the best placement's neighbourhood at full
    resolution. The object's contrast flips through focus, so no single
    template would do. The box may lie partly off the frame (a real object at
    its border; a scan whose defocused halo fills it), at placements that keep
    ``min_on_frame`` of the object's support weight
    (:attr:`ReferenceStack.support`) on it.
    """
    r0, r1, c0, c1 = ref.box
    bh, bw = ref.box_shape
    k = _search_bin(ref)
    frame = np.asarray(frame, dtype=float)
    if min(frame.shape) < k:
        raise ValueError(f"frame {frame.shape} is smaller than the search's bins ({k} px)")
    # placements with up to half the box off the frame: the frame padded (by whole bins)
    q = k * -(-(max(bh, bw) // 2) // k)
    f, on = np.pad(frame, q), np.pad(np.ones(frame.shape), q)
    bg = float(np.median(frame))
    M = ref.grid.reshape(len(ref.grid), bh, bw)
    S = ref.support.reshape(bh, bw)
    gain = _gain(_bin(f, k), _bin(on, k), _bin(M, k), _bin(S, k), bg, min_on_frame)
    j, rb, cb = np.unravel_index(int(np.argmin(gain)), gain.shape)
    # full resolution within +-k px of the binned optimum, at that knot's image
    R0, C0 = max(0, rb * k - k), max(0, cb * k - k)
    sl = (slice(R0, min(f.shape[0], rb * k + k + bh)), slice(C0, min(f.shape[1], cb * k + k + bw)))
    local = _gain(f[sl], on[sl], M[j][None], S, bg, min_on_frame)[0]
    rr, cc = np.unravel_index(int(np.argmin(local)), local.shape)
    return np.array([C0 + cc - (c0 + q), R0 + rr - (r0 + q)], dtype=float)


def coarse_depth(ref: ReferenceStack, image: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The knot position of least weighted squared difference to the frame's ``image`` on
    the box (over the ``mask``'s pixels, default all), refined by a parabola."""
    zg, M = ref.grid_z, ref.grid
    g = image.ravel()
    cost = ((g - M) ** 2) @ (ref.weights if mask is None else ref.weights * mask)
    j = int(np.argmin(cost))
    if 0 < j < len(zg) - 1:
        c_m, c_0, c_p = cost[j - 1], cost[j], cost[j + 1]
        den = c_m - 2 * c_0 + c_p
        if den > 0:
            return float(zg[j] + 0.5 * (c_m - c_p) / den * (zg[1] - zg[0]))
    return float(zg[j])


def _rotation_pad(phi: float, shape: tuple, centre: tuple) -> int:
    """Pixels beyond the box that a rotation by ``phi`` about ``centre`` (box px) reads,
    through :func:`_rotate`'s three shears (each reads further than the one after it)."""
    a, b = abs(np.tan(0.5 * phi)), abs(np.sin(phi))
    h, w = shape
    Hu, Hv = max(centre[0], w - 1 - centre[0]), max(centre[1], h - 1 - centre[1])
    u3 = Hu + a * Hv                   # the last shear (along u) reads this far along u
    v2 = Hv + b * u3                   # the middle one (along v) this far along v
    u1 = u3 + a * v2                   # the first one (along u) this far along u
    return int(np.ceil(max(u1 - Hu, v2 - Hv)))


def _shear(img: np.ndarray, amount: float, centre: float, axis: int, shift: float = 0.0) -> np.ndarray:
    """``img`` sampled at a shift along ``axis`` of ``amount * (x - centre) + shift``, x the
    other axis's coordinate: one Fourier shift per row (axis 1) or column (axis 0)."""
    n, m = img.shape[axis], img.shape[1 - axis]
    f = sfft.rfftfreq(n)
    # exp(2 pi i f (amount (x - centre) + shift)) for x = 0, 1, ...: the first row times
    # powers of exp(2 pi i f amount), by a running product (no transcendental per entry;
    # its rounding grows to ~1e-14 over a thousand rows)
    phase = np.empty((m, f.size), dtype=complex)
    phase[0] = np.exp(2j * np.pi * f * (shift - amount * centre))
    phase[1:] = np.exp(2j * np.pi * f * amount)
    np.cumprod(phase, axis=0, out=phase)
    if axis == 0:
        phase = phase.T
    return sfft.irfft(sfft.rfft(img, axis=axis) * phase, n=n, axis=axis)


def _rotate(img: np.ndarray, phi: float, cu: float, cv: float, d=(0.0, 0.0),
            rows: slice | None = None) -> np.ndarray:
    """``img`` sampled at ``c + R(phi) (x - c) + d``: three shears, u then v then u, with
    ``R = [[1, a], [0, 1]] [[1, 0], [b, 1]] [[1, a], [0, 1]]``, a = -tan(phi / 2),
    b = sin(phi) (Larkin, Oldfield and Klemm, Opt. Commun. 139, 99, 1997); the shift d
    rides on the first two (``d_u - a d_v`` along u, then ``d_v`` along v). Each shear is
    a Fourier shift: all-pass, so the frame's noise keeps its variance at every angle.
    ``rows``: only those rows of the result (the last shear works row by row)."""
    a, b = -np.tan(0.5 * phi), np.sin(phi)
    img = _shear(img, a, cv, axis=1, shift=d[0] - a * d[1])
    img = _shear(img, b, cu, axis=0, shift=d[1])
    if rows is not None:
        img, cv = img[rows], cv - (rows.start or 0)
    return _shear(img, a, cv, axis=1)


def rotation_matrix(phi: float) -> np.ndarray:
    """The 2x2 rotation by ``phi`` (rad) in (u, v) pixel coordinates: the world's turn
    about the optical axis, ``rot_z``, as the image sees it (u, v along x, y)."""
    return rot_z(phi)[:2, :2]


def _padded_crop(frame, ref, base, pad):
    """The box at the integer offset ``base`` with ``pad`` px around, mirrored where it
    passes the frame's edge."""
    r0, r1, c0, c1 = ref.box
    du, dv = int(base[0]), int(base[1])
    R0, R1, C0, C1 = r0 + dv - pad, r1 + dv + pad, c0 + du - pad, c1 + du + pad
    H, W = frame.shape
    sub = frame[max(R0, 0):min(R1, H), max(C0, 0):min(C1, W)]
    return np.pad(sub, [(max(0, -R0), max(0, R1 - H)), (max(0, -C0), max(0, C1 - W))],
                  mode="symmetric")


def coarse_spin(ref: ReferenceStack, frame: np.ndarray, offset, phi0: float = 0.0,
                span: float = np.radians(15.0)) -> tuple[float, float]:
    """(phi, z): the spin within ``phi0 +- span`` (rad) and knot of least squared difference
    at the integer ``offset``, on both binned k x k (the box about 40 bins across).

    Near focus the cost's basin in spin is narrow (an edge a pixel wide, at the
    object's rim), and Gauss-Newton from outside it settles on a blurrier,
    wrong depth. Binned, the basin is k times wider: a grid of spins a bin
    apart at the rim's radius finds it, and every knot's image is compared at
    each spin (the depth and the spin found together). The frame is rotated,
    binned, by the three Fourier shears of :func:`refine`.
    """
    bh, bw = ref.box_shape
    k = _search_bin(ref)
    hb, wb = bh // k, bw // k
    ce = ref.pivot - (ref.box[2], ref.box[0])              # in box pixels
    radius = max(np.hypot(max(ce[0], bw - 1 - ce[0]), max(ce[1], bh - 1 - ce[1])), 1.0)
    step = k / radius
    spins = phi0 + step * np.arange(-np.ceil(span / step), np.ceil(span / step) + 1)
    pad = k * (-(-(_rotation_pad(abs(phi0) + span, (bh, bw), ce) + k) // k))   # whole bins
    base = np.round(np.asarray(offset, dtype=float))
    crop = _padded_crop(np.asarray(frame, dtype=float), ref, base, pad)
    fb = _bin(crop, k)
    # a pixel coordinate x is the binned (x - (k - 1) / 2) / k
    cu, cv = (ce[0] + pad - 0.5 * (k - 1)) / k, (ce[1] + pad - 0.5 * (k - 1)) / k
    Mb = _bin(ref.grid.reshape(len(ref.grid), bh, bw), k).reshape(len(ref.grid), -1)
    q = pad // k
    best = (np.inf, phi0, ref.grid_z[0])
    for phi in spins:
        g = _rotate(fb, phi, cu, cv)[q:q + hb, q:q + wb].ravel()
        cost = ((g - Mb) ** 2).sum(1)
        j = int(np.argmin(cost))
        if cost[j] < best[0]:
            best = (float(cost[j]), float(phi), float(ref.grid_z[j]))
    return best[1], best[2]


class _Frame:
    """The frame at the box, moved by a sub-pixel shift and a rotation in Fourier space.

    ``sample(o, phi)`` gives the frame at ``C + o + R(phi) (x - C)`` for every
    box pixel x, C the reference's spin centre: the scan's image point x, moved
    by the object's spin about C and its shift o. A Fourier shift is
    all-pass: the frame's noise keeps its variance at every shift. An
    interpolating kernel (a cubic spline, say) smooths the noise by an amount
    that depends on the fractional shift, and the matching cost then prefers
    half-pixel shifts (pixel locking). The crop is extended by ``mirror`` px of
    its mirror image on every side (to a fast FFT length), so that the seam of
    its periodic continuation, where a step between opposite borders rings,
    lies that far from the box; it is re-cropped when the shift passes 1.5 px
    from the crop's integer placement, or the rotation reads beyond its pad.
    """

    pad = 4
    mirror = 16

    def __init__(self, frame, ref, offset):
        self.frame, self.ref = frame, ref
        self.base = np.round(np.asarray(offset, dtype=float))
        self.rot_pad = 0
        self.box_shape = ref.box_shape
        self.pivot = ref.pivot - (ref.box[2], ref.box[0])   # in box pixels
        self._load()

    def _load(self):
        crop = _padded_crop(self.frame, self.ref, self.base, self.pad + self.rot_pad)
        m = self.mirror
        ext = np.pad(crop, [(m, next_fast_len(n + 2 * m, real=True) - n - m) for n in crop.shape],
                     mode="symmetric")
        self.shape = ext.shape
        self.ext = ext
        self.spec = np.fft.rfft2(ext)
        self.fv = np.fft.fftfreq(ext.shape[0])[:, None]
        self.fu = np.fft.rfftfreq(ext.shape[1])[None, :]

    def sample(self, o, phi: float = 0.0):
        """The frame at the box moved by the shift ``o`` (du, dv) and the spin ``phi`` (rad)
        about the reference's centre, (P,); mirrored where the box passes the frame's edge
        (:func:`frame_mask` tells those pixels)."""
        o = np.asarray(o, dtype=float)
        (h, w), ce = self.box_shape, self.pivot
        need = _rotation_pad(phi, (h, w), ce) if phi else 0
        if np.any(np.abs(o - self.base) > 1.5) or need > self.rot_pad:
            if np.any(np.abs(o - self.base) > 1.5):
                self.base = np.round(o)
            self.rot_pad = max(self.rot_pad, -(-need // 8) * 8)
            self._load()
        d = o - self.base
        p = self.pad + self.rot_pad + self.mirror
        if phi:
            g = _rotate(self.ext, phi, ce[0] + p, ce[1] + p, d, rows=slice(p, p + h))
            return g[:, p:p + w].ravel()
        phase = np.exp(2j * np.pi * (self.fu * d[0] + self.fv * d[1]))
        g = np.fft.irfft2(self.spec * phase, s=self.shape)
        return g[p:p + h, p:p + w].ravel()


def frame_mask(ref: ReferenceStack, frame_shape: tuple, offset, phi: float = 0.0,
               edge: int = 4) -> np.ndarray:
    """(P,) bool: the box pixels whose place in the frame, ``C + offset + R(phi) (x - C)``,
    lies at least ``edge`` px inside it. A real object near the frame's border, or a
    scan whose defocused halo fills the frame, puts part of the box off the frame:
    those pixels are mirrored by the sampler and weigh nothing in the match."""
    r0, r1, c0, c1 = ref.box
    v, u = np.mgrid[r0:r1, c0:c1].astype(float)
    C = ref.pivot
    R = rotation_matrix(phi)
    du, dv = u.ravel() - C[0], v.ravel() - C[1]
    yu = C[0] + offset[0] + R[0, 0] * du + R[0, 1] * dv
    yv = C[1] + offset[1] + R[1, 0] * du + R[1, 1] * dv
    H, W = frame_shape
    return (yu >= edge) & (yu <= W - 1 - edge) & (yv >= edge) & (yv <= H - 1 - edge)


def _cost(ref, g, z, mask, P):
    """(cost, r, J, w): weighted squared residual less the model noise's expected share over
    the ``P`` pixels weighted."""
    m, J, w = linearisation(ref, z, mask)
    r = g - m
    return float(w @ r ** 2) - P * ref.model_noise(z), r, J, w


def _fail(z, o, phi, n, it, reason):
    return Match(z, np.asarray(o, float), np.full((n, n), np.nan), np.nan, it, False, reason, phi)


def refine(ref: ReferenceStack, frame: np.ndarray, offset, z0: float | None = None, *,
           phi0: float = 0.0, max_iter: int = 12, tol: float = 0.1,
           min_on_frame: float = 0.5) -> Match:
    """Damped Gauss-Newton for (z, du, dv[, phi]) from ``z0``, ``offset`` (du, dv) and ``phi0``.

    ``z0`` None: the knot nearest the frame there (:func:`coarse_depth`). The
    spin ``phi`` (rad) is matched where the reference has spin
    (:func:`build_reference`), else ``phi0`` is ignored. The cost is the
    weighted squared difference less the model noise's expected share
    ``P q(z)`` (:meth:`ReferenceStack.model_noise`): an interpolating model is less noisy between the scan's
    positions than at them, and a raw squared difference would pull every
    estimate towards the midpoints. The Jacobian is the reference's own
    (:func:`linearisation`), its shift in the reference's axes: a step's shift
    turns by the spin into the frame's, and so does the covariance. A step
    that raises the cost is halved (up to 5 times); none that lowers it ends
    the search, as does a step below ``tol`` of each parameter's standard
    error (:func:`noise_covariance`): a search finer than the estimate's own
    uncertainty gains nothing. Box pixels off the frame (:func:`frame_mask`, at
    the start) weigh nothing; below ``min_on_frame`` of the object's support
    weight on the frame the match is refused ("object leaves the frame").
    """
    n = ref.n_params
    spin = n == 4
    frame = np.asarray(frame, dtype=float)
    o, phi = np.asarray(offset, dtype=float).copy(), float(phi0) if spin else 0.0
    z = np.nan if z0 is None else float(z0)
    # the box's pixels on the frame, fixed for the search (the cost stays continuous)
    mask = frame_mask(ref, frame.shape, o, phi)
    kept = float(ref.support @ mask / ref.support.sum())
    if kept < min_on_frame:
        return _fail(z, o, phi, n, 0, f"object leaves the frame ({100 * kept:.0f} % of its "
                                      f"support on it, {100 * min_on_frame:.0f} % needed)")
    mask = None if mask.all() else mask
    src = _Frame(frame, ref, offset)
    g = src.sample(o, phi)
    if z0 is None:
        z = coarse_depth(ref, g, mask)
    P = ref.weights.size if mask is None else int(np.count_nonzero(mask))
    C, r, J, w = _cost(ref, g, z, mask, P)
    converged, it = False, 0
    for it in range(1, max_iter + 1):
        A = information(ref, z, J, w)
        grad = J.T @ (w * r)
        grad[0] -= 0.5 * P * ref.model_noise(z, 1)
        try:
            delta = -np.linalg.solve(A, grad)
        except np.linalg.LinAlgError:
            return _fail(z, o, phi, n, it, "the frame holds no information on depth or shift "
                                           "(singular match)")
        for _ in range(6):
            o2 = o + rotation_matrix(phi) @ delta[1:3]
            phi2 = phi + float(delta[3]) if spin else 0.0
            g2 = src.sample(o2, phi2)
            C2, r2, J2, w2 = _cost(ref, g2, z + delta[0], mask, P)
            if C2 <= C:
                break
            delta = 0.5 * delta
        else:
            converged = True                          # no step lowers the cost: at its minimum
            break
        z, o, phi, C, r, J, w = z + float(delta[0]), o2, phi2, C2, r2, J2, w2
        # the tolerance from the whole box's covariance (a masked one costs a pass over the
        # scan's residuals; the final covariance below takes it)
        if np.all(np.abs(delta) < tol * np.sqrt(np.abs(np.diag(noise_covariance(ref, z, A))))):
            converged = True
            break
    cost_ratio = float((w @ r ** 2) / P / (ref.noise_level(z) + ref.model_noise(z)))
    cov = noise_covariance(ref, z, information(ref, ref.clamp(z), J, w), w) * max(1.0, cost_ratio)
    if ref.model_error is not None:          # the z model's own error between the scan's positions
        cov[np.diag_indices(n)] += model_error_variance(ref.model_error, z)
    T = np.eye(n)                             # the reference's shift axes to the frame's
    T[1:3, 1:3] = rotation_matrix(phi)
    return Match(z=z, offset=o, cov=T @ cov @ T.T, cost_ratio=cost_ratio, iterations=it,
                 converged=converged, spin=phi)
