"""Focus measures keyed by the codes of Pertuz, Puig and Garcia (2013).

One family, one signature::

    measure(code, image, region=None, **params) -> float              # one value
    measure_windows(code, image, centers, size=15, **params) -> (K,)   # batched
    measure_frames(code, frames, region=None, **params) -> (N,)       # a sweep

``image`` is a 2-D float, integer or bool array (row, col); integers are
converted to float64 exactly (no rescaling, no clipping). For speed, GDER
filters images with a side above 96 px (frames, regions) in float32: its
value there agrees with the float64 definition to float32 rounding (~1e-7). ``region`` is an
optional (row0, row1, col0, col1) slice box. ``centers`` are (u, v) =
(col, row) pixel positions of K windows of ``size`` x ``size`` pixels, all
scored in one vectorised call.

The 28 operators of the toolbox's ``fmeasure.m``::

    gradient    GDER GRAE GRAS GRAT TENG TENV
    laplacian   LAPE LAPM LAPV LAPD
    statistics  ACMO GLVA GLLV GLVN HISE HISR
    transform   DCTE DCTR WAVS WAVV WAVR
    misc        BREN CONT CURV HELM SFIL SFRQ VOLA

All are higher when sharper except HISE (histogram entropy rises with
defocus on edge scenes such as the gear on its background; its direction is
scene-dependent: see its docstring). Each operator is written once on a
(K, H, W) stack, so single and batched forms agree to rounding. Border rule:
stencils, box windows, DCT blocks and wavelet filters are used only where
they lie wholly inside the image or window ("valid"); the Gaussian-derivative
operators GDER and SFIL pad by replicating the edge. Deviations from
``fmeasure.m`` (its slips and our choices) are listed in each operator's
docstring and ``reference``. ``estimators.focus.reference`` holds slow
textbook formulations used by the tests and ``benchmarks/bench_focus.py``.

Use :func:`get` or :data:`FOCUS_MEASURES` to look an operator up by code.

Reference: S. Pertuz, D. Puig, M. A. Garcia, "Analysis of focus measure
operators for shape-from-focus", Pattern Recognition 46 (2013) 1415-1432.
"""
from .registry import (FOCUS_MEASURES, FocusMeasure, get, register, measure, measure_windows,
                       measure_frames, codes)
from . import operators as _operators  # noqa: F401  (registers the operators)

__all__ = ["FOCUS_MEASURES", "FocusMeasure", "get", "register", "measure", "measure_windows",
           "measure_frames", "codes"]
