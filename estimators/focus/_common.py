"""Shared building blocks of the focus-measure operators.

Every operator is written once, on a stack ``(K, H, W)`` of float64 images
(K = 1 for a single image or region, K windows for the local method), and the
single-image form is that same code on ``image[None]``. Single and batched
values therefore agree to rounding by construction, and each window is scored
as if it were an image of its own: nothing leaks in from outside a window.

Border rule (the same in single and batched forms)
--------------------------------------------------
* **valid** - finite differences and stencils of at most 3 x 3 (BREN, CONT,
  CURV, GRAE, GRAS, GRAT, LAPx, SFRQ, TENG, TENV, VOLA), box/local windows
  (GLLV, HELM), DCT blocks (DCTE, DCTR) and wavelet filters (WAVx) are
  evaluated only where their support lies wholly inside the image or window.
  No padding invents data. (Pertuz's toolbox pads with 'replicate' or zeros,
  and several operators there keep raw intensities in the last row/column of
  a difference image.)
* **nearest** - the Gaussian-derivative filters (GDER, SFIL) use replicate
  padding (``scipy.ndimage`` mode ``'nearest'``, the toolbox's
  ``imfilter(..., 'replicate')``): their support (8 sigma + 1 px) would leave
  too little of a 15 px window.
"""
from __future__ import annotations

import inspect
from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from scenes.errors import ConfigError

__all__ = ["need_size", "check_positive", "check_odd_size", "mean2", "var2",
           "box_mean_valid", "local_variance_valid", "local_mean_var_valid", "corr3_valid", "sobel_valid",
           "dct_basis", "daubechies_lowpass", "dwt2_valid_level", "safe_ratio"]


# ------------------------------------------------------------------ checks

def need_size(stack: np.ndarray, n_rows: int, n_cols: int, code: str, why: str) -> None:
    """Raise ValueError unless each image of the stack is at least n_rows x n_cols."""
    H, W = stack.shape[-2:]
    if H < n_rows or W < n_cols:
        raise ValueError(f"image: {code} needs at least {n_rows}x{n_cols} px ({why}); "
                         f"got {H}x{W} px")


def check_positive(field: str, value) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ConfigError(field, value, "must be a finite number > 0")
    return v


def check_odd_size(field: str, value, minimum: int = 3) -> int:
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "must be an odd integer") from None
    if n != value or n < minimum or n % 2 == 0:
        raise ConfigError(field, value, f"must be an odd integer >= {minimum}")
    return n


# ------------------------------------------------------------------ reductions

def mean2(x: np.ndarray) -> np.ndarray:
    """Mean over the two image axes: (K, H, W) -> (K,)."""
    return x.mean(axis=(-2, -1))


def var2(x: np.ndarray) -> np.ndarray:
    """Population variance (ddof = 0) over the two image axes: (K, H, W) -> (K,)."""
    return x.var(axis=(-2, -1))


def safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den, 0 where den == 0 (no signal, no focus information)."""
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    out = np.zeros(np.broadcast(num, den).shape)
    nz = den != 0
    np.divide(num, den, out=out, where=nz)
    return out


# ------------------------------------------------------------------ box filters

LARGE_IMAGE_PIXELS = 96 * 96
"""Images with more pixels than this are filtered one by one with OpenCV
(``cv2.filter2D``/``sepFilter2D``); smaller ones (windows) as one numpy
expression over the whole stack. Both compute the same sums; they agree to
rounding (~1e-15 relative)."""


def is_large(stack: np.ndarray) -> bool:
    return stack.shape[-2] * stack.shape[-1] > LARGE_IMAGE_PIXELS



def _box_sum_axis(x: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Valid running sum of length n along axis -1 or -2 (cumulative-sum differences)."""
    c = np.cumsum(x, axis=axis)
    if axis == -1:
        out = c[..., n - 1:].copy()
        out[..., 1:] -= c[..., :-n]
    else:
        out = c[..., n - 1:, :].copy()
        out[..., 1:, :] -= c[..., :-n, :]
    return out


