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

With ``spin`` (the default) it also matches the object's rotation about the
optical axis: under telecentric projection and Koehler illumination a spin
rotates the image about the spin axis's image point, so the reference is
rotated instead of re-recorded (the frame is, by three Fourier shears). The
spin axis's point is the registered origin where the calibration has clicks;
the orientation is the registered one turned by the spin about the optical
axis.

What it does not do (yet): an object that tilts out of the scan's plane (its
cost then exceeds the noise and the frame is flagged), per-feature depths.
"""
from __future__ import annotations

import numpy as np

from scenes.camera import project_points
from scenes.geometry import rot_z
from .match import coarse_spin, locate, refine, rotation_matrix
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
    spin : bool
        Match the rotation about the optical axis too (a fourth parameter,
        ``extra["spin_deg"]`` with its standard error). Off, the reference
        holds the scan's orientation only.
    spin_search_deg : float
        Where the match from the last position and spin does not settle (and
        on a first frame), the spins within this many degrees of the last are
        searched on a grid (:func:`coarse_spin`);
        > 0. Half the angle between an object's identical parts (20 deg for
        a 9-tooth gear) is the most that can be told apart.
    """

    def __init__(self, knot_step: float | None = None, margin_px: int = 16,
                 max_cost_sigmas: float = 6.0, max_iter: int = 12, spin: bool = True,
                 spin_search_deg: float = 15.0):
        if not (np.isfinite(max_cost_sigmas) and max_cost_sigmas > 0):
            raise ValueError(f"max_cost_sigmas must be > 0, got {max_cost_sigmas!r}")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        self.knot_step, self.margin_px = knot_step, margin_px
        if not isinstance(spin, (bool, np.bool_)):
            raise ValueError(f"spin must be True or False, got {spin!r}")
        if not (np.isfinite(spin_search_deg) and 0 < spin_search_deg <= 180):
            raise ValueError(f"spin_search_deg must be in (0, 180], got {spin_search_deg!r}")
        self.spin_search_deg = float(spin_search_deg)
        self.max_cost_sigmas, self.max_iter = float(max_cost_sigmas), int(max_iter)
        self.spin = bool(spin)
        self.reference = None
        self.uv_scan, self.uv_scan_var = np.full(2, np.nan), np.nan
        self.R_scan = np.full((3, 3), np.nan)
        self._last = None                      # (integer offset, spin) of the last match

    def calibrate(self, run: CalibrationRun) -> dict:
        self.uv_scan, self.uv_scan_var = np.full(2, np.nan), np.nan
        self.R_scan = np.full((3, 3), np.nan)
        if run.clicks is not None and len(run.clicks.names) >= 3:
            reg = register_features(run.model, run.clicks.names, run.clicks.uv, run.microscope)
            self.uv_scan = project_points(reg.t[None, :], run.microscope)[0]
            self.R_scan = np.asarray(reg.R, dtype=float)
            # the origin's place from K clicks of noise sigma: the mean's variance, sigma^2 / K
            self.uv_scan_var = float(reg.sigma_px) ** 2 / len(run.clicks.names)
        centre = self.uv_scan if self.spin and np.isfinite(self.uv_scan).all() else None
        self.reference = ref = build_reference(run.frames, run.stage_z, knot_step=self.knot_step,
                                               margin_px=self.margin_px, spin=self.spin,
                                               centre=centre)
        return {"spin": self.spin, "spin_centre": None if ref.centre is None else list(ref.centre),
                "method": "stack", "box": list(ref.box), "knot_step_um": ref.basis.h,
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
        last = None if self._last is None else self._match(frame, *self._last)
        searched = last is None or not self._settled(last)
        match = self._search(frame, last) if searched else last
        if not match.reason:
            self._last = (np.round(match.offset), match.spin)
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
        shift_se = np.sqrt(np.clip(np.diag(match.cov)[1:3], 0, None))
        # the scan's origin moved by the match: pivot + offset + R(spin) (origin - pivot)
        uv = ref.pivot + match.offset + rotation_matrix(match.spin) @ (self.uv_scan - ref.pivot)
        extra = {"stage_z_se": float(se[0]), "uv_se": se[1:3].tolist(),
                 "offset_se": shift_se.tolist(), "cov": cov.tolist(),
                 "cost_ratio": match.cost_ratio, "offset_px": match.offset.tolist(),
                 "iterations": match.iterations, "searched_frame": searched}
        R = np.full((3, 3), np.nan)
        if ref.n_params == 4:
            extra["spin_deg"] = float(np.degrees(match.spin))
            extra["spin_se_deg"] = float(np.degrees(se[3]))
            # the image turns with the world about the optical axis (u, v along x, y)
            R = rot_z(match.spin) @ self.R_scan
        return Estimate(stage_z=match.z, uv=uv, R=R, valid=not reason, reason=reason, extra=extra)

    def _search(self, frame, last):
        """The whole frame searched (:func:`locate`, with spin :func:`coarse_spin` about the
        last spin, without :func:`coarse_depth` there), then refined; the match at the last
        position where the search finds no better. Searched in z too even where the frame
        puts the object where the last match is: that match did not settle, and a shift
        found again says nothing of a depth caught in a local minimum."""
        ref = self.reference
        phi0 = 0.0 if self._last is None else self._last[1]
        offset = locate(ref, frame)
        if ref.n_params == 4:
            # near focus the spin's basin is narrow: a binned grid over the spin finds it
            phi_c, z_c = coarse_spin(ref, frame, offset, phi0, np.radians(self.spin_search_deg))
            match = refine(ref, frame, offset, z_c, phi0=phi_c, max_iter=self.max_iter)
        else:
            match = self._match(frame, offset, phi0)
        usable = last is not None and self._converged(last)
        if usable and (not self._converged(match) or last.cost_ratio < match.cost_ratio):
            return last                 # the search found no better match than the last's
        return match

    def _converged(self, m) -> bool:
        """A match that converged inside the stack's range (at whatever cost)."""
        lo, hi = self.reference.z_range
        return not m.reason and m.converged and lo < m.z < hi

    def _settled(self, m) -> bool:
        """A match that converged inside the range at a cost the noise explains."""
        return self._converged(m) and m.cost_ratio <= self._cost_limit()

    def _cost_limit(self) -> float:
        return 1.0 + self.max_cost_sigmas * self.reference.noise_spread

    def _match(self, frame, offset, phi0):
        """refine() from ``offset``, the spin ``phi0`` and the nearest knot there."""
        return refine(self.reference, frame, offset, phi0=phi0, max_iter=self.max_iter)

