"""The paper's methods as estimators of the plug-in protocol.

- :class:`GlobalDepthEstimator`: section II-C alone (whole-frame GDER,
  sum-of-Gaussians calibration, switching inverse).
- :class:`LocalDepthEstimator`: section II-D with the pose of the operator's
  clicks (eq. 8), as in the paper's Fig. 7 experiment where only the stage
  moves: GLVN in windows around the projected features, one Gaussian per
  feature, eq. (7) per frame.

Each is usable on real microscope frames: it needs frames, the stage log of a
calibration run, the microscope and the model (see
:mod:`estimators.protocol`).
"""
from __future__ import annotations

import numpy as np

from scenes.camera import project
from scenes.errors import ConfigError
from .depth import (GlobalDepthTracker, LocalDepthTracker, RigidSide, calibrate_global,
                    split_for_start,
                    calibrate_local, calibrate_phase_side_from_frames,
                    calibrate_window_side_from_frames,
                    focus_offset, global_sharpness, local_sharpness_series,
                    window_mean_deviation)
from .pose.phase import phase_side
from .pose.registration import register_features
from .pose.silhouette import render_silhouette
from .focus import measure as focus_measure
from .protocol import CalibrationRun, Estimate, InitialGuess, NotCalibrated

__all__ = ["GlobalDepthEstimator", "LocalDepthEstimator"]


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
    split : {"dominant", "start"}
        ``"dominant"`` (default, the paper): the two branches split at the
        calibration curve's highest peak. ``"start"`` (ours): each sequence
        splits at the peak climbed from its start stage position
        (:func:`estimators.depth.split_for_start`), for a sequence on the
        flanks of another face's peak; ``split_note`` says what was used.
    """

    def __init__(self, focus: str = "GDER", focus_params: dict | None = None, n_max: int = 4,
                 split: str = "dominant"):
        if split not in ("dominant", "start"):
            raise ConfigError("split", split, "expected 'dominant' or 'start'")
        self.split = split
        self.split_note = ""
        self.sequence_calibration = None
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
        return {"method": "global", "focus": self.focus, "phi": phi.tolist(),
                "stage_z": np.asarray(run.stage_z, float).tolist(),
                "calibration": self.calibration.to_dict()}

    def working_range(self) -> tuple[float, float]:
        """Stage range (um) the calibration can invert (its monotone range)."""
        if self.calibration is None:
            raise NotCalibrated("GlobalDepthEstimator.working_range: calibrate() first")
        return self.calibration.monotone_range

    def reset(self, guess: InitialGuess) -> None:
        if self.calibration is None:
            raise NotCalibrated("GlobalDepthEstimator.reset: calibrate() first")
        cal, self.split_note = self.calibration, "dominant peak"
        if self.split == "start":
            cal, self.split_note = split_for_start(self.calibration, guess.stage_z, n_max=self.n_max)
        self.sequence_calibration = cal
        self.tracker = GlobalDepthTracker(cal, z0=guess.stage_z)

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


class LocalDepthEstimator:
    """Local depth per feature (paper II-D) at the pose of the operator's clicks.

    Calibration (II-D.1) needs no ground truth: the pose of the static gear
    comes from the calibration run's clicks (eq. 8); the window of each
    feature sits at its projection; its sharpness over the scan is fitted by
    one Gaussian against ``k * stage_z`` (k = ``optics.axial_scale``, the
    focal shift per um of stage travel). The fitted centre b_i is where the
    feature is in focus, so its depth relative to the focal plane at a later
    frame is the eq. (7) solution minus b_i. Features whose fit fails stay
    NaN.

    Under parallel projection a tooth corner's window holds the whole
    vertical edge: the top and the bottom corner project to (nearly) the same
    pixels, and the window's sharpness peaks once per face. A single Gaussian
    fitted to the whole scan would straddle both peaks. The CAD model says
    where each feature must be in focus relative to the others: at
    k s_i = C - z_i (z_i its world height at the clicked pose). C is found
    by a matched filter over the windows of all the model's features, both
    faces (the C that maximises their summed, normalised sharpness at their
    predicted focus positions), and each tracked feature's Gaussian
    is fitted to the samples within ``fit_half_range`` um of its own
    predicted focus (default half the object's height).

    Limitation: while tracking, a window cannot tell which of its
    superimposed faces is sharp; a bottom corner's window reads the top
    face's sharpness when the top face is in focus. Reported depths are
    trustworthy for features near their own focus (within the calibrated
    range, status OK); the window-shift solver of the paper's larger-window
    extension (:func:`estimators.depth.solve_window_shift`, one rigid shift
    for all features of a window) is the way to use both faces at once.

    Parameters
    ----------
    features : str
        Feature-name pattern (``*`` separated parts), default the tooth-tip
        corners of the top face. Bottom-face corners can be chosen too, with
        the limitation below.
    window : int
        Window size in px (the paper's 15).
    focus : str
        Focus measure code (GLVN, the paper's normalised measure).
    branch_rule : {"zone", "previous"}
        How each feature's tracker tells eq. (7)'s two solutions apart (see
        :class:`estimators.depth.LocalDepthTracker`).
    rigid : bool
        Ours, beyond the paper: one side of focus for all features of the
        rigid body (:class:`estimators.depth.RigidSide`). Off: every feature
        decides alone (the paper).
    side_cue : {"window", "phase", "prediction"}
        Ours, with ``rigid``: a measured side of focus instead of the rigid
        rule's prediction, calibrated on the same scan. ``"window"``: each
        window's mean grey level, odd in defocus where the sharpness is even
        (:mod:`estimators.depth.window_side`); ``"phase"``: the sign of the
        whole gear's TIE phase inside its silhouette
        (:mod:`estimators.depth.phase_side`; it sees the side of the gear's
        mid-plane, not of one face's features); None: the prediction only.
        Where the cue does not decide, the prediction is the fallback. If the
        scan does not support the phase cue, the estimator runs without it
        and its calibration info says why (``phase_side_error``).
    side_hint_min_depth : float
        The measured side is taken only where the features' median ``|d|``
        is at least this (um; :class:`estimators.depth.RigidSide`); 0: always.
        Nearer the peak the two solutions' window means differ less than a
        pose or placement error moves them; with 1 um the paper's GLVN at
        15 px keeps the prediction's 0.37 um on the local experiment, where
        0 gives 0.51 um (``results/ablations/local-side-cue``).
    """

    def __init__(self, features: str = "*_tip_*_top", window: int = 15, focus: str = "GLVN",
                 branch_rule: str = "zone", fit_half_range: float | None = None, rigid: bool = True,
                 side_cue: str | None = "window", side_hint_min_depth: float = 1.0):
        self.pattern, self.window, self.focus, self.branch_rule = features, int(window), focus, branch_rule
        self.rigid = bool(rigid)
        if side_cue not in ("window", "phase", "prediction", None):
            raise ConfigError("side_cue", side_cue, "expected 'window', 'phase' or 'prediction'")
        self.side_cue = None if side_cue == "prediction" else side_cue
        if not (np.isfinite(side_hint_min_depth) and side_hint_min_depth >= 0):
            raise ConfigError("side_hint_min_depth", side_hint_min_depth, "must be a finite depth >= 0 um")
        self.side_hint_min_depth = float(side_hint_min_depth)
        self.phase_calibration = self.window_cue = None
        self.fit_half_range = fit_half_range
        self.calibration = None

    def _pose(self, clicks, microscope, model):
        if clicks is None:
            raise ValueError("LocalDepthEstimator needs the operator's clicks to place its windows")
        reg = register_features(model, clicks.names, clicks.uv, microscope)
        return reg.R, np.array([reg.t[0], reg.t[1], 0.0])

    def calibrate(self, run: CalibrationRun) -> dict:
        model, micro = run.model, run.microscope
        self.names = model.select(self.pattern)
        if not self.names:
            raise ValueError(f"features = {self.pattern!r} selects no model feature")
        self.idx = model.feature_index(self.names)
        R, t = self._pose(run.clicks, micro, model)
        uv = project(model.feature_points[self.idx], R, t, micro)
        phi = local_sharpness_series(run.frames, uv, size=self.window, code=self.focus)
        k = micro.optics.axial_scale
        zk = k * np.asarray(run.stage_z, float)
        zw = (model.feature_points[self.idx] @ R.T)[:, 2]           # world heights at the pose
        # C from the windows of every model feature (both faces), so that the
        # faces' peaks are told apart even when only one face is tracked
        uv_all = project(model.feature_points, R, t, micro)
        phi_all = local_sharpness_series(run.frames, uv_all, size=self.window, code=self.focus)
        fo = focus_offset(phi_all, zk, (model.feature_points @ R.T)[:, 2], fitted=self.idx)
        C = fo.C
        half = self.fit_half_range if self.fit_half_range is not None else 0.5 * float(np.ptp(
            model.mesh.vertices @ R.T, axis=0)[2])
        near = np.abs(zk[:, None] - (C - zw)[None, :]) <= half
        self.calibration = calibrate_local(np.where(near, phi, np.nan), zk, self.names,
                                           focus_code=self.focus, window_size=self.window)
        self.k, self.C = k, C
        cue_info = {}
        if self.rigid and self.side_cue == "window":
            self.window_cue, means = calibrate_window_side_from_frames(
                run.frames, uv, self.window, zk, self.calibration.b)
            cue_info["window_mean"] = np.where(np.isfinite(means), means, None).tolist()
        if self.rigid and self.side_cue == "phase":
            mask = render_silhouette(model, R, t, micro, shape=micro.camera.shape, fill_holes=True)
            pc, signs, snr, err = calibrate_phase_side_from_frames(run.frames, run.stage_z, mask)
            self.phase_calibration = pc
            cue_info = {"phase_sign": signs.tolist(),
                        "phase_snr": np.where(np.isfinite(snr), snr, None).tolist()}
            if pc is not None:
                cue_info.update(phase_flip_stage=pc.flip_stage, phase_polarity=pc.polarity,
                                phase_frames_used=pc.n_used, phase_frames_wrong=pc.n_wrong)
            else:
                cue_info["phase_side_error"] = err
        return {"method": "local", "focus": self.focus, "window": self.window, **cue_info,
                "features": self.names, "stage_z": np.asarray(run.stage_z, float).tolist(),
                "phi": np.where(np.isfinite(phi), phi, None).tolist(),
                "a": self.calibration.a.tolist(), "b_depth": self.calibration.b.tolist(),
                "c": self.calibration.c.tolist(), "success": self.calibration.success.tolist(),
                "axial_scale": k, "focus_offset": fo.to_dict(), "fit_half_range": half}

    def working_range(self) -> tuple[float, float]:
        """Stage range (um) over which the calibrated features' sharpness changes:
        the features' median focus position +- 2 median Gaussian widths."""
        if self.calibration is None:
            raise NotCalibrated("LocalDepthEstimator.working_range: calibrate() first")
        ok = self.calibration.success
        b = float(np.median(self.calibration.b[ok])) / self.k
        c = float(np.median(self.calibration.c[ok])) / self.k
        return b - 2 * c, b + 2 * c

    def in_range(self, depth: np.ndarray) -> np.ndarray:
        """(..., F) bool: a depth within 2 widths of its feature's focus (the
        calibrated range where eq. 7 is informative); False for features the
        estimator does not track and for NaN. A scorer passes the
        estimator's own depths, so that the range is what the estimator
        knows, never the truth."""
        d = np.asarray(depth, float)
        out = np.zeros(d.shape, bool)
        c = np.where(self.calibration.success, self.calibration.c, np.nan)
        out[..., self.idx] = np.abs(d[..., self.idx]) <= 2 * c
        return out

    def reset(self, guess: InitialGuess) -> None:
        if self.calibration is None:
            raise NotCalibrated("LocalDepthEstimator.reset: calibrate() first")
        self.model, self.micro = guess.model, guess.microscope
        self.R, self.t = self._pose(guess.clicks, guess.microscope, guess.model)
        z0 = self.k * float(guess.stage_z) if guess.stage_z is not None else self.calibration.b
        self.tracker = LocalDepthTracker(self.calibration, self.model.feature_points[self.idx], self.micro,
                                         z0=z0, branch_rule=self.branch_rule)
        self.F = len(guess.model.feature_names)
        ok = self.calibration.success
        d0 = np.broadcast_to(np.asarray(z0, float), self.calibration.b.shape) - self.calibration.b
        self._side = RigidSide(float(np.median(d0[ok])) if ok.any() else 0.0,
                               hint_min_depth=self.side_hint_min_depth)
        self._mask = None
        if self.side_cue == "phase" and self.phase_calibration is not None:
            self._mask = render_silhouette(self.model, self.R, self.t, self.micro,
                                           shape=self.micro.camera.shape, fill_holes=True)
            self._flip = self.k * self.phase_calibration.flip_stage - self.calibration.b

    def estimate(self, frame: np.ndarray) -> Estimate:
        a = np.asarray(frame)
        if a.ndim != 2 or a.shape != self.micro.camera.shape:
            return Estimate(valid=False, reason=f"frame of shape {a.shape}, expected {self.micro.camera.shape}")
        est = self.tracker.update(a, self.R, self.t)
        depth = np.full(self.F, np.nan)
        b = self.calibration.b
        d = est.z - b
        d[~est.valid] = np.nan      # held (the paper's "static") and invalid features: no fresh depth
        side = hint = None
        sgn, q = 0, float("nan")
        if self.rigid:
            if self.side_cue == "window" and self.window_cue is not None:
                means = window_mean_deviation(a, est.uv, self.window)   # the windows just measured
                hint, _ = self.window_cue.side_hint(d, means)
            elif self._mask is not None:
                sgn, q = phase_side(a, self._mask)
                hint = self.phase_calibration.side_hint(d, self._flip, sgn, q)
            d, side = self._side.apply(d, self.tracker, hint=hint)
        depth[self.idx] = d
        uv = project(np.zeros((1, 3)), self.R, self.t, self.micro)[0]
        return Estimate(uv=uv, R=self.R, feature_depth=depth, valid=bool(np.isfinite(d).any()),
                        reason="" if np.isfinite(d).any() else "no feature's depth could be estimated",
                        extra={"phi": est.phi.tolist(), "status": est.status.tolist(),
                               "held": int(est.held.sum()),
                               "held_depth": (est.z - self.calibration.b).tolist(),
                               "common_side": side, "phase_sign": int(sgn),
                               "phase_snr": float(q) if np.isfinite(q) else None,
                               "side_hint": hint})