def _box_sum(x: np.ndarray, n: int) -> np.ndarray:
    """Valid n x n box sums of each image: cumulative sums for windows, cv2.boxFilter for frames."""
    if is_large(x):
        import cv2
        H, W = x.shape[-2:]
        outs = [cv2.boxFilter(np.ascontiguousarray(img), cv2.CV_64F, (n, n), anchor=(0, 0),
                              normalize=False, borderType=cv2.BORDER_CONSTANT)[:H - n + 1, :W - n + 1]
                for img in x]
        return outs[0][None] if len(outs) == 1 else np.stack(outs)
    return _box_sum_axis(_box_sum_axis(x, n, -1), n, -2)


def local_mean_var_valid(stack: np.ndarray, n: int):
    """Mean and population variance of every n x n box wholly inside each image.

    Parameters
    ----------
    stack : (K, H, W) ndarray
    n : int
        Box side, px.

    Returns
    -------
    mean, var : (K, H-n+1, W-n+1) ndarrays
        var = E[y^2] - E[y]^2 on y = I - mean(I): centring each image on its
        own mean keeps the cancellation (and the cumulative-sum rounding)
        independent of the intensity offset; clipped at 0.
    """
    m = stack.mean(axis=(-2, -1), keepdims=True)
    y = stack - m
    inv = 1.0 / (n * n)
    s1 = _box_sum(y, n) * inv
    s2 = _box_sum(y * y, n) * inv
    var = s2 - s1 * s1
    np.maximum(var, 0.0, out=var)
    return s1 + m, var


def box_mean_valid(stack: np.ndarray, n: int) -> np.ndarray:
    """Mean over every n x n box wholly inside each image: (K, H, W) -> (K, H-n+1, W-n+1)."""
    m = stack.mean(axis=(-2, -1), keepdims=True)
    return _box_sum(stack - m, n) / (n * n) + m


def local_variance_valid(stack: np.ndarray, n: int) -> np.ndarray:
    """Population variance of every n x n box wholly inside each image, (K, H-n+1, W-n+1)."""
    return local_mean_var_valid(stack, n)[1]


# ------------------------------------------------------------------ 3x3 stencils

def filter2d_valid_cv2(stack: np.ndarray, kernel: np.ndarray, crop: bool = True) -> np.ndarray:
    """2-D correlation of each image with ``kernel`` (kh, kw) by ``cv2.filter2D``.

    Returns (K, H-kh+1, W-kw+1) with ``out[r, c] = sum_ij kernel[i, j] x[r+i, c+j]``
    (the valid part), or with ``crop=False`` the full (K, H, W) result whose
    last kh-1 rows / kw-1 columns are zero-padded junk (for chaining
    separable passes without copies). For K = 1 the result is a view.
    """
    import cv2
    k = np.ascontiguousarray(kernel, dtype=np.float64)
    kh, kw = k.shape
    H, W = stack.shape[-2:]
    h, w = (H - kh + 1, W - kw + 1) if crop else (H, W)
    outs = [cv2.filter2D(np.ascontiguousarray(img), cv2.CV_64F, k, anchor=(0, 0),
                         borderType=cv2.BORDER_CONSTANT)[:h, :w] for img in stack]
    return outs[0][None] if len(outs) == 1 else np.stack(outs)


def corr3_valid(stack: np.ndarray, kernel) -> np.ndarray:
    """Valid 2-D correlation with a 3 x 3 kernel: (K, H, W) -> (K, H-2, W-2).

    ``out[k, r, c] = sum_ij kernel[i, j] * stack[k, r + i, c + j]``; zero
    weights are skipped. (Correlation = convolution for the symmetric
    kernels used here, up to a sign that the operators square or take |.| of.)
    """
    k = np.asarray(kernel, dtype=float)
    if is_large(stack):
        return filter2d_valid_cv2(stack, k)
    H, W = stack.shape[-2:]
    out = np.zeros(stack.shape[:-2] + (H - 2, W - 2))
    for i in range(3):
        for j in range(3):
            w = k[i, j]
            if w != 0.0:
                out += w * stack[..., i:H - 2 + i, j:W - 2 + j]
    return out


