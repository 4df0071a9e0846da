"""Gradient-based focus measures: GDER, GRAE, GRAS, GRAT, TENG, TENV.

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``; see :mod:`estimators.focus._common` for the border rule.
Differences are taken in float64, so integer frames never clip (the
toolbox's uint8 arithmetic does).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ._common import check_positive, mean2, need_size, register_stack_operator, sobel_valid, var2

__all__ = ["gaussian_gradient", "gder", "grae", "gras", "grat", "teng", "tenv"]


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
        toolbox divides by it).
    """
    sigma = check_positive("sigma", sigma)
    gx = ndimage.gaussian_filter(stack, (0, sigma, sigma), order=(0, 0, 1), mode="nearest")
    gy = ndimage.gaussian_filter(stack, (0, sigma, sigma), order=(0, 1, 0), mode="nearest")
    return gx, gy


def gder(stack: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """Gaussian derivative, paper eq. (3), per pixel: mean((I*Gx)^2 + (I*Gy)^2).

    The paper writes a sum; the mean (sum / number of pixels) keeps values of
    windows of different sizes comparable and is otherwise the same.
    Replicate border. Toolbox default sigma = 7/2.5 (2010) or 7/3 (2016) for
    WSize 15; ours is 1 px, matched to 15 px windows.
    """
    gx, gy = gaussian_gradient(stack, sigma)
    return mean2(gx * gx + gy * gy)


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
    defaults={"sigma": 1.0})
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
