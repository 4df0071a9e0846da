"""StackEstimator: stage z and 2-D position of each frame by matching the calibration scan.

Brightfield particle tracking's look-up-table method (Kovari et al., Opt.
Express 27, 29875, 2019) brought to a transparent microrobot: the calibration
run becomes a :class:`ReferenceStack` (the object's image as a smooth function
of stage z), and each frame, alone, is matched against it for the stage z and
the sub-pixel shift (:func:`refine`). The sign of defocus comes from the image
itself: no switching rule, no history (the last position only says where to
search first; where the match there fails, the whole frame is searched).
Every estimate carries its standard
errors (``extra["stage_z_se"]``, ``extra["uv_se"]``, ``extra["cov"]``) and
a validity flag with its reason. The position is the shift from the scan
added to the model origin's place in the scan, which the calibration clicks
give (registration, eq. 8): its standard error adds that of the clicks'
mean (sigma / sqrt(K)), the same for every frame of a calibration.

What it does not do (yet): a spinning or tilting object (the reference holds
the scan's pose only: its cost then exceeds the noise and the frame is
flagged), per-feature depths.
"""
from __future__ import annotations

import numpy as np

from scenes.camera import project_points
from .match import coarse_depth, crop_box, locate, refine
from .reference import build_reference
from ..pose.registration import register_features
from ..protocol import CalibrationRun, Estimate, InitialGuess, NotCalibrated

__all__ = ["StackEstimator"]


class StackEstimator:
    """Stage z and (u, v) of each frame from the calibration scan, with standard errors.

    Parameters
    ----------
    knot_step : float, optional
        The z model's knot spacing (um); default the scan's step.
    margin_px : int
        Pixels kept around the object's support (see :func:`build_reference`).
    max_cost_sigmas : float
        A frame whose matching cost exceeds the noise's by more than this many
        of the scan's own cost spreads is flagged ("cost beyond noise": an
        occlusion, debris, another object or pose); its estimate stays, with
        its widened standard errors. > 0.
    max_iter : int
        Gauss-Newton iterations per frame (>= 1).
    """

    def __init__(self, knot_step: float | None = None, margin_px: int = 16,
                 max_cost_sigmas: float = 6.0, max_iter: int = 12):
        if not (np.isfinite(max_cost_sigmas) and max_cost_sigmas > 0):
            raise ValueError(f"max_cost_sigmas must be > 0, got {max_cost_sigmas!r}")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        self.knot_step, self.margin_px = knot_step, margin_px
        self.max_cost_sigmas, self.max_iter = float(max_cost_sigmas), int(max_iter)
        self.reference = None
        self.uv_scan, self.uv_scan_var = np.full(2, np.nan), np.nan
        self._last = None

    def calibrate(self, run: CalibrationRun) -> dict:
        self.reference = ref = build_reference(run.frames, run.stage_z, knot_step=self.knot_step,
                                               margin_px=self.margin_px)
        self.uv_scan, self.uv_scan_var = np.full(2, np.nan), np.nan
        if run.clicks is not None and len(run.clicks.names) >= 3:
            reg = register_features(run.model, run.clicks.names, run.clicks.uv, run.microscope)
            self.uv_scan = project_points(reg.t[None, :], run.microscope)[0]
            # the origin's place from K clicks of noise sigma: the mean's variance, sigma^2 / K
            self.uv_scan_var = float(reg.sigma_px) ** 2 / len(run.clicks.names)
        return {"method": "stack", "box": list(ref.box), "knot_step_um": ref.basis.h,
                "knots": ref.basis.n + 1, "z_range": list(ref.z_range), "noise": list(ref.noise),
                "noise_ratio": ref.noise_ratio, "noise_spread": ref.noise_spread,
                "uv_scan": self.uv_scan.tolist(), "uv_scan_se": float(np.sqrt(self.uv_scan_var))}

    def working_range(self) -> tuple[float, float]:
        if self.reference is None:
            raise NotCalibrated("StackEstimator.working_range: calibrate() first")
        return self.reference.z_range

    def reset(self, guess: InitialGuess) -> None:
        if self.reference is None:
            raise NotCalibrated("StackEstimator.reset: calibrate() first")
        self._last = None

    def estimate(self, frame: np.ndarray) -> Estimate:
        ref = self.reference
        if ref is None:
            raise NotCalibrated("StackEstimator.estimate: calibrate() first")
        frame = np.asarray(frame, dtype=float)
        if frame.shape != tuple(ref.frame_shape):
            return Estimate(valid=False, reason=f"frame shape {frame.shape} differs from the "
                                                f"calibration's {tuple(ref.frame_shape)}")
        if not np.isfinite(frame).all():
            return Estimate(valid=False, reason="frame holds non-finite pixels")
        # the last position only says where to search first: where the match there does not
        # settle or costs more than the noise explains, the whole frame is searched
        match = None
        if self._last is not None:
            m = self._match(frame, self._last)
            if not m.reason and m.converged and m.cost_ratio <= self._cost_limit():
                match = m
        searched = match is None
        if searched:
            match = self._match(frame, locate(ref, frame))
        if not match.reason:
            self._last = np.round(match.offset)
        reason, lim = match.reason, self._cost_limit()
        lo, hi = ref.z_range
        if not reason and not (lo < match.z < hi):          # at an end: the minimum lies beyond it
            reason = f"outside the stack's range ({match.z:.2f} um, scan {lo:.2f}..{hi:.2f} um)"
        elif not reason and match.cost_ratio > lim:
            reason = (f"matching cost {match.cost_ratio:.2f} x the noise's (limit {lim:.2f}): "
                      "not the scanned object as scanned")
        elif not reason and not match.converged:
            reason = f"no convergence in {self.max_iter} iterations"
        cov = match.cov.copy()
        cov[1, 1] += self.uv_scan_var              # the scan's origin, from its clicks: NaN without
        cov[2, 2] += self.uv_scan_var
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
        shift_se = np.sqrt(np.clip(np.diag(match.cov)[1:], 0, None))
        uv = self.uv_scan + match.offset
        return Estimate(stage_z=match.z, uv=uv, valid=not reason, reason=reason,
                        extra={"stage_z_se": float(se[0]), "uv_se": se[1:].tolist(),
                               "offset_se": shift_se.tolist(),
                               "cov": cov.tolist(), "cost_ratio": match.cost_ratio,
                               "offset_px": match.offset.tolist(), "iterations": match.iterations,
                               "searched_frame": searched})

    def _cost_limit(self) -> float:
        return 1.0 + self.max_cost_sigmas * self.reference.noise_spread

    def _match(self, frame, offset):
        """refine() from ``offset`` and the nearest knot there (refine itself reports a box
        that leaves the frame)."""
        ref = self.reference
        crop = crop_box(frame, ref, offset, 0)
        z0 = ref.z_range[0] if crop is None else coarse_depth(ref, crop)
        return refine(ref, frame, offset, z0, max_iter=self.max_iter)
