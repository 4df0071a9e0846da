"""The paper's methods as estimators of the plug-in protocol.

- :class:`GlobalDepthEstimator`: section II-C alone (whole-frame GDER,
  sum-of-Gaussians calibration, switching inverse).

Each is usable on real microscope frames: it needs frames, the stage log of a
calibration run, the microscope and the model (see
:mod:`estimators.protocol`).
"""
from __future__ import annotations

import numpy as np

from .depth import GlobalDepthTracker, calibrate_global, global_sharpness
from .focus import measure as focus_measure
from .protocol import CalibrationRun, Estimate, InitialGuess

__all__ = ["GlobalDepthEstimator"]


class GlobalDepthEstimator:
    """Global depth (paper II-C): stage z from the whole frame's sharpness.

    Parameters
    ----------
    focus : str
        Focus-measure code (GDER, eq. 3, as in the paper).
    focus_params : dict
        Operator parameters. The paper does not give GDER's sigma; the
        default 2.5 px (0.19 um at 0.074 um/px) keeps the edges' detail
        while averaging pixel-scale noise (camera and Monte Carlo), which at
        sigma = 1 px reads as sharpness and flattens the calibration peak.
    n_max : int
        Largest number of Gaussians tried in the calibration fit.
    """

    def __init__(self, focus: str = "GDER", focus_params: dict | None = None, n_max: int = 4):
        self.focus = focus
        self.focus_params = dict({"sigma": 2.5} if focus_params is None and focus.upper() == "GDER"
                                 else (focus_params or {}))
        self.n_max = n_max
        self.calibration = None
        self.tracker = None

    def calibrate(self, run: CalibrationRun) -> dict:
        phi = global_sharpness(run.frames, self.focus, **self.focus_params)
        self.calibration = calibrate_global(run.stage_z, phi, focus_code=self.focus,
                                            focus_params=self.focus_params, n_max=self.n_max)
        self.calibration_phi = phi
        return {"method": "global", "focus": self.focus, "phi": phi.tolist(),
                "stage_z": np.asarray(run.stage_z, float).tolist(),
                "calibration": self.calibration.to_dict()}

    def reset(self, guess: InitialGuess) -> None:
        if self.calibration is None:
            raise RuntimeError("GlobalDepthEstimator.reset: calibrate() first")
        self.tracker = GlobalDepthTracker(self.calibration, z0=guess.stage_z)

    def estimate(self, frame: np.ndarray) -> Estimate:
        if self.tracker is None:
            raise RuntimeError("GlobalDepthEstimator.estimate: reset() first")
        try:
            phi = focus_measure(self.focus, frame, **self.focus_params)
        except ValueError as exc:
            return Estimate(valid=False, reason=str(exc))
        g = self.tracker.update(phi)
        return Estimate(stage_z=g.value, valid=g.valid, reason="" if g.valid else g.reason,
                        extra={"phi": phi, "branch": g.branch})
