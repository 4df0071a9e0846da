"""Gradient-based focus measures: GDER, GRAE, GRAS, GRAT, TENG, TENV.

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``; see :mod:`estimators.focus._common` for the border rule.
Differences are taken in float64, so integer frames never clip (the
toolbox's uint8 arithmetic does). One exception, for speed: GDER on an
image with a side above 96 px (a frame or a frame's region) filters in
float32 (see :func:`gder`); its value agrees with the float64 definition
to float32 rounding (~1e-7 relative).
"""
from __future__ import annotations

import threading
from functools import lru_cache

import cv2
import numpy as np

from ._common import check_positive, mean2, need_size, register_stack_operator, sobel_valid, var2

__all__ = ["gaussian_kernels", "gaussian_gradient", "gder", "gder_frame", "grae", "gras", "grat", "teng", "tenv"]


def gaussian_kernels(sigma: float):
    """1-D Gaussian and Gaussian-derivative *correlation* taps, truncated at 4 sigma.

    Returns
    -------
    g, dg : (2r+1,) ndarrays, r = int(4 sigma + 0.5)
        ``g = exp(-x^2 / 2 sigma^2) / sum``; ``dg`` = the correlation taps of
        convolving with dG/dx = -x / sigma^2 g (i.e. +x / sigma^2 g), exactly
        the kernels of ``scipy.ndimage.gaussian_filter(order=1)``. Not
        renormalised by the ~0 sum of the derivative (the toolbox's slip).
    """
    sigma = check_positive("sigma", sigma)
    r = int(4.0 * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=float)
    g = np.exp(-0.5 * x * x / (sigma * sigma))
    g /= g.sum()
    return g, x / (sigma * sigma) * g


@lru_cache(maxsize=64)
def _replicate_filter_matrix(n: int, sigma: float, derivative: bool) -> np.ndarray:
    """(n, n) matrix M of 1-D correlation with replicate border: y = M @ x."""
    g, dg = gaussian_kernels(sigma)
    w = dg if derivative else g
    r = w.size // 2
    i = np.arange(n)[:, None]
    j = np.clip(i + np.arange(-r, r + 1)[None, :], 0, n - 1)
    M = np.zeros((n, n))
    np.add.at(M, (np.broadcast_to(i, j.shape), j), np.broadcast_to(w, j.shape))
    M.setflags(write=False)
    return M


_MATRIX_MAX_SIDE = 96      # up to here the dense (n, n) filter matrices beat a filter call


