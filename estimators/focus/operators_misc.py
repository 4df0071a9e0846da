"""Miscellaneous focus measures: BREN, CONT, CURV, HELM, SFIL, SFRQ, VOLA.

Each function scores a stack ``(K, H, W)`` of float64 images and returns
``(K,)``; see :mod:`estimators.focus._common` for the border rule.
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

from ._common import box_mean_valid, check_odd_size, mean2, need_size, register_stack_operator
from .operators_gradient import gaussian_gradient

__all__ = ["bren", "cont", "curv", "helm", "sfil", "sfrq", "vola"]


def bren(stack: np.ndarray) -> np.ndarray:
    """Brenner's measure: mean over pixels of max(DH^2, DV^2).

    DH = I(r, c+2) - I(r, c), DV = I(r+2, c) - I(r, c), on the common
    (H-2) x (W-2) region. fmeasure.m takes max(DH, DV) of the *signed*
    differences before squaring (a strong negative step is lost) and keeps
    zeros/raw values in the last two rows/columns; we take the larger square.
    """
    need_size(stack, 3, 3, "BREN", "a 2-px step in both directions")
    base = stack[..., :-2, :-2]
    dh = stack[..., :-2, 2:] - base
    dv = stack[..., 2:, :-2] - base
    return mean2(np.maximum(dh * dh, dv * dv))


def cont(stack: np.ndarray) -> np.ndarray:
    """Image contrast (Nanda): mean over interior pixels of sum_{8 neighbours} |I(n) - I(c)|.

    Valid region (H-2) x (W-2) (fmeasure.m's ``nlfilter`` pads with zeros).
    """
    need_size(stack, 3, 3, "CONT", "a 3x3 neighbourhood")
    H, W = stack.shape[-2:]
    # Each neighbour pair is one absolute difference D of 4 directions; a
    # centre's 8 terms are D at its forward and backward pairs, so the total
    # over the valid centres is 8 sums of D over shifted crops.
    I = stack
    total = np.zeros(stack.shape[0])
    d = np.abs(I[..., :, 1:] - I[..., :, :-1])             # (r, c)-(r, c+1)
    total += d[..., 1:H - 1, 1:W - 1].sum(axis=(-2, -1)) + d[..., 1:H - 1, 0:W - 2].sum(axis=(-2, -1))
    d = np.abs(I[..., 1:, :] - I[..., :-1, :])             # (r, c)-(r+1, c)
    total += d[..., 1:H - 1, 1:W - 1].sum(axis=(-2, -1)) + d[..., 0:H - 2, 1:W - 1].sum(axis=(-2, -1))
    d = np.abs(I[..., 1:, 1:] - I[..., :-1, :-1])          # (r, c)-(r+1, c+1)
    total += d[..., 1:H - 1, 1:W - 1].sum(axis=(-2, -1)) + d[..., 0:H - 2, 0:W - 2].sum(axis=(-2, -1))
    d = np.abs(I[..., 1:, :-1] - I[..., :-1, 1:])          # (r, c+1)-(r+1, c)
    total += d[..., 1:H - 1, 0:W - 2].sum(axis=(-2, -1)) + d[..., 0:H - 2, 1:W - 1].sum(axis=(-2, -1))
    return total / ((H - 2) * (W - 2))


def curv(stack: np.ndarray) -> np.ndarray:
    """Image curvature (Helmli & Scherer): mean(|p0| + |p1| + |p2| + |p3|).

    In each 3 x 3 neighbourhood the surface
    f = c + p0 x + p1 y + p2 x^2 + p3 y^2 is fitted by least squares
    (x = column offset, y = row offset in {-1, 0, 1}). With S = sum f,
    Sx = sum x f, Sy = sum y f, Sxx = sum x^2 f, Syy = sum y^2 f:
    p0 = Sx/6, p1 = Sy/6, p2 = Sxx/2 - S/3, p3 = Syy/2 - S/3.

    Deviations from fmeasure.m: its fit has no constant term c
    (p2 = 3/10 Sxx - 1/5 Syy), so a flat image of level c scores 1.2 c and
    the value follows the brightness more than the focus; it also uses Sxx
    twice in p3 and filters in uint8, clipping negative responses. Ours is
    invariant to an offset. Valid region (H-2) x (W-2).
    """
    need_size(stack, 3, 3, "CURV", "a 3x3 neighbourhood")
    v = stack[..., :-2, :] + stack[..., 1:-1, :] + stack[..., 2:, :]     # column 3-sums (H-2, W)
    h = stack[..., :, :-2] + stack[..., :, 1:-1] + stack[..., :, 2:]     # row 3-sums (H, W-2)
    left, mid, right = v[..., :, :-2], v[..., :, 1:-1], v[..., :, 2:]
    top, bottom = h[..., :-2, :], h[..., 2:, :]
    third = (left + mid + right) / 3.0
    out = mean2(np.abs(right - left)) / 6.0 + mean2(np.abs(bottom - top)) / 6.0
    out += mean2(np.abs(0.5 * (right + left) - third))
    out += mean2(np.abs(0.5 * (bottom + top) - third))
    return out


def helm(stack: np.ndarray, local_size: int = 5) -> np.ndarray:
    """Helmli's mean method: mean of R = max(U/I, I/U) >= 1.

    U is the mean of the ``local_size`` x ``local_size`` box centred on each
    pixel (valid: only pixels whose box lies inside the image). Pixels where
    I <= 0 or U <= 0 carry no ratio and count as R = 1 (fmeasure.m sets
    R = 1 for I = 0 but divides by U = 0). Meant for intensity images.
    Toolbox box: 15 px; default here 5 px so that a 15 px window holds
    11 x 11 ratios.
    """
    n = check_odd_size("local_size", local_size)
    need_size(stack, n, n, "HELM", f"one {n}x{n} mean box")
    u = box_mean_valid(stack, n)
    r = n // 2
    H, W = stack.shape[-2:]
    i = stack[..., r:H - r, r:W - r]
    ok = (i > 0) & (u > 0)
    ratio = np.ones_like(u)
    q = np.divide(u, i, out=np.ones_like(u), where=ok)
    np.maximum(q, np.divide(1.0, q, out=np.ones_like(q), where=ok), out=ratio, where=ok)
    return mean2(ratio)


def sfil(stack: np.ndarray, sigma: float = 1.0, n_angles: int = 8) -> np.ndarray:
    """Steerable filters (Minhas et al.): mean over pixels of max_theta (cos t Rx + sin t Ry).

    Rx, Ry are the Gaussian-derivative responses of :func:`gder`'s kernels
    (sigma px, replicate border); theta takes ``n_angles`` equally spaced
    directions from 0 (8: every 45 deg). fmeasure.m overwrites its 270 deg
    response with 315 deg and uses a kernel divided by its ~0 sum; we do
    neither. With many angles this tends to the mean gradient magnitude.
    """
    m = int(n_angles)
    if m != n_angles or m < 1:
        raise ConfigError("n_angles", n_angles, "must be an integer >= 1")
    gx, gy = gaussian_gradient(stack, sigma)
    if m % 2 == 0:
        # opposite directions give opposite responses: max over theta and
        # theta + pi is |cos t Rx + sin t Ry|, so half the angles suffice
        best = np.abs(gx)
        for k in range(1, m // 2):
            t = 2.0 * np.pi * k / m
            np.maximum(best, np.abs(np.cos(t) * gx + np.sin(t) * gy), out=best)
    else:
        best = gx.copy()                          # theta = 0
        for k in range(1, m):
            t = 2.0 * np.pi * k / m
            np.maximum(best, np.cos(t) * gx + np.sin(t) * gy, out=best)
    return mean2(best)


def sfrq(stack: np.ndarray) -> np.ndarray:
    """Spatial frequency (Eskicioglu & Fisher): sqrt(RF^2 + CF^2).

    RF^2 = mean of squared horizontal forward differences over (H, W-1),
    CF^2 = mean of squared vertical ones over (H-1, W). This is the
    published definition; fmeasure.m's whole-image branch instead returns
    mean(sqrt(Ix^2 + Iy^2)) with raw intensities on the border.
    """
    need_size(stack, 2, 2, "SFRQ", "forward differences")
    ix = np.diff(stack, axis=-1)
    iy = np.diff(stack, axis=-2)
    return np.sqrt(mean2(ix * ix) + mean2(iy * iy))


def vola(stack: np.ndarray) -> np.ndarray:
    """Vollath's F4 autocorrelation: mean(I(r,c) I(r,c+1)) - mean(I(r,c) I(r,c+2)), gray levels^2.

    Both means over columns c = 0..W-3 (valid). Vollath and Santos et al.
    shift along x (columns); fmeasure.m shifts along rows and keeps
    I^2 terms on the last rows.
    """
    need_size(stack, 1, 3, "VOLA", "a 2-px horizontal lag")
    a = stack[..., :, :-2]
    return mean2(a * (stack[..., :, 1:-1] - stack[..., :, 2:]))


_PERTUZ = "Pertuz, Puig, Garcia, Pattern Recognition 46 (2013) 1415-1432"

register_stack_operator(
    "BREN", "Brenner's gradient", bren, family="misc",
    reference="Brenner et al., J. Histochem. Cytochem. 24 (1976); Santos et al., J. Microscopy 188 "
              "(1997); " + _PERTUZ + " (BREN). max of squared 2-px steps, valid.")
register_stack_operator(
    "CONT", "Image contrast", cont, family="misc",
    reference="Nanda & Cutler, CVPR workshop 2001; " + _PERTUZ + " (CONT). Valid 3x3.")
register_stack_operator(
    "CURV", "Image curvature", curv, family="misc",
    reference="Helmli & Scherer, ISPA 2001, 188-191; " + _PERTUZ + " (CURV). "
              "Least-squares quadratic fit per 3x3 with a constant term (offset-invariant; fmeasure.m "
              "has none and repeats Sxx in p3), valid.")
register_stack_operator(
    "HELM", "Helmli's mean method", helm, family="misc",
    reference="Helmli & Scherer, ISPA 2001; " + _PERTUZ + " (HELM). Valid box, local_size 5 px "
              "(toolbox: 15).",
    defaults={"local_size": 5})
register_stack_operator(
    "SFIL", "Steerable filters", sfil, family="misc",
    reference="Minhas, Mohammed, Wu, ICIAR 2009; " + _PERTUZ + " (SFIL). Analytic Gaussian "
              "derivatives, 8 angles, replicate border.",
    defaults={"sigma": 1.0, "n_angles": 8})
register_stack_operator(
    "SFRQ", "Spatial frequency", sfrq, family="misc",
    reference="Eskicioglu & Fisher, IEEE Trans. Commun. 43 (1995) 2959-2965; " + _PERTUZ +
              " (SFRQ). sqrt(RF^2 + CF^2) as published.")
register_stack_operator(
    "VOLA", "Vollath's correlation", vola, family="misc",
    reference="Vollath, J. Microscopy 147 (1987); Santos et al., J. Microscopy 188 (1997); " +
              _PERTUZ + " (VOLA). F4 along columns, valid.")
