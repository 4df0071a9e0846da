"""Focus measures keyed by the codes of Pertuz, Puig and Garcia (2013).

One family, one signature::

    measure(image, region=None, **params) -> float          # one value
    measure_windows(image, centers, size, **params) -> (K,) # batched

``image`` is a 2-D float or integer array (row, col); ``region`` an optional
(row0, row1, col0, col1) slice box. ``centers`` are (u, v) = (col, row) pixel
positions of K windows of ``size`` x ``size`` pixels.

Use :func:`get` or :data:`FOCUS_MEASURES` to look an operator up by code.

Reference: S. Pertuz, D. Puig, M. A. Garcia, "Analysis of focus measure
operators for shape-from-focus", Pattern Recognition 46 (2013) 1415-1432.
"""
from .registry import FOCUS_MEASURES, FocusMeasure, get, register, measure, measure_windows, codes
from . import operators as _operators  # noqa: F401  (registers the operators)

__all__ = ["FOCUS_MEASURES", "FocusMeasure", "get", "register", "measure", "measure_windows", "codes"]
