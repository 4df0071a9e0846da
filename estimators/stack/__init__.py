"""Whole-frame matching against the calibration scan (look-up-table tracking).

``estimators.stack:StackEstimator`` is the plug-in; :func:`build_reference`
and :func:`refine` are its parts, usable on their own on recorded frames.
"""
from .basis import UniformCubicBasis
from .estimator import StackEstimator
from .match import Match, coarse_depth, locate, refine
from .reference import ReferenceStack, build_reference

__all__ = ["StackEstimator", "ReferenceStack", "build_reference", "UniformCubicBasis", "Match",
           "coarse_depth", "locate", "refine"]
