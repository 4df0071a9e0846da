"""All focus-measure operators of Pertuz, Puig and Garcia (2013), by family.

Importing this module registers the 28 operators of the toolbox's
``fmeasure.m``::

    gradient    GDER GRAE GRAS GRAT TENG TENV       (operators_gradient)
    laplacian   LAPE LAPM LAPV LAPD                 (operators_laplacian)
    statistics  ACMO GLVA GLLV GLVN HISE HISR       (operators_statistics)
    transform   DCTE DCTR WAVS WAVV WAVR            (operators_transform)
    misc        BREN CONT CURV HELM SFIL SFRQ VOLA  (operators_misc)

Each is written once on (K, H, W) stacks; the single-image form is the
stack form on one image, so single and batched values agree. Border rule and
deviations from the toolbox: see :mod:`estimators.focus._common` and each
operator's docstring.
"""
from . import operators_gradient, operators_laplacian, operators_misc, operators_statistics, \
    operators_transform  # noqa: F401  (registration side effects)

__all__ = ["operators_gradient", "operators_laplacian", "operators_statistics",
           "operators_transform", "operators_misc"]
