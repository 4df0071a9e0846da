"""The estimator plug-in protocol: what any estimator gets and returns.

An estimator is a class with three methods; the bench (or a real
experiment) calls them in this order::

    est = MyEstimator(**options)
    est.calibrate(CalibrationRun(...))      # once, on a calibration run
    est.reset(InitialGuess(...))            # at the start of each sequence
    for frame in frames:
        e = est.estimate(frame)             # -> Estimate, one per frame

It receives only what a real set-up gives: frames (2-D arrays of camera
digital numbers), the microscope description, the CAD model with its feature
points, the stage log of calibration runs, and the operator's manual clicks
on the first frame of a sequence (model feature names + pixel positions).
Never ground truth.

Units: um, pixels (u, v) = (col, row); poses (R, t) map model to world.
Fields an estimator does not estimate stay NaN; a frame it cannot handle
comes back with ``valid=False`` and a ``reason``.

Optional, and the only other things the bench asks of an estimator (each a
protocol below, checked with ``isinstance``):

- :class:`WorkingRange`: ``working_range()``, the stage range its
  calibration holds; the experiments centre a sequence on it, as an
  experimenter places the sample.
- :class:`FeatureRange`: ``in_range(depth)``, which of its own per-feature
  depths lie in its calibrated range; a score restricted to them stands
  beside the full one (chosen by what the estimator knows, never the truth).
- :class:`ResetRecord`: ``last_reset``, a dict of what its last ``reset``
  decided; the experiments' diagnostics read it.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from scenes.camera import Microscope
from scenes.model import ObjectModel

__all__ = ["Clicks", "CalibrationRun", "InitialGuess", "Estimate", "Estimator",
           "WorkingRange", "FeatureRange", "ResetRecord", "load_estimator", "NotCalibrated"]


class NotCalibrated(RuntimeError):
    """``reset`` (or a query) before ``calibrate``: the estimator needs a calibration run.

    Raised by estimators that cannot work without one, so that a caller can
    say what to give (a calibration dataset, or a recorded scan and its
    stage log) instead of a bare "calibrate() first".
    """


@dataclass(frozen=True)
class Clicks:
    """Manual selection of visible feature points on one frame.

    Attributes
    ----------
    names : list of str
        Model feature names the operator clicked.
    uv : (K, 2) ndarray
        Clicked pixel positions (u, v).
    """

    names: list
    uv: np.ndarray


@dataclass
class CalibrationRun:
    """A calibration run as an experimenter has it.

    Attributes
    ----------
    frames : (N, H, W) ndarray
        Camera frames.
    stage_z : (N,) ndarray
        Logged stage positions (um).
    microscope : Microscope
    model : ObjectModel
    clicks : Clicks or None
        Manual clicks on the first frame (for methods that need a pose).
    """

    frames: np.ndarray
    stage_z: np.ndarray
    microscope: Microscope
    model: ObjectModel
    clicks: Clicks | None = None


@dataclass
class InitialGuess:
    """What an operator provides at the start of a sequence.

    Attributes
    ----------
    microscope, model
    clicks : Clicks or None
        Manual clicks on the sequence's first frame.
    stage_z : float or None
        The stage position at the start, if the operator knows it.
    """

    microscope: Microscope
    model: ObjectModel
    clicks: Clicks | None = None
    stage_z: float | None = None


@dataclass
class Estimate:
    """One frame's estimate.

    Attributes
    ----------
    stage_z : float
        Estimated stage position (um) in the calibration's stage frame
        (the global method's output); NaN if not estimated.
    uv : (2,) ndarray
        Object reference point in pixels (projection of the model origin).
    R : (3, 3) ndarray
        Orientation (model to world); NaN if not estimated.
    t : (3,) ndarray
        Translation (um); t_z is NaN where depth is not estimated.
    feature_depth : (F,) ndarray
        Depth of each model feature relative to the focal plane (um), NaN
        where not estimated.
    valid : bool
    reason : str
        Why the estimate is invalid or flagged ("" if fine).
    seconds : float
        Wall time of this call, filled in by the caller that timed it.
    extra : dict
        Method-specific diagnostics (sharpness values, branch, score...).
    """

    stage_z: float = np.nan
    uv: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    R: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    t: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    feature_depth: np.ndarray = field(default_factory=lambda: np.zeros(0))
    valid: bool = True
    reason: str = ""
    seconds: float = np.nan
    extra: dict = field(default_factory=dict)


@runtime_checkable
class Estimator(Protocol):
    """The three calls every estimator implements."""

    def calibrate(self, run: CalibrationRun) -> dict: ...

    def reset(self, guess: InitialGuess) -> None: ...

    def estimate(self, frame: np.ndarray) -> Estimate: ...


@runtime_checkable
class WorkingRange(Protocol):
    """An estimator whose calibration holds over a stage range."""

    def working_range(self) -> tuple[float, float]:
        """(lo, hi) stage z (um) over which its calibration inverts; raises
        :class:`NotCalibrated` before ``calibrate``."""
        ...


@runtime_checkable
class FeatureRange(Protocol):
    """An estimator that says which of its per-feature depths it calls calibrated."""

    def in_range(self, depth: np.ndarray) -> np.ndarray:
        """bool of ``depth``'s shape, (..., F): True where the estimate lies in the
        range its calibration covers."""
        ...


@runtime_checkable
class ResetRecord(Protocol):
    """An estimator that records what its last ``reset`` decided."""

    #: what the last reset decided (e.g. the global model's split, ``global_split``)
    last_reset: dict


def load_estimator(spec: str, **options) -> Estimator:
    """Instantiate an estimator from ``"package.module:ClassName"``.

    Raises ImportError / AttributeError / TypeError with a one-line reason
    naming ``spec`` when it cannot be imported or does not implement the
    protocol.
    """
    if ":" not in spec:
        raise ImportError(f"estimator {spec!r}: expected 'package.module:ClassName'")
    mod_name, cls_name = spec.split(":", 1)
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ImportError(f"estimator {spec!r}: cannot import module {mod_name!r}: {exc}") from exc
    cls = getattr(mod, cls_name, None)
    if cls is None:
        raise AttributeError(f"estimator {spec!r}: module {mod_name!r} has no {cls_name!r}")
    obj = cls(**options)
    missing = [m for m in ("calibrate", "reset", "estimate") if not callable(getattr(obj, m, None))]
    if missing:
        raise TypeError(f"estimator {spec!r} lacks {', '.join(missing)}: not an Estimator")
    return obj
