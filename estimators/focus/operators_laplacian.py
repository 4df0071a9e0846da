"""Laplacian-based focus measures: LAPE, LAPM, LAPV, LAPD.

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``. All stencils are 3 x 3 and evaluated on the valid region
(H-2) x (W-2): no padding (the toolbox uses replicate padding).
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

from ._common import corr3_valid, mean2, need_size, register_stack_operator, var2

__all__ = ["laplacian_kernel", "lape", "lapm", "lapv", "lapd"]


def laplacian_kernel(alpha: float = 0.2) -> np.ndarray:
    """3 x 3 Laplacian of Matlab's ``fspecial('laplacian', alpha)``.

    ``4/(alpha+1) * [[a/4, (1-a)/4, a/4], [(1-a)/4, -1, (1-a)/4], [a/4, (1-a)/4, a/4]]``;
    alpha in [0, 1] sets the weight of the diagonal neighbours (0: the
    5-point Laplacian). Its weights sum to 0.
    """
    a = float(alpha)
    if not (0.0 <= a <= 1.0):
        raise ConfigError("alpha", alpha, "Laplacian shape must be in [0, 1]")
    d, e = a / 4.0, (1.0 - a) / 4.0
    return 4.0 / (a + 1.0) * np.array([[d, e, d], [e, -1.0, e], [d, e, d]])


def lape(stack: np.ndarray, alpha: float = 0.2) -> np.ndarray:
    """Energy of Laplacian: mean((I * L)^2), L = :func:`laplacian_kernel` (alpha), valid region."""
    k = laplacian_kernel(alpha)
    need_size(stack, 3, 3, "LAPE", "a 3x3 Laplacian")
    lap = corr3_valid(stack, k)
    return mean2(lap * lap)


def lapv(stack: np.ndarray, alpha: float = 0.2) -> np.ndarray:
    """Variance of Laplacian: population variance of I * L, valid region."""
    k = laplacian_kernel(alpha)
    need_size(stack, 3, 3, "LAPV", "a 3x3 Laplacian")
    return var2(corr3_valid(stack, k))


def _second_diffs(stack: np.ndarray):
    """|d2/dx2| and |d2/dy2| with the [-1 2 -1] stencil on the valid (H-2) x (W-2) region."""
    c = stack[..., 1:-1, 1:-1]
    lx = 2.0 * c - stack[..., 1:-1, :-2] - stack[..., 1:-1, 2:]
    ly = 2.0 * c - stack[..., :-2, 1:-1] - stack[..., 2:, 1:-1]
    return c, lx, ly


def lapm(stack: np.ndarray) -> np.ndarray:
    """Modified Laplacian (Nayar): mean(|I*[-1 2 -1]| + |I*[-1 2 -1]^T|), valid region."""
    need_size(stack, 3, 3, "LAPM", "a 3-px second difference")
    _, lx, ly = _second_diffs(stack)
    return mean2(np.abs(lx) + np.abs(ly))


def lapd(stack: np.ndarray) -> np.ndarray:
    """Diagonal Laplacian (Thelen): LAPM plus the two diagonal second differences / sqrt(2).

    mean(|Lx| + |Ly| + |L45| + |L135|), L45 = (2 I(r,c) - I(r-1,c+1) - I(r+1,c-1)) / sqrt(2),
    L135 likewise on the other diagonal; valid region.
    """
    need_size(stack, 3, 3, "LAPD", "a 3x3 diagonal stencil")
    c, lx, ly = _second_diffs(stack)
    s2 = np.sqrt(2.0)
    l45 = (2.0 * c - stack[..., :-2, 2:] - stack[..., 2:, :-2]) / s2
    l135 = (2.0 * c - stack[..., :-2, :-2] - stack[..., 2:, 2:]) / s2
    return mean2(np.abs(lx) + np.abs(ly) + np.abs(l45) + np.abs(l135))


_PERTUZ = "Pertuz, Puig, Garcia, Pattern Recognition 46 (2013) 1415-1432"

register_stack_operator(
    "LAPE", "Energy of Laplacian", lape, family="laplacian",
    reference="Subbarao, Choi, Nikzad, Opt. Eng. 32 (1993); " + _PERTUZ + " (LAPE). "
              "fspecial('laplacian', 0.2) kernel, valid region.",
    defaults={"alpha": 0.2})
register_stack_operator(
    "LAPM", "Modified Laplacian", lapm, family="laplacian",
    reference="Nayar & Nakagawa, IEEE PAMI 16 (1994) 824-831; " + _PERTUZ + " (LAPM). Valid region.")
register_stack_operator(
    "LAPV", "Variance of Laplacian", lapv, family="laplacian",
    reference="Pech-Pacheco et al., ICPR 2000; " + _PERTUZ + " (LAPV). "
              "Population variance, fspecial('laplacian', 0.2) kernel, valid region.",
    defaults={"alpha": 0.2})
register_stack_operator(
    "LAPD", "Diagonal Laplacian", lapd, family="laplacian",
    reference="Thelen et al., IEEE Trans. Image Process. 18 (2009) 151-157; " + _PERTUZ + " (LAPD). "
              "Valid region.")
