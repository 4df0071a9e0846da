"""Straightforward reference formulations of every focus measure.

Slow on purpose: one 2-D image at a time, the textbook formulation with
off-the-shelf numpy/scipy calls (``scipy.ndimage`` filters cropped to the
valid region, ``scipy.fft.dctn`` of every block, ``np.histogram``, a
least-squares fit per neighbourhood, ``scipy.signal.convolve2d`` wavelets),
and a Python loop over windows. They share the definitions and the border
rule of the registered operators (see :mod:`estimators.focus._common`) but
none of their code paths, so the tests check the fast operators against them
and ``benchmarks/bench_focus.py`` times them as the baseline.

API: ``REFERENCE[code](image: (M, N) float64, **params) -> float``;
:func:`reference_windows` loops it over the windows of one frame.
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage, signal
from scipy.fft import dctn

from ._common import wavelet_filters
from .operators_laplacian import laplacian_kernel
from .registry import as_float_image, get, window_stack

__all__ = ["REFERENCE", "reference_measure", "reference_windows"]


def _valid(filtered: np.ndarray, r: int) -> np.ndarray:
    return filtered[r:filtered.shape[0] - r, r:filtered.shape[1] - r]


def _gauss_kernels(sigma: float):
    r = int(4.0 * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=float)
    g = np.exp(-0.5 * x * x / sigma ** 2)
    g /= g.sum()
    dg = -x / sigma ** 2 * g
    return np.outer(g, dg), np.outer(dg, g)       # d/dx (columns), d/dy (rows)


def _gauss_grad(a, sigma):
    kx, ky = _gauss_kernels(sigma)
    return (ndimage.convolve(a, kx, mode="nearest"), ndimage.convolve(a, ky, mode="nearest"))


def _gder(a, sigma=1.0):
    gx, gy = _gauss_grad(a, sigma)
    return np.mean(gx ** 2 + gy ** 2)


def _fwd(a):
    ix = np.diff(a, axis=1)[:-1, :]
    iy = np.diff(a, axis=0)[:, :-1]
    return ix, iy


def _grae(a):
    ix, iy = _fwd(a)
    return np.mean(ix ** 2 + iy ** 2)


def _grat(a, threshold=0.0):
    ix, iy = _fwd(a)
    g = np.maximum(np.abs(ix), np.abs(iy)).ravel()
    g = g[g > threshold]
    return float(g.mean()) if g.size else 0.0


def _gras(a):
    return np.mean(np.diff(a, axis=1) ** 2)


def _sobel(a):
    gx = _valid(ndimage.sobel(a, axis=1), 1)
    gy = _valid(ndimage.sobel(a, axis=0), 1)
    return gx, gy


def _teng(a):
    gx, gy = _sobel(a)
    return np.mean(gx ** 2 + gy ** 2)


def _tenv(a):
    gx, gy = _sobel(a)
    return np.var(gx ** 2 + gy ** 2)


def _lap(a, alpha):
    return _valid(ndimage.correlate(a, laplacian_kernel(alpha)), 1)


def _lape(a, alpha=0.2):
    return np.mean(_lap(a, alpha) ** 2)


def _lapv(a, alpha=0.2):
    return np.var(_lap(a, alpha))


_M1 = np.array([[0, 0, 0], [-1, 2, -1], [0, 0, 0]], float)
_M2 = np.array([[0, 0, -1], [0, 2, 0], [-1, 0, 0]], float) / np.sqrt(2)
_M3 = np.array([[-1, 0, 0], [0, 2, 0], [0, 0, -1]], float) / np.sqrt(2)


def _lapm(a):
    return np.mean(np.abs(_valid(ndimage.correlate(a, _M1), 1))
                   + np.abs(_valid(ndimage.correlate(a, _M1.T), 1)))


def _lapd(a):
    return np.mean(sum(np.abs(_valid(ndimage.correlate(a, k), 1)) for k in (_M1, _M1.T, _M2, _M3)))


def _acmo(a):
    return np.mean(np.abs(a - a.mean()))


def _glva(a):
    return np.var(a)


def _gllv(a, local_size=5):
    lv = sliding_window_view(a, (local_size, local_size)).var(axis=(-2, -1))
    return np.var(lv)


def _glvn(a, mean_power=1.0):
    m = a.mean()
    return np.var(a) / (np.sign(m) * abs(m) ** mean_power) if m != 0 else 0.0


def _hise(a, bins=256, value_range=None):
    if value_range is None:
        lo, hi = a.min(), a.max()
        if hi == lo:
            return 0.0
        counts, _ = np.histogram(a, bins=bins, range=(lo, hi))
    else:
        lo, hi = value_range
        counts, _ = np.histogram(np.clip(a, lo, hi), bins=bins, range=(lo, hi))
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log2(p)).sum())


def _hisr(a):
    return np.ptp(a)


def _bren(a):
    dh = (a[:, 2:] - a[:, :-2])[:-2, :]
    dv = (a[2:, :] - a[:-2, :])[:, :-2]
    return np.mean(np.maximum(dh ** 2, dv ** 2))


def _cont(a):
    w = sliding_window_view(a, (3, 3))
    return np.mean(np.abs(w - w[..., 1:2, 1:2]).sum(axis=(-2, -1)))


def _curv(a):
    y, x = np.mgrid[-1:2, -1:2]
    A = np.stack([np.ones(9), x.ravel(), y.ravel(), x.ravel() ** 2, y.ravel() ** 2], axis=1)
    w = sliding_window_view(a, (3, 3)).reshape(-1, 9)
    coef, *_ = np.linalg.lstsq(A, w.T, rcond=None)       # (5, n): c, p0, p1, p2, p3
    return np.mean(np.abs(coef[1:]).sum(axis=0))


def _helm(a, local_size=5):
    r = local_size // 2
    u = _valid(ndimage.uniform_filter(a, local_size), r)
    i = _valid(a, r)
    out = np.ones_like(u)
    for idx in np.ndindex(u.shape):
        if i[idx] > 0 and u[idx] > 0:
            out[idx] = u[idx] / i[idx] if u[idx] > i[idx] else i[idx] / u[idx]
    return np.mean(out)


def _sfil(a, sigma=1.0, n_angles=8):
    gx, gy = _gauss_grad(a, sigma)
    t = 2 * np.pi * np.arange(n_angles) / n_angles
    resp = np.cos(t)[:, None, None] * gx + np.sin(t)[:, None, None] * gy
    return np.mean(resp.max(axis=0))


def _sfrq(a):
    return np.sqrt(np.mean(np.diff(a, axis=1) ** 2) + np.mean(np.diff(a, axis=0) ** 2))


def _vola(a):
    return np.mean(a[:, :-2] * a[:, 1:-1]) - np.mean(a[:, :-2] * a[:, 2:])


def _blocks(a, block):
    return sliding_window_view(a, (block, block)).reshape(-1, block, block)


def _dcte(a, block=8):
    vals = []
    for blk in _blocks(a, block):
        F = dctn(blk, norm="ortho")
        dc2 = F[0, 0] ** 2
        vals.append((np.sum(F ** 2) - dc2) / dc2 if dc2 > 0 else 0.0)
    return np.mean(vals)


def _dctr(a, block=8):
    vals = []
    for blk in _blocks(a, block):
        F = dctn(blk, norm="ortho")
        dc2 = F[0, 0] ** 2
        num = F[0, 1] ** 2 + F[0, 2] ** 2 + F[1, 0] ** 2 + F[1, 1] ** 2 + F[2, 0] ** 2
        vals.append(num / dc2 if dc2 > 0 else 0.0)
    return np.mean(vals)


def _dwt_level(a, h, g):
    def band(fr, fc):
        return signal.convolve2d(a, np.outer(fr, fc), mode="valid")[::2, ::2]
    return band(h, h), band(h, g), band(g, h), band(g, g)     # LL, LH, HL, HH


def _wavs(a, wavelet="haar"):
    h, g = wavelet_filters(wavelet)
    _, lh, hl, hh = _dwt_level(a, h, g)
    return np.mean(np.abs(lh) + np.abs(hl) + np.abs(hh))


def _wavv(a, wavelet="haar"):
    h, g = wavelet_filters(wavelet)
    _, lh, hl, hh = _dwt_level(a, h, g)
    return np.var(np.abs(lh)) + np.var(np.abs(hl)) + np.var(np.abs(hh))


def _wavr(a, wavelet="haar", levels=3):
    h, g = wavelet_filters(wavelet)
    high = 0.0
    for _ in range(levels):
        a, lh, hl, hh = _dwt_level(a, h, g)
        high += np.sum(lh ** 2) + np.sum(hl ** 2) + np.sum(hh ** 2)
    low = np.sum(a ** 2)
    return high / low if low > 0 else 0.0


REFERENCE = {
    "ACMO": _acmo, "BREN": _bren, "CONT": _cont, "CURV": _curv, "DCTE": _dcte, "DCTR": _dctr,
    "GDER": _gder, "GLLV": _gllv, "GLVA": _glva, "GLVN": _glvn, "GRAE": _grae, "GRAS": _gras,
    "GRAT": _grat, "HELM": _helm, "HISE": _hise, "HISR": _hisr, "LAPD": _lapd, "LAPE": _lape,
    "LAPM": _lapm, "LAPV": _lapv, "SFIL": _sfil, "SFRQ": _sfrq, "TENG": _teng, "TENV": _tenv,
    "VOLA": _vola, "WAVR": _wavr, "WAVS": _wavs, "WAVV": _wavv,
}


def reference_measure(code: str, image, **params) -> float:
    """Reference value of operator ``code`` on a whole image (registry defaults apply)."""
    fm = get(code)
    a = as_float_image(image)
    return float(REFERENCE[fm.code](a, **{**fm.defaults, **params}))


def reference_windows(code: str, image, centers, size: int = 15, **params) -> np.ndarray:
    """Reference values (K,) of K windows, one Python call per window."""
    fm = get(code)
    a = as_float_image(image)
    p = {**fm.defaults, **params}
    return np.array([REFERENCE[fm.code](w, **p) for w in window_stack(a, centers, size)])
