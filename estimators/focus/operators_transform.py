"""Transform-based focus measures: DCTE, DCTR (DCT) and WAVS, WAVV, WAVR (wavelet).

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``. DCT blocks and wavelet filters are used only where they lie wholly
inside the image (valid); no padding.
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from scenes.errors import ConfigError

from ._common import (dct_basis, dwt2_valid_level, filter2d_valid_cv2, is_large, local_mean_var_valid,
                      mean2, need_size, register_stack_operator, var2, wavelet_filters)

__all__ = ["dcte", "dctr", "wavs", "wavv", "wavr", "dwt2_valid"]


def _check_block(block) -> int:
    b = int(block)
    if b != block or b < 2:
        raise ConfigError("block", block, "DCT block size must be an integer >= 2")
    return b


def dcte(stack: np.ndarray, block: int = 8) -> np.ndarray:
    """DCT energy ratio (Shen & Chen): mean over blocks of AC energy / DC energy.

    For every ``block`` x ``block`` block wholly inside the image (sliding,
    all positions, as fmeasure.m's ``nlfilter`` but without its zero
    padding), with orthonormal 2-D DCT-II coefficients F:
    ratio = (sum F^2 - F00^2) / F00^2. By Parseval, sum F^2 = sum x^2 and
    F00 = sum(x) / block, so ratio = local variance / local mean^2 - exactly
    the DCT quantity, computed with box sums (checked against
    ``scipy.fft.dctn`` in the tests). Blocks of mean 0 score 0. Dimensionless,
    invariant to a gain.
    """
    b = _check_block(block)
    need_size(stack, b, b, "DCTE", f"one {b}x{b} DCT block")
    mean, var = local_mean_var_valid(stack, b)
    m2 = mean * mean
    ratio = np.divide(var, m2, out=np.zeros_like(var), where=m2 > 0)
    return mean2(ratio)


# (row frequency p, column frequency q) of Lee et al.'s reduced set
_DCTR_COEFFS = ((0, 1), (0, 2), (1, 0), (1, 1), (2, 0))


def dctr(stack: np.ndarray, block: int = 8) -> np.ndarray:
    """DCT reduced energy ratio (Lee et al.): mean over blocks of
    (F01^2 + F02^2 + F10^2 + F11^2 + F20^2) / F00^2.

    F are the orthonormal 2-D DCT-II coefficients of every ``block`` x
    ``block`` block wholly inside the image (sliding), computed separably:
    only the 3 x 3 low-frequency corner is formed. Blocks with F00 = 0 score
    0. Dimensionless, invariant to a gain.
    """
    b = _check_block(block)
    need_size(stack, b, b, "DCTR", f"one {b}x{b} DCT block")
    C = dct_basis(b)[:3]                                     # (3, b) frequencies 0..2
    if is_large(stack):
        # separable valid correlations, one per needed (p, q): 3 row + 6 column passes
        F = {}
        for q in range(3):
            rows = filter2d_valid_cv2(stack, C[q][None, :], crop=False)   # junk in the last b-1 cols
            for p in range(3 - q):
                F[p, q] = filter2d_valid_cv2(rows, C[p][:, None], crop=False)[
                    ..., :stack.shape[-2] - b + 1, :stack.shape[-1] - b + 1]
        num = sum(F[pq] ** 2 for pq in _DCTR_COEFFS)
        dc2 = F[0, 0] ** 2
    else:
        rows = sliding_window_view(stack, b, axis=-1) @ C.T      # (K, H, W', 3): column freq q
        win = sliding_window_view(rows, b, axis=-3)              # (K, H', W', 3, b)
        F = np.einsum("khwqm,pm->khwpq", win, C)                 # (K, H', W', 3 (p), 3 (q))
        num = sum(F[..., p, q] ** 2 for p, q in _DCTR_COEFFS)
        dc2 = F[..., 0, 0] ** 2
    ratio = np.divide(num, dc2, out=np.zeros_like(num), where=dc2 > 0)
    return mean2(ratio)


def dwt2_valid(stack: np.ndarray, wavelet: str = "haar", levels: int = 1, code: str = "WAV"):
    """Multi-level separable 2-D DWT without extension (valid), stride 2.

    Parameters
    ----------
    stack : (K, H, W) ndarray
    wavelet : str
        ``'haar'`` or ``'dbN'`` (N = 1..10, filters built in numpy).
    levels : int
        Number of decomposition levels (>= 1).

    Returns
    -------
    approx : (K, h, w) ndarray
        Approximation (LL) at the last level.
    details : list of (LH, HL, HH) tuples, level 1 first
    """
    n_lev = int(levels)
    if n_lev != levels or n_lev < 1:
        raise ConfigError("levels", levels, "must be an integer >= 1")
    h, g = wavelet_filters(wavelet)
    L = h.size
    size = L
    for _ in range(n_lev - 1):                               # smallest input giving one coeff at the last level
        size = 2 * size + L - 2
    need_size(stack, size, size, code, f"{n_lev} level(s) of the {L}-tap {wavelet} wavelet")
    a = stack
    details = []
    for _ in range(n_lev):
        a, lh, hl, hh = dwt2_valid_level(a, h, g)
        details.append((lh, hl, hh))
    return a, details


def wavs(stack: np.ndarray, wavelet: str = "haar") -> np.ndarray:
    """Sum of wavelet coefficients (Yang & Nelson): mean(|LH| + |HL| + |HH|) at level 1.

    Means over the level-1 coefficient grid of the valid DWT. Yang & Nelson
    use the coefficients themselves; fmeasure.m reconstructs each subband to
    full size (``wrcoef2``) with db6 and symmetric extension. Haar by
    default so that a 15 px window gives 7 x 7 coefficients (db6 needs 12 px
    and gives 2 x 2).
    """
    _, ((lh, hl, hh),) = dwt2_valid(stack, wavelet, 1, "WAVS")
    return mean2(np.abs(lh) + np.abs(hl) + np.abs(hh))


def wavv(stack: np.ndarray, wavelet: str = "haar") -> np.ndarray:
    """Variance of wavelet coefficients (Yang & Nelson): var|LH| + var|HL| + var|HH| at level 1.

    Population variances of the absolute level-1 detail coefficients (valid
    DWT). fmeasure.m adds std2 (not variance) for two of the three bands, a
    slip.
    """
    _, ((lh, hl, hh),) = dwt2_valid(stack, wavelet, 1, "WAVV")
    return var2(np.abs(lh)) + var2(np.abs(hl)) + var2(np.abs(hh))


def wavr(stack: np.ndarray, wavelet: str = "haar", levels: int = 3) -> np.ndarray:
    """Ratio of wavelet coefficients (Xie et al.): detail energy / approximation energy.

    ``sum_levels sum (LH^2 + HL^2 + HH^2) / sum LL_last^2`` over the valid
    DWT with ``levels`` levels (energies, i.e. sums over each band's grid).
    Dimensionless and invariant to a gain; 0 if the approximation is 0.
    fmeasure.m divides a mean of squares by a mean of absolute values of
    reconstructed approximations (not dimensionless). Three Haar levels fit
    a 15 px window (one level-3 coefficient).
    """
    a, details = dwt2_valid(stack, wavelet, levels, "WAVR")
    high = sum((lh * lh).sum(axis=(-2, -1)) + (hl * hl).sum(axis=(-2, -1))
               + (hh * hh).sum(axis=(-2, -1)) for lh, hl, hh in details)
    low = (a * a).sum(axis=(-2, -1))
    return np.divide(high, low, out=np.zeros_like(high), where=low > 0)


_PERTUZ = "Pertuz, Puig, Garcia, Pattern Recognition 46 (2013) 1415-1432"

register_stack_operator(
    "DCTE", "DCT energy ratio", dcte, family="transform",
    reference="Shen & Chen, Proc. SPIE 6069 (2006); " + _PERTUZ + " (DCTE). Sliding valid 8x8 "
              "blocks; AC/DC energy via Parseval (= local var / local mean^2).",
    defaults={"block": 8})
register_stack_operator(
    "DCTR", "DCT reduced energy ratio", dctr, family="transform",
    reference="Lee, Kumar, Kim, Kim, IEEE Trans. Circ. Syst. Video Technol. 19 (2009); " + _PERTUZ +
              " (DCTR). Sliding valid 8x8 blocks, orthonormal DCT-II.",
    defaults={"block": 8})
register_stack_operator(
    "WAVS", "Sum of wavelet coefficients", wavs, family="transform",
    reference="Yang & Nelson, IROS 2003; " + _PERTUZ + " (WAVS). Level-1 valid DWT coefficients, "
              "Haar by default (toolbox: db6 reconstructions).",
    defaults={"wavelet": "haar"})
register_stack_operator(
    "WAVV", "Variance of wavelet coefficients", wavv, family="transform",
    reference="Yang & Nelson, IROS 2003; " + _PERTUZ + " (WAVV). Variances of |level-1 details|, "
              "Haar by default.",
    defaults={"wavelet": "haar"})
register_stack_operator(
    "WAVR", "Ratio of wavelet coefficients", wavr, family="transform",
    reference="Xie, Rong, Sun, IROS 2006; " + _PERTUZ + " (WAVR). Detail / approximation energy "
              "over 3 Haar levels, valid DWT.",
    defaults={"wavelet": "haar", "levels": 3})
