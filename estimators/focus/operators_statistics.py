"""Statistics-based focus measures: ACMO, GLVA, GLLV, GLVN, HISE, HISR.

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``. Variances are population variances (ddof = 0) throughout.
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

from ._common import (check_odd_size, local_variance_valid, mean2, need_size,
                      register_stack_operator, safe_ratio, var2)

__all__ = ["acmo", "glva", "gllv", "glvn", "hise", "hisr", "histogram_counts"]


def acmo(stack: np.ndarray) -> np.ndarray:
    """Absolute central moment: mean(|I - mean(I)|), gray levels.

    For an integer image this equals Shirvaikar's histogram form
    sum_k |k - mu| p(k) exactly; for a float image it is the same moment
    without quantising to 256 levels. (fmeasure.m converts to uint8 and
    then subtracts 255 * mean of the uint8 image, a unit slip.)
    """
    m = stack.mean(axis=(-2, -1), keepdims=True)
    return mean2(np.abs(stack - m))


def glva(stack: np.ndarray) -> np.ndarray:
    """Gray-level variance: population variance of I, gray levels^2.

    (fmeasure.m 2010 returns the standard deviation ``std2``: a monotone
    transform, same ranking.)
    """
    return var2(stack)


def gllv(stack: np.ndarray, local_size: int = 5) -> np.ndarray:
    """Gray-level local variance: variance over positions of the local variance.

    The local variance is taken in every ``local_size`` x ``local_size`` box
    wholly inside the image (valid), then its population variance over those
    boxes is returned (gray levels^4).

    The toolbox uses a 15 x 15 local window (its WSize) with symmetric
    padding; a 15 px window would then hold a single box, so the default
    here is 5 px. Pass ``local_size=15`` on whole frames for the toolbox's
    setting.
    """
    n = check_odd_size("local_size", local_size)
    need_size(stack, n, n, "GLLV", f"one {n}x{n} local window")
    return var2(local_variance_valid(stack, n))


def glvn(stack: np.ndarray, mean_power: float = 1.0) -> np.ndarray:
    """Normalised gray-level variance: var(I) / mean(I)^mean_power.

    Parameters
    ----------
    mean_power : float
        1 (default) is Santos et al.'s GLVN and the paper's local measure,
        in gray levels: it divides one power of a gain out of the variance,
        so GLVN(g I) = g GLVN(I) exactly. 2 gives the squared coefficient of
        variation var / mean^2, fully invariant to a gain (illumination,
        exposure), dimensionless.

    Images of mean 0 score 0. Meant for intensity images (mean > 0).
    """
    p = float(mean_power)
    if not np.isfinite(p) or p < 0:
        raise ConfigError("mean_power", mean_power, "must be a finite number >= 0")
    m = stack.mean(axis=(-2, -1))
    den = np.abs(m) ** p * np.sign(m) if p != 0 else np.ones_like(m)
    return safe_ratio(var2(stack), den)


def histogram_counts(stack: np.ndarray, bins: int, value_range=None) -> np.ndarray:
    """Per-image histograms of a stack in one call.

    Parameters
    ----------
    stack : (K, H, W) ndarray
    bins : int
        Number of equal bins.
    value_range : (lo, hi) or None
        Bin range shared by all images; ``None`` takes each image's own
        [min, max]. Values outside a given range saturate into the first/last
        bin (as a camera clips).

    Returns
    -------
    counts : (K, bins) ndarray of int
    """
    K = stack.shape[0]
    flat = stack.reshape(K, -1)
    if value_range is None:
        lo = flat.min(axis=1, keepdims=True)
        hi = flat.max(axis=1, keepdims=True)
    else:
        lo = np.full((K, 1), float(value_range[0]))
        hi = np.full((K, 1), float(value_range[1]))
    span = hi - lo
    scale = np.divide(bins, span, out=np.zeros_like(span), where=span > 0)
    idx = np.floor((flat - lo) * scale).astype(np.int64)
    np.clip(idx, 0, bins - 1, out=idx)
    idx += (np.arange(K) * bins)[:, None]
    return np.bincount(idx.ravel(), minlength=K * bins).reshape(K, bins)


def hise(stack: np.ndarray, bins: int = 256, value_range=None) -> np.ndarray:
    """Histogram entropy: -sum_k p_k log2 p_k over ``bins`` equal bins, bits.

    Parameters
    ----------
    bins : int
        Number of bins (256, as Matlab's ``entropy`` on uint8).
    value_range : (lo, hi) or None
        ``None`` (default): each image's own [min, max], which makes HISE
        invariant to gain and offset but also means it measures the *shape*
        of the histogram, not its spread: blur first makes the histogram of a
        texture Gaussian-like (entropy drops), after which it barely changes.
        A fixed range, e.g. ``(0, 255)`` for 8-bit frames (what fmeasure.m
        gets from ``entropy``), makes it fall steadily with blur as the
        histogram narrows.

    Notes
    -----
    The direction depends on the scene, so HISE is registered with
    ``sharper_is_higher=False``, the behaviour on brightfield frames of the
    gear: flat background and object with thin edges. Defocus spreads each
    edge over many intermediate gray levels and the entropy *rises* (checked
    in the tests on 15 px windows around edges, until the blurred edge fills
    the window, sigma ~ 2 px, where it plateaus; a natural image crop and
    sparse bright spots behave the same). On a fine texture with a fixed
    ``value_range`` the histogram narrows with blur and entropy *falls*;
    with the per-image range it first falls, then rises. Check on your own
    frames before relying on it.
    """
    b = int(bins)
    if b != bins or b < 2:
        raise ConfigError("bins", bins, "must be an integer >= 2")
    if value_range is not None:
        lo, hi = (float(x) for x in value_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ConfigError("value_range", value_range, "must be finite (lo, hi) with hi > lo")
    counts = histogram_counts(stack, b, value_range)
    p = counts / counts.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * np.log2(np.where(p > 0, p, 1.0)), 0.0)
    return -terms.sum(axis=1)


def hisr(stack: np.ndarray) -> np.ndarray:
    """Histogram range: max(I) - min(I), gray levels."""
    return stack.max(axis=(-2, -1)) - stack.min(axis=(-2, -1))


_PERTUZ = "Pertuz, Puig, Garcia, Pattern Recognition 46 (2013) 1415-1432"

register_stack_operator(
    "ACMO", "Absolute central moment", acmo, family="statistics",
    reference="Shirvaikar, Proc. IEEE SSST 2004, 380-384; " + _PERTUZ + " (ACMO). "
              "Exact mean |I - mean I| (no uint8 quantisation, no 255 * mean slip).")
register_stack_operator(
    "GLVA", "Gray-level variance", glva, family="statistics",
    reference="Krotkov, IJCV 1 (1987); " + _PERTUZ + " (GLVA). Population variance "
              "(fmeasure.m 2010 returns std2).")
register_stack_operator(
    "GLLV", "Gray-level local variance", gllv, family="statistics",
    reference="Pech-Pacheco et al., ICPR 2000; " + _PERTUZ + " (GLLV). Variance of the "
              "valid local variance; local_size 5 px (toolbox: 15).",
    defaults={"local_size": 5})
register_stack_operator(
    "GLVN", "Gray-level normalised variance", glvn, family="statistics",
    reference="Santos et al., J. Microscopy 188 (1997) 264-272; " + _PERTUZ + " (GLVN): "
              "var(I)/mean(I) (mean_power=1; 2 makes it gain-invariant). The paper's local measure "
              "(Sec. II-D).",
    defaults={"mean_power": 1.0})
register_stack_operator(
    "HISE", "Histogram entropy", hise, family="statistics",
    reference="Krotkov, IJCV 1 (1987); Firestone et al., Cytometry 12 (1991); " + _PERTUZ +
              " (HISE). Entropy in bits; per-image [min, max] bins by default. Lower when sharper on "
              "edge scenes (gear on background); scene-dependent (see docstring).",
    defaults={"bins": 256, "value_range": None}, sharper_is_higher=False)
register_stack_operator(
    "HISR", "Histogram range", hisr, family="statistics",
    reference="Firestone et al., Cytometry 12 (1991) 195-206; " + _PERTUZ + " (HISR): max - min.")