def gaussian_gradient(stack: np.ndarray, sigma: float):
    """Gaussian-derivative responses (Ix, Iy) of each image, replicate border.

    Parameters
    ----------
    stack : (K, H, W) ndarray
    sigma : float
        Gaussian standard deviation, px (kernel truncated at 4 sigma).

    Returns
    -------
    gx, gy : (K, H, W) ndarrays
        Convolution with dG/dx (along columns, u) and dG/dy (along rows, v) of
        the normalised Gaussian of paper eq. (3): the sampled analytic
        derivative, *not* renormalised by its own sum (that sum is ~0; the
        toolbox divides by it). Border: replicate ('nearest'), each image on
        its own.

    Notes
    -----
    Two exact implementations of the same linear filter: windows up to
    96 px are filtered as ``S_H @ X @ D_W^T`` with dense (n, n) filter
    matrices that fold the replicate border in (one batched matmul for the
    whole stack); larger images use ``cv2.sepFilter2D`` (BORDER_REPLICATE).
    They agree with ``scipy.ndimage.gaussian_filter(order=1, mode='nearest')``
    to rounding.
    """
    sigma = check_positive("sigma", sigma)
    H, W = stack.shape[-2:]
    if max(H, W) <= _MATRIX_MAX_SIDE:
        SH = _replicate_filter_matrix(H, sigma, False)
        DH = _replicate_filter_matrix(H, sigma, True)
        SW = _replicate_filter_matrix(W, sigma, False)
        DW = _replicate_filter_matrix(W, sigma, True)
        gx = SH @ stack @ DW.T
        gy = DH @ stack @ SW.T
        return gx, gy
    g, dg = gaussian_kernels(sigma)
    gx = np.empty(stack.shape)
    gy = np.empty(stack.shape)
    for k in range(stack.shape[0]):
        img = np.ascontiguousarray(stack[k])
        gx[k] = cv2.sepFilter2D(img, cv2.CV_64F, dg, g, borderType=cv2.BORDER_REPLICATE)
        gy[k] = cv2.sepFilter2D(img, cv2.CV_64F, g, dg, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


@lru_cache(maxsize=16)
def _gaussian_kernels32(sigma: float):
    """:func:`gaussian_kernels` rounded to float32 (read-only, cached per sigma)."""
    g, dg = gaussian_kernels(sigma)
    g32, dg32 = g.astype(np.float32), dg.astype(np.float32)
    g32.setflags(write=False)
    dg32.setflags(write=False)
    return g32, dg32


class _FrameBuffers(threading.local):
    """Per-thread float32 work arrays of the frame path of GDER, cached by image shape.

    Each thread gets its own dictionary (``threading.local``), so concurrent
    calls from several threads never share a buffer; within a thread a call
    finishes with its buffers before the next one starts. The last
    ``_MAX_SHAPES`` shapes are kept (a 640 x 480 frame: 3 x 1.2 MB).
    """

    def __init__(self):
        self.by_shape: dict = {}

    def get(self, shape):
        bufs = self.by_shape.pop(shape, None)
        if bufs is None:
            bufs = tuple(np.empty(shape, dtype=np.float32) for _ in range(3))
            while len(self.by_shape) >= _MAX_SHAPES:
                self.by_shape.pop(next(iter(self.by_shape)))
        self.by_shape[shape] = bufs                 # most recently used last
        return bufs


_MAX_SHAPES = 4
_BUFFERS = _FrameBuffers()
_F32_EXACT_INTS = (np.bool_, np.uint8, np.int8, np.uint16, np.int16)   # exact in float32 and below 2^24
_F32_SAFE = (1e-30, 1e30)       # float32 path only for intensity spreads in this range


def _centre(image: np.ndarray):
    """Offset c subtracted before the float32 cast, or None where float32 is unsafe.

    GDER does not depend on an intensity offset (the derivative kernels
    sum to 0; the replicate border adds no data), but float32 rounding
    does: an intensity of 2000 is stored to ~1e-4, which is no longer small
    against the gradients of a defocused frame. The offset is taken from an
    every-8th-pixel subsample (converted to float64 first, so an integer
    frame and its float64 copy give the same c): its mean rounded to a
    multiple of 2^floor(log2(spread)), spread = max - min of the subsample.
    For integer data (spread >= 1) c is therefore an integer and the
    centred values are exact in float32.
    """
    sub = np.asarray(image[::8, ::8], dtype=np.float64)
    lo, hi = float(sub.min()), float(sub.max())
    spread = hi - lo
    if not np.isfinite(spread):
        return None
    if spread == 0.0:
        return lo if lo == 0.0 or _F32_SAFE[0] <= abs(lo) <= _F32_SAFE[1] else None
    if not (_F32_SAFE[0] <= spread <= _F32_SAFE[1] and max(abs(lo), abs(hi)) <= _F32_SAFE[1]):
        return None
    step = 2.0 ** np.floor(np.log2(spread))
    return float(step * np.round(float(sub.mean()) / step))


def _gder_large(image: np.ndarray, sigma: float) -> float:
    """GDER of one 2-D image (any real dtype) by float32 separable filters.

    Returns NaN when the image holds NaN or infinite values (the caller
    raises); falls back to the float64 filters where float32 could
    overflow or underflow (intensity spreads outside 1e-30 .. 1e30).
    """
    c = _centre(image)
    if c is not None:
        g32, dg32 = _gaussian_kernels32(sigma)
        src, gx, gy = _BUFFERS.get(image.shape)
        if image.dtype.type in _F32_EXACT_INTS:
            np.subtract(image, np.float32(c), out=src, dtype=np.float32, casting="unsafe")
        else:
            with np.errstate(over="ignore"):        # beyond float32: inf, caught below
                np.subtract(image, c, out=src, dtype=np.float64, casting="unsafe")
        cv2.sepFilter2D(src, cv2.CV_32F, dg32, g32, dst=gx, borderType=cv2.BORDER_REPLICATE)
        cv2.sepFilter2D(src, cv2.CV_32F, g32, dg32, dst=gy, borderType=cv2.BORDER_REPLICATE)
        # NORM_L2SQR of float32 data accumulates in double
        v = (cv2.norm(gx, cv2.NORM_L2SQR) + cv2.norm(gy, cv2.NORM_L2SQR)) / image.size
        if np.isfinite(v):
            return float(v)
    a = np.asarray(image, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        return float("nan")
    gx, gy = gaussian_gradient(a[None], sigma)
    return float(mean2(gx * gx + gy * gy)[0])


def gder(stack: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """Gaussian derivative, paper eq. (3), per pixel: mean((I*Gx)^2 + (I*Gy)^2).

    The paper writes a sum; the mean (sum / number of pixels) keeps values of
    windows of different sizes comparable and is otherwise the same.
    Replicate border. Toolbox default sigma = 7/2.5 (2010) or 7/3 (2016) for
    WSize 15; ours is 1 px, matched to 15 px windows.

    Images with both sides up to 96 px (windows) are filtered in float64
    (dense filter matrices, see :func:`gaussian_gradient`). Larger images
    (frames, regions) are filtered in float32 with ``cv2.sepFilter2D``,
    the same taps (truncated at 4 sigma) rounded to float32, after
    subtracting an intensity offset (exact for 8/16-bit integer frames), the
    squares summed in float64 (``cv2.norm``): the value agrees with the
    float64 definition to float32 rounding (~1e-7 relative) and costs about
    a fifth. Single-image, region and batched forms run the same code on
    each image, so they agree to the bit. The float32 work arrays are
    cached per image shape and per thread (``threading.local``), so calls
    from several threads are safe.
    """
    sigma = check_positive("sigma", sigma)
    H, W = stack.shape[-2:]
    if max(H, W) > _MATRIX_MAX_SIDE:
        return np.array([_gder_large(img, sigma) for img in stack])
    gx, gy = gaussian_gradient(stack, sigma)
    return mean2(gx * gx + gy * gy)


def gder_frame(image: np.ndarray, sigma: float = 1.0) -> float:
    """GDER of one checked, *unconverted* 2-D image (registry fast path).

    The same value as ``gder(image.astype(float64)[None], sigma)[0]``
    without the float64 copy of a frame; NaN (for the registry to raise)
    when the image holds NaN or infinite values.
    """
    sigma = check_positive("sigma", sigma)
    if max(image.shape) > _MATRIX_MAX_SIDE:
        return _gder_large(image, sigma)
    a = np.asarray(image, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        return float("nan")
    return float(gder(a[None], sigma)[0])


def _forward_diffs(stack: np.ndarray, code: str):
    need_size(stack, 2, 2, code, "forward differences")
    base = stack[..., :-1, :-1]
    ix = stack[..., :-1, 1:] - base
    iy = stack[..., 1:, :-1] - base
    return ix, iy


def grae(stack: np.ndarray) -> np.ndarray:
    """Energy of gradient: mean(Ix^2 + Iy^2), forward differences.

    Ix = I(r, c+1) - I(r, c), Iy = I(r+1, c) - I(r, c) on the common
    (H-1) x (W-1) region. The toolbox leaves raw intensities in the last
    row/column of Ix, Iy; we do not.
    """
    ix, iy = _forward_diffs(stack, "GRAE")
    return mean2(ix * ix + iy * iy)


def grat(stack: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """Thresholded absolute gradient: mean of G = max(|Ix|, |Iy|) over pixels with G > threshold.

    Forward differences on the common (H-1) x (W-1) region. With
    ``threshold`` = 0 (the toolbox default) this is the mean of the non-zero
    gradients; an image with no gradient above the threshold scores 0.
    Gray levels, same unit as the image.
    """
    t = float(threshold)
    if not np.isfinite(t) or t < 0:
        from scenes.errors import ConfigError
        raise ConfigError("threshold", threshold, "must be a finite number >= 0")
    ix, iy = _forward_diffs(stack, "GRAT")
    g = np.maximum(np.abs(ix), np.abs(iy))
    keep = g > t
    n = keep.sum(axis=(-2, -1))
    s = np.where(keep, g, 0.0).sum(axis=(-2, -1))
    out = np.zeros(stack.shape[0])
    np.divide(s, n, out=out, where=n > 0)
    return out


def gras(stack: np.ndarray) -> np.ndarray:
    """Squared gradient: mean(Ix^2), horizontal forward differences only (Eskicioglu & Fisher).

    Ix = I(r, c+1) - I(r, c) over (H, W-1).
    """
    need_size(stack, 1, 2, "GRAS", "a horizontal difference")
    ix = np.diff(stack, axis=-1)
    return mean2(ix * ix)


def teng(stack: np.ndarray) -> np.ndarray:
    """Tenengrad: mean(Gx^2 + Gy^2) of the 3x3 Sobel responses, valid region (H-2) x (W-2)."""
    need_size(stack, 3, 3, "TENG", "a 3x3 Sobel stencil")
    gx, gy = sobel_valid(stack)
    return mean2(gx * gx + gy * gy)


def tenv(stack: np.ndarray) -> np.ndarray:
    """Tenengrad variance: population variance of Gx^2 + Gy^2 (Sobel), valid region."""
    need_size(stack, 3, 3, "TENV", "a 3x3 Sobel stencil")
    gx, gy = sobel_valid(stack)
    return var2(gx * gx + gy * gy)


_PERTUZ = "Pertuz, Puig, Garcia, Pattern Recognition 46 (2013) 1415-1432"

register_stack_operator(
    "GDER", "Gaussian derivative (paper eq. 3)", gder, family="gradient",
    reference="Geusebroek et al., Cytometry 39 (2000) 1-9; paper eq. (3); " + _PERTUZ + " (GDER). "
              "Analytic Gaussian-derivative kernels (not divided by their ~0 sum as in fmeasure.m); "
              "replicate border.",
    defaults={"sigma": 1.0}, frame=gder_frame)
register_stack_operator(
    "GRAE", "Energy of gradient", grae, family="gradient",
    reference="Subbarao, Choi, Nikzad, Opt. Eng. 32 (1993) 2824-2836; " + _PERTUZ + " (GRAE). "
              "Valid forward differences (fmeasure.m keeps raw intensities in the last row/column).")
register_stack_operator(
    "GRAT", "Thresholded absolute gradient", grat, family="gradient",
    reference="Santos et al., J. Microscopy 188 (1997) 264-272; " + _PERTUZ + " (GRAT). "
              "Mean of max(|Ix|,|Iy|) over pixels above the threshold; valid forward differences.",
    defaults={"threshold": 0.0})
register_stack_operator(
    "GRAS", "Squared gradient", gras, family="gradient",
    reference="Eskicioglu & Fisher, IEEE Trans. Commun. 43 (1995) 2959-2965; " + _PERTUZ + " (GRAS). "
              "Horizontal forward differences, valid.")
register_stack_operator(
    "TENG", "Tenengrad", teng, family="gradient",
    reference="Krotkov, IJCV 1 (1987) 223-237; Tenenbaum 1970; " + _PERTUZ + " (TENG). "
              "3x3 Sobel, valid region (fmeasure.m: replicate padding).")
register_stack_operator(
    "TENV", "Tenengrad variance", tenv, family="gradient",
    reference="Pech-Pacheco et al., ICPR 2000, 314-317; " + _PERTUZ + " (TENV). "
              "Population variance of the Sobel gradient energy, valid region.")
