"""Focus-measure operators (Pertuz et al. 2013 codes)."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .registry import FocusMeasure, register

# ---------------------------------------------------------------- statistics

def _glvn(a: np.ndarray) -> float:
    m = a.mean()
    if m == 0:
        return 0.0
    return float(a.var() / m)


def _glvn_batched(stack: np.ndarray) -> np.ndarray:
    m = stack.mean(axis=(1, 2))
    v = stack.var(axis=(1, 2))
    out = np.zeros_like(m)
    nz = m != 0
    out[nz] = v[nz] / m[nz]
    return out


register(FocusMeasure(
    "GLVN", "Gray-level normalised variance", _glvn, _glvn_batched,
    reference="Santos et al., J. Microscopy 188 (1997); Pertuz et al. 2013 (GLVN): var(I)/mean(I)",
))

# ---------------------------------------------------------------- derivatives

def _gaussian_derivative_kernels(sigma: float):
    """Gx, Gy of paper eq. (3): exact derivatives of the normalised Gaussian.

    The kernel is *not* renormalised by its sum (which is ~0 for a derivative
    kernel: the toolbox's slip); it is the sampled analytic derivative.
    """
    r = int(np.ceil(3 * sigma))
    x = np.arange(-r, r + 1, dtype=float)
    X, Y = np.meshgrid(x, x)
    G = np.exp(-(X ** 2 + Y ** 2) / (2 * sigma ** 2)) / (2 * np.pi * sigma ** 2)
    return -X / sigma ** 2 * G, -Y / sigma ** 2 * G


def _gder(a: np.ndarray, sigma: float = 1.0) -> float:
    """Paper eq. (3): sum of (I * Gx)^2 + (I * Gy)^2, normalised per pixel."""
    gx = ndimage.gaussian_filter(a, sigma, order=(0, 1), mode="nearest")
    gy = ndimage.gaussian_filter(a, sigma, order=(1, 0), mode="nearest")
    return float(np.mean(gx * gx + gy * gy))


def _gder_batched(stack: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    gx = ndimage.gaussian_filter(stack, (0, sigma, sigma), order=(0, 0, 1), mode="nearest")
    gy = ndimage.gaussian_filter(stack, (0, sigma, sigma), order=(0, 1, 0), mode="nearest")
    return np.mean(gx * gx + gy * gy, axis=(1, 2))


register(FocusMeasure(
    "GDER", "Gaussian derivative (paper eq. 3)", _gder, _gder_batched,
    reference="Geusebroek et al., Cytometry 39 (2000); paper eq. (3); Pertuz et al. 2013 (GDER). "
              "Mean over pixels of (I*Gx)^2 + (I*Gy)^2 with analytic Gaussian derivatives.",
    defaults={"sigma": 1.0},
))