def sobel_valid(stack: np.ndarray):
    """Sobel responses (Gx, Gy), each (K, H-2, W-2), separably on the valid region.

    Gx = [1 2 1]^T (smoothing along rows) x [-1 0 1] (difference along
    columns); Gy its transpose.
    """
    dx = stack[..., :, 2:] - stack[..., :, :-2]           # (K, H, W-2)
    gx = dx[..., :-2, :] + 2.0 * dx[..., 1:-1, :] + dx[..., 2:, :]
    dy = stack[..., 2:, :] - stack[..., :-2, :]           # (K, H-2, W)
    gy = dy[..., :, :-2] + 2.0 * dy[..., :, 1:-1] + dy[..., :, 2:]
    return gx, gy


# ------------------------------------------------------------------ DCT

@lru_cache(maxsize=16)
def dct_basis(n: int) -> np.ndarray:
    """Orthonormal DCT-II basis (n, n): row k is the k-th basis vector.

    ``C[k, m] = sqrt(2/n) c_k cos(pi (2m + 1) k / (2n))``, c_0 = 1/sqrt(2),
    c_k = 1 otherwise; the same transform as ``scipy.fft.dct(norm='ortho')``
    and Matlab's ``dct2``.
    """
    m = np.arange(n)
    C = np.sqrt(2.0 / n) * np.cos(np.pi * (2 * m[None, :] + 1) * m[:, None] / (2 * n))
    C[0] /= np.sqrt(2.0)
    C.setflags(write=False)
    return C


# ------------------------------------------------------------------ wavelets

@lru_cache(maxsize=16)
def daubechies_lowpass(n_moments: int) -> np.ndarray:
    """Daubechies orthonormal scaling filter with ``n_moments`` vanishing moments.

    Length 2N, sum sqrt(2), unit energy, orthogonal to its even shifts
    (N = 1 is Haar). Built by spectral factorisation of Daubechies'
    polynomial P(y) = sum_k C(N-1+k, k) y^k, y = sin^2(w/2), keeping the
    roots inside the unit circle (minimum phase, the ordering of PyWavelets'
    ``rec_lo`` / Matlab's ``wfilters('dbN')`` reconstruction filter).

    Parameters
    ----------
    n_moments : int
        N in 1..10 (dbN).

    Returns
    -------
    h : (2N,) ndarray
    """
    N = int(n_moments)
    if N != n_moments or not 1 <= N <= 10:
        raise ConfigError("wavelet", f"db{n_moments}", "Daubechies order must be 1..10")
    from math import comb
    # P(y) z^(N-1) with y z = -(z - 1)^2 / 4: a polynomial in z of degree 2(N-1)
    # (coefficients highest power first, as np.roots wants them).
    yz = np.array([-0.25, 0.5, -0.25])
    poly_z = np.zeros(2 * N - 1)
    for k in range(N):
        term = np.array([float(comb(N - 1 + k, k))])
        for _ in range(k):
            term = np.convolve(term, yz)
        pad = N - 1 - k                           # times z^(N-1-k), centred in degree
        poly_z[pad:pad + term.size] += term
    h = np.array([1.0])
    if N > 1:
        roots = np.roots(poly_z)                  # pairs (r, 1/r); keep |r| < 1
        h = np.real(np.poly(roots[np.abs(roots) < 1.0]))
    for _ in range(N):
        h = np.convolve(h, [0.5, 0.5])
    h = h * (np.sqrt(2.0) / h.sum())
    h.setflags(write=False)
    return h


def wavelet_filters(wavelet: str):
    """(lowpass, highpass) analysis filters of 'haar' or 'dbN' (N = 1..10).

    The highpass is the quadrature mirror g[n] = (-1)^n h[L-1-n].
    """
    name = str(wavelet).lower()
    if name == "haar":
        N = 1
    elif name.startswith("db") and name[2:].isdigit():
        N = int(name[2:])
    else:
        raise ConfigError("wavelet", wavelet, "expected 'haar' or 'dbN' with N in 1..10")
    h = daubechies_lowpass(N)
    L = h.size
    g = ((-1.0) ** np.arange(L)) * h[::-1]
    return h, g


