"""The registry of focus measures and the shared input checks."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["FocusMeasure", "FOCUS_MEASURES", "register", "get", "codes", "measure",
           "measure_windows", "measure_frames", "as_float_image", "window_stack"]


@dataclass(frozen=True)
class FocusMeasure:
    """A focus-measure operator.

    Attributes
    ----------
    code : str
        Pertuz's short code (e.g. ``"GLVN"``).
    name : str
        Human-readable name.
    func : callable
        ``func(image: (M, N) float64 ndarray, **params) -> float``; the image
        is already cropped to the region and converted to float64.
    batched : callable or None
        ``batched(stack: (K, S, S) float64 ndarray, **params) -> (K,)``;
        ``None`` falls back to a loop over ``func``.
    reference : str
        Where the operator comes from.
    defaults : dict
        Default parameters.
    sharper_is_higher : bool
        True if the value grows with sharpness.
    family : str
        Pertuz's operator family: ``"gradient"``, ``"laplacian"``,
        ``"statistics"``, ``"transform"`` (DCT and wavelet) or ``"misc"``.
    frame : callable or None
        Optional fast path for one whole image or region,
        ``frame(image: (M, N) ndarray, **params) -> float``, given the
        checked image *unconverted* (any supported dtype, possibly a view)
        so that it can skip the float64 copy of a frame. It must return
        the value ``func`` would give on the float64 image (to the rounding
        its docstring states), and a non-finite value when the image holds
        NaN or infinite values (the registry then raises). ``None``:
        :func:`measure` converts to float64 and calls ``func``.
    """

    code: str
    name: str
    func: Callable
    batched: Callable | None = None
    reference: str = ""
    defaults: dict = field(default_factory=dict)
    sharper_is_higher: bool = True
    family: str = ""
    frame: Callable | None = None


FOCUS_MEASURES: dict[str, FocusMeasure] = {}


def register(fm: FocusMeasure) -> FocusMeasure:
    if fm.code in FOCUS_MEASURES:
        raise ValueError(f"focus measure {fm.code!r} registered twice")
    FOCUS_MEASURES[fm.code] = fm
    return fm


def codes() -> list[str]:
    """All registered codes, sorted."""
    return sorted(FOCUS_MEASURES)


def get(code: str) -> FocusMeasure:
    """The operator for ``code`` (case-insensitive); a clear KeyError otherwise."""
    key = str(code).upper()
    if key not in FOCUS_MEASURES:
        raise KeyError(f"unknown focus measure {code!r}; known: {', '.join(codes())}")
    return FOCUS_MEASURES[key]


def _check_image(image, name: str = "image") -> np.ndarray:
    """Check shape and dtype of a 2-D image; return it as an ndarray, not converted."""
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array (rows, cols), got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name}: empty array")
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
            or a.dtype == bool):
        raise ValueError(f"{name}: unsupported dtype {a.dtype}")
    return a


def _to_float(a: np.ndarray, name: str = "image") -> np.ndarray:
    """float64 view/copy of a checked array (integers are converted exactly: no clipping)."""
    a = a.astype(np.float64, copy=False)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


def as_float_image(image, name: str = "image") -> np.ndarray:
    """Check a 2-D finite image and return it as float64 (no clipping)."""
    return _to_float(_check_image(image, name), name)


def _crop(a: np.ndarray, region) -> np.ndarray:
    if region is None:
        return a
    r0, r1, c0, c1 = (int(x) for x in region)
    if not (0 <= r0 < r1 <= a.shape[0] and 0 <= c0 < c1 <= a.shape[1]):
        raise ValueError(f"region: {region} is not inside the image of shape {a.shape}")
    return a[r0:r1, c0:c1]


def measure(code: str, image, region=None, **params) -> float:
    """Focus value of ``image`` (optionally inside ``region``) by operator ``code``.

    Parameters
    ----------
    code : str
        Operator code (case-insensitive), see :func:`codes`.
    image : (M, N) array_like
        Float, integer or bool image; integers are converted to float64
        exactly (no rescaling, no clipping). Operators with a ``frame``
        fast path take the image unconverted (GDER filters frames in
        float32: see its docstring).
    region : (row0, row1, col0, col1) or None
        Slice box to score; only its pixels are checked and used.
    **params
        Operator parameters, overriding ``get(code).defaults``.

    Returns
    -------
    float
    """
    fm = get(code)
    a = _crop(_check_image(image), region)
    p = {**fm.defaults, **params}
    if fm.frame is not None:
        return _frame_value(fm, a, "image", p)
    return float(fm.func(_to_float(a), **p))


def _frame_value(fm: FocusMeasure, a: np.ndarray, name: str, params: dict) -> float:
    """``fm.frame`` on a checked image; a non-finite value is re-checked (raises on NaN/inf)."""
    v = float(fm.frame(a, **params))
    if not np.isfinite(v):
        _to_float(a, name)              # raises ValueError if the image holds NaN or inf
    return v


def window_stack(image: np.ndarray, centers, size: int) -> np.ndarray:
    """Stack (K, size, size) of square windows centred on (u, v) pixel positions.

    Centres are rounded to the nearest pixel; a window starts at
    ``round(c) - size // 2`` (an odd ``size`` is centred exactly). A window that is not wholly inside
    the image raises ValueError naming it. The stack is a copy in the
    image's dtype.
    """
    size = int(size)
    if size < 3:
        raise ValueError(f"size: window size {size} must be >= 3 px")
    c = np.atleast_2d(np.asarray(centers, dtype=float))
    if c.ndim != 2 or c.shape[-1] != 2 or c.shape[0] == 0 or not np.all(np.isfinite(c)):
        raise ValueError(f"centers: expected finite (K, 2) (u, v) positions, got {c.shape} "
                         f"array{'' if np.all(np.isfinite(c)) else ' with NaN/inf'}")
    col0 = np.rint(c[:, 0]).astype(int) - size // 2
    row0 = np.rint(c[:, 1]).astype(int) - size // 2
    H, W = image.shape
    bad = (col0 < 0) | (row0 < 0) | (col0 + size > W) | (row0 + size > H)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"centers[{k}] = ({c[k, 0]:.1f}, {c[k, 1]:.1f}): a {size}x{size} window "
                         f"falls off the image of {W}x{H} px")
    from numpy.lib.stride_tricks import sliding_window_view
    view = sliding_window_view(image, (size, size))
    return view[row0, col0]


def measure_windows(code: str, image, centers, size: int = 15, **params) -> np.ndarray:
    """Focus values (K,) of K square windows of one frame in one call.

    Parameters
    ----------
    code : str
        Operator code (case-insensitive).
    image : (M, N) array_like
        The frame (float, integer or bool).
    centers : (K, 2) array_like
        Window centres (u, v) = (col, row), px; rounded to the nearest pixel.
    size : int
        Window side, px (>= 3; the paper uses 15 = 1.1 um).
    **params
        Operator parameters, overriding ``get(code).defaults``.

    Returns
    -------
    (K,) ndarray
        Only the windows' pixels are converted and checked (NaN/inf inside a
        window raise ValueError); the rest of the frame is not read.
    """
    fm = get(code)
    a = _check_image(image)
    stack = _to_float(window_stack(a, centers, size), "image (inside the windows)")
    p = {**fm.defaults, **params}
    if fm.batched is not None:
        return np.asarray(fm.batched(stack, **p), dtype=float)
    return np.array([fm.func(w, **p) for w in stack], dtype=float)


def measure_frames(code: str, frames, region=None, chunk: int = 16, **params) -> np.ndarray:
    """Focus values (N,) of N frames (e.g. a calibration sweep) with the batched form.

    Parameters
    ----------
    code : str
        Operator code (case-insensitive).
    frames : (N, M, L) array_like
        N frames of equal shape (float, integer or bool).
    region : (row0, row1, col0, col1) or None
        Slice box applied to every frame.
    chunk : int
        Frames scored per vectorised call (bounds the temporaries: about
        ``chunk`` x a few frame-sized float64 arrays). Operators with a
        ``frame`` fast path (GDER) score frame by frame as :func:`measure`
        does; ``chunk`` then only groups the frames named in errors.
    **params
        Operator parameters, overriding ``get(code).defaults``.

    Returns
    -------
    (N,) ndarray
        The same values as ``[measure(code, f, region, **params) for f in frames]``.
    """
    fm = get(code)
    a = np.asarray(frames)
    if a.ndim != 3:
        raise ValueError(f"frames: expected a (N, rows, cols) stack, got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError("frames: empty stack (N = 0)")
    n = int(chunk)
    if n != chunk or n < 1:
        from scenes.errors import ConfigError
        raise ConfigError("chunk", chunk, "must be an integer >= 1")
    _check_image(a[0], "frames[0]")
    if region is not None:
        r0, r1, c0, c1 = (int(x) for x in region)
        _crop(a[0], region)                       # raises with the image shape
        a = a[:, r0:r1, c0:c1]
    p = {**fm.defaults, **params}
    out = np.empty(a.shape[0])
    if fm.frame is not None:                      # per frame, as measure() does: the same values
        for i in range(0, a.shape[0], n):
            name = f"frames[{i}:{i + n}]"
            out[i:i + n] = [_frame_value(fm, f, name, p) for f in a[i:i + n]]
        return out
    for i in range(0, a.shape[0], n):
        block = _to_float(a[i:i + n], f"frames[{i}:{i + n}]")
        out[i:i + n] = fm.batched(block, **p) if fm.batched is not None else \
            [fm.func(f, **p) for f in block]
    return out