def dwt2_valid_level(stack: np.ndarray, h: np.ndarray, g: np.ndarray):
    """One level of the separable 2-D DWT, valid (no extension), stride 2.

    Parameters
    ----------
    stack : (K, H, W) ndarray
    h, g : (L,) ndarray
        Lowpass and highpass analysis filters.

    Returns
    -------
    LL, LH, HL, HH : (K, (H-L)//2+1, (W-L)//2+1) ndarrays
        ``LH`` is lowpass along rows(axis -2)/highpass along columns (axis
        -1: horizontal detail responding to vertical edges), ``HL`` the
        transpose, ``HH`` the diagonal detail. Coefficient n is
        ``sum_k f[k] x[2n + L - 1 - k]`` (convolution, then keep even samples
        of the fully overlapped part).
    """
    L = h.size
    F = np.stack([h[::-1], g[::-1]], axis=1)              # (L, 2) correlation taps
    win = sliding_window_view(stack, L, axis=-1)[..., ::2, :]   # (K, H, Wc, L)
    rows = win @ F                                        # (K, H, Wc, 2): [lo, hi] along columns
    win2 = sliding_window_view(rows, L, axis=-3)[..., ::2, :, :, :]  # (K, Hc, Wc, 2, L)
    coef = np.einsum("khwcl,lr->krchw", win2, F)          # (K, 2 (rows), 2 (cols), Hc, Wc)
    LL = coef[:, 0, 0]
    LH = coef[:, 0, 1]
    HL = coef[:, 1, 0]
    HH = coef[:, 1, 1]
    return LL, LH, HL, HH


# ------------------------------------------------------------------ registration

def register_stack_operator(code: str, name: str, stack_func, *, family: str, reference: str,
                            defaults: dict | None = None, sharper_is_higher: bool = True,
                            frame=None):
    """Register an operator written on (K, H, W) stacks under ``code``.

    The single form is the stack form on ``image[None]``, so the two agree by
    construction; both take the same keyword parameters. ``frame``: an
    optional fast path on the unconverted image (see
    :class:`~estimators.focus.registry.FocusMeasure`).
    """
    from .registry import FocusMeasure, register

    def single(image: np.ndarray, **params) -> float:
        return float(stack_func(image[None], **params)[0])

    def batched(stack: np.ndarray, **params) -> np.ndarray:
        stack = np.asarray(stack, dtype=np.float64)
        if stack.ndim != 3:
            raise ValueError(f"stack: expected a (K, S, S) array of windows, got shape {stack.shape}")
        return np.asarray(stack_func(stack, **params), dtype=np.float64)

    params = ", ".join(f"{k}={v!r}" for k, v in (defaults or {}).items()) or "none"
    body = inspect.cleandoc(stack_func.__doc__ or "")
    for f, arg, ret in ((single, "image : (M, N) float64 ndarray\n    One image or region.",
                         "float"),
                        (batched, "stack : (K, S, S) float64 ndarray\n    K windows of one frame.",
                         "(K,) ndarray")):
        f.__name__ = f"{code.lower()}_{'single' if f is single else 'batched'}"
        f.__qualname__ = f.__name__
        f.__doc__ = (f"{code}: {name}.\n\nParameters\n----------\n{arg}\n**params\n"
                     f"    Operator parameters (defaults: {params}).\n\nReturns\n-------\n{ret}\n"
                     f"    Focus value(s); {'higher' if sharper_is_higher else 'lower'} means sharper."
                     f"\n\nNotes\n-----\n{body}\n")
    return register(FocusMeasure(code, name, single, batched, reference=reference,
                                 defaults=dict(defaults or {}), sharper_is_higher=sharper_is_higher,
                                 family=family, frame=frame))
