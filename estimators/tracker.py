"""The paper's methods combined: a 6-DoF tracker with its state explicit.

:class:`PaperTracker` implements the plug-in protocol
(:mod:`estimators.protocol`) with the methods of the paper, one frame at a
time:

1. **contour** (II-E.1): the filled outer contour of the object and its
   centroid (:func:`estimators.pose.extract_contour`);
2. **orientation** (II-E.3): online template matching from the Kalman
   prediction, templates placed on the contour's centroid
   (:class:`~estimators.pose.TemplateOrientationEstimator`);
3. **Kalman filter**: constant-velocity model of (t_x, t_y, rotation vector)
   (:func:`~estimators.pose.pose_constant_velocity_model`, z not measured),
   updated with the template pose; its posterior is the reported pose;
4. **local depth** (II-D): windows (15 px) at the CAD features projected
   with that pose, GLVN, eq. (7) per feature
   (:class:`~estimators.depth.LocalDepthTracker`);
5. **global depth** (II-C): GDER of the frame (or of a fixed-size box around
   the object), the switching inverse of eqs. (5)-(6)
   (:class:`~estimators.depth.GlobalDepthTracker`): the stage position.

Calibration (:meth:`PaperTracker.calibrate`) on an up-and-down stage scan of
the static object, with the stage log and the operator's clicks on frame 0:
the pose of the static object (registration, eq. 8, refined by the
templates), the global model (eq. 4 and its one-sided inverses) and one
Gaussian per feature window. The local Gaussians are fitted against stage z,
then expressed in depth relative to the focal plane **without ground truth**:
the fitted centre b_i is the stage position where feature i is in focus, and
a feature riding the stage has depth ``k (s - b_i)`` with ``k =
microscope.optics.axial_scale`` (the oil-to-water focal shift, about 0.88), so
in depth units the Gaussian has centre 0 and width ``k c_i``.

Conventions: um, px (u, v) = (col, row), poses (R, t) model to world; depth
of a feature = its world z minus the focal plane's, positive beyond it.
t_z is not observable under the parallel projection and is reported NaN; the
global method gives the stage position (``Estimate.stage_z``) and the local
one each feature's depth (``Estimate.feature_depth``).

The mirror ambiguity (the tilt sign, invisible in a silhouette of the gear)
is settled by focus where focus can see it: at calibration by the fitted
in-focus stage positions b_i (feature heights are ``-k b_i`` up to a
constant), at reset by the window sharpness of the first frame against the
calibrated Gaussians (one common depth shift per candidate, the better fit
wins). Otherwise the candidate nearest the prior (the calibration pose) is
kept and ``extra["ambiguous"]`` says so. While tracking, the template
search keeps the member of the pair nearest the Kalman prediction.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from scenes.camera import Microscope, project
from scenes.geometry import rot_z
from scenes.errors import ConfigError
from scenes.jsonable import jsonable
from scenes.model import ObjectModel

from .depth import (HELD, INVALID, OK, PEAK, UNCALIBRATED, GlobalDepthTracker,
                    LocalDepthCalibration, LocalDepthTracker, calibrate_global, calibrate_local,
                    split_for_start,
                    focus_offset, RigidSide, calibrate_phase_side_from_frames,
                    calibrate_window_side_from_frames,
                    local_sharpness, local_sharpness_series, window_mean_deviation)
from .focus import get as focus_get, measure as focus_measure, measure_frames
from .pose.contour_offset import fit_contour_offset
from .pose.spin import annulus_of, measure_spin, symmetry_order
from .pose.symmetry_centre import symmetry_centre
from .pose.tilt import TwoFaceTilt
from .pose.phase import phase_side
from .pose import (KalmanFilter, TemplateOrientationEstimator, extract_contour, mirror_twin,
                   pose_constant_velocity_model, pose_to_measurement, recentre,
                   register_features, state_to_pose, symmetric_geodesic_deg)
from .protocol import CalibrationRun, Estimate, InitialGuess, NotCalibrated

__all__ = ["TrackerState", "PaperTracker", "depth_calibration_from_stage"]

_MEASURED = ("x", "y", "rx", "ry", "rz")
_MEAS_IDX = [0, 1, 3, 4, 5]          # of pose_to_measurement's (x, y, z, rx, ry, rz)


# ---------------------------------------------------------------- helpers

def depth_calibration_from_stage(cal: LocalDepthCalibration, k: float) -> LocalDepthCalibration:
    """Local Gaussians fitted against stage z, re-expressed in feature depth.

    A feature riding the stage is in focus at the fitted centre b_i (stage
    um); its depth relative to the focal plane is ``k (s - b_i)`` (``k`` the
    stage-to-focus factor, ``Optics.axial_scale``). So in depth units the
    Gaussian of feature i has centre 0 and width ``k c_i``; amplitude,
    baseline and fit quality (sharpness units) are unchanged, and the
    calibrated range becomes ``k (range - b_i)``.

    Parameters
    ----------
    cal : LocalDepthCalibration
        Fitted with stage positions (um) as the depth argument.
    k : float
        Focal-plane shift per um of stage travel (> 0).

    Returns
    -------
    LocalDepthCalibration
        In depth units (um, relative to the focal plane).
    """
    if not (np.isfinite(k) and k > 0):
        raise ConfigError("axial_scale", k, "must be a finite factor > 0")
    b = cal.b
    rng = k * (cal.depth_range - b[:, None])
    return replace(cal, b=np.where(np.isfinite(b), 0.0, np.nan), c=k * cal.c,
                   depth_range=rng, a=cal.a.copy(), offset=cal.offset.copy(),
                   rmse=cal.rmse.copy(), r2=cal.r2.copy(), n_points=cal.n_points.copy(),
                   success=cal.success.copy(), messages=list(cal.messages))


def _flag(name: str, v) -> bool:
    """A boolean option, or a ConfigError naming it."""
    if not isinstance(v, (bool, np.bool_)):
        raise ConfigError(name, v, "must be True or False")
    return bool(v)


def _positive(name: str, v, what: str = "number", unit: str = "") -> float:
    """A finite option > 0, or a ConfigError naming it."""
    if not (isinstance(v, (int, float, np.integer, np.floating)) and np.isfinite(v) and v > 0):
        raise ConfigError(name, v, f"must be a finite {what} > 0{unit}")
    return float(v)


@dataclass
class TrackerState:
    """What :class:`PaperTracker` carries from one frame to the next.

    A snapshot (copies): reading it does not change the tracker.

    Attributes
    ----------
    frame : int
        Frames seen since ``reset`` (valid or not).
    n_valid : int
        Frames with a valid estimate.
    missed : int
        Consecutive invalid frames since the last valid one (the Kalman
        filter predicts over them on the next valid frame).
    R : (3, 3) ndarray
        Current orientation (model to world), the Kalman posterior.
    t : (3,) ndarray
        Current translation (um); ``t[2]`` NaN (not observable).
    uv : (2,) ndarray
        Projection of the model origin (px).
    kalman_x : (12,) ndarray
        Kalman state: t (um), rotation vector r (rad) about ``R_ref``, their
        rates per frame interval ``dt``.
    kalman_P : (12, 12) ndarray
        Its covariance.
    R_ref : (3, 3) ndarray
        Reference rotation of the rotation-vector chart (R = exp([r]) R_ref).
    stage_z : float
        Last stage estimate (stage um, the global one fused with the local
        depths' with ``stage_fusion``; NaN before the first).
    global_branch : int
        Inverse branch of the global tracker (1: z <= z_s, 2: z > z_s).
    global_phi : float
        Last global sharpness.
    feature_depth : (F,) ndarray
        The local tracker's current depths (um, relative to the focal plane)
        of all model features, NaN for features not tracked (held values kept).
    feature_status : (F,) int ndarray
        Last status per feature (``estimators.depth`` OK/HELD/PEAK/INVALID/
        UNCALIBRATED; -1 not tracked).
    ambiguous : bool
        The mirror twin of the pose could not be ruled out.
    reason : str
        Reason of the last frame ("" if fine).
    global_split : float
        The split depth z_s of the sequence's global calibration (stage um).
    global_branch_is_guess : bool
        The global branch is still a guess (a start inside the peak zone).
    contour_bias_px : (2,) ndarray
        The contour centroid's offset taken off the last frame's centroid
        (px; see ``PaperTracker(contour_bias=...)``).
    """

    frame: int
    n_valid: int
    missed: int
    R: np.ndarray
    t: np.ndarray
    uv: np.ndarray
    kalman_x: np.ndarray
    kalman_P: np.ndarray
    R_ref: np.ndarray
    stage_z: float
    global_branch: int
    global_phi: float
    feature_depth: np.ndarray
    feature_status: np.ndarray
    ambiguous: bool = False
    reason: str = ""
    global_split: float = float("nan")
    global_branch_is_guess: bool = False
    contour_bias_px: np.ndarray = None


# ---------------------------------------------------------------- the tracker

class PaperTracker:
    """The paper's global + local depth, contour, templates and Kalman filter.

    Parameters
    ----------
    global_focus : str
        Focus measure of the global method (GDER, eq. 3).
    global_focus_params : dict, optional
        Its parameters (default for GDER: ``{"sigma": 2.5}`` px, as the global
        method; the ablation `results/ablations/tracker-gder` measured it).
    global_region : {"object", "frame"}
        ``"object"`` (default): the global measure is taken on a box of fixed
        size around the object (its projected extent at calibration plus
        ``region_margin_px`` on each side), centred on the object in every
        frame, the same box in calibration and tracking. ``"frame"``: the
        whole frame, as in the paper. The box costs a fraction of the whole
        frame's GDER (about 0.6 vs 5 ms at 640x480) and keeps the calibration
        valid when the object moves; it leaves out the background, whose
        gradient energy (noise, dust) only adds a constant. Its size is fixed
        because GDER is an average over the region: a box that grew and
        shrank with the object would move phi by itself.
    region_margin_px : int
        Margin of the object box (px).
    n_max : int
        Largest number of Gaussians of the global fit (eq. 4).
    local_features : str or list of str
        Features whose windows are tracked: a pattern for
        ``ObjectModel.select`` (default ``"*_top"``: the corners of the
        gear's top face) or a list of names. At small tilts the bottom-face
        corners project within a few px of the top-face ones: their windows
        coincide and focus cannot tell them apart.
    window_size : int
        Local window side (px), 15 as in the paper.
    local_focus : str
        Focus measure of the windows (GLVN, II-D.1).
    local_focus_params : dict, optional
    local_offset : bool
        Fit a constant baseline in each local Gaussian (the GLVN of a window
        out of focus is not zero: noise and blurred edges remain).
    branch_rule : {"zone", "previous"}
        Side of eq. (7)'s two solutions (see :class:`LocalDepthTracker`).
    hold_fraction : float
        Window sharpness within this fraction of the amplitude above the
        baseline is the Gaussian's tail: the feature is HELD (reported NaN).
    dt : float
        Frame interval of the Kalman model (default 1: rates per frame).
    q_pos, q_rot : float
        White-noise acceleration densities (um^2 / dt^3, rad^2 / dt^3).
    r_pos, r_rot : float
        Measurement std of the template pose: t_x, t_y (um) and rotation (rad).
    orientation_params : dict, optional
        Options of the per-frame :class:`TemplateOrientationEstimator`
        (default ``max_templates=100``: a tracking update needs about 60; a
        poor mask would otherwise spend the estimator's 600 and 100 ms).
    init_orientation_params : dict, optional
        Options of the template search at calibration and reset (from the
        registration; default step 1 deg, axes and diagonals).
    contour_params : dict, optional
        Options of :func:`extract_contour`; default ``threshold="otsu"``
        (Otsu's threshold on the deviation energy, floored at half the noise
        threshold): the noise estimate from neighbouring-pixel differences
        underestimates spatially correlated noise (Monte Carlo noise after
        the PSF of rendered frames, which then fills the whole frame at the
        5-sigma default), while Otsu adapts to the object's rim.
    local_fit_half_range : {"auto"} or float or None
        Under parallel projection a corner's window holds the whole vertical
        edge: a top and a bottom corner project to (nearly) the same pixels
        and the window's sharpness peaks once per face. With a value, each
        local Gaussian is fitted only to the calibration samples within this
        distance (um, in k s units) of the feature's predicted focus
        ``(C - z_i) / k``: z_i its height at the calibration pose and C
        found by a matched filter over the windows of all model features
        (both faces), as :class:`estimators.paper.LocalDepthEstimator` does.
        ``"auto"`` (default): half the object's height at the pose. None:
        fit the whole scan (the paper's plain II-D.1).
    min_template_score : float
        A template result with a lower IoU against the contour mask (a mask
        swollen by a defocus halo, clutter), or one that moved more than
        ``max_template_step_deg`` from the Kalman prediction, is not used:
        the orientation is the prediction and only the position is measured
        (the contour centroid, corrected by the predicted silhouette's
        centroid offset); ``extra["template_accepted"]`` and ``reason`` say
        so. At the first frame a refinement scoring lower, or moving more
        than ``max_init_move_deg`` from the registration, is dropped and the
        clicked orientation kept.
    max_template_step_deg, max_init_move_deg : float
        See ``min_template_score`` (deg). The per-frame search is confined
        to ``max_template_step_deg`` of the prediction (a trust region: a
        result beyond it would be rejected).
    template_search_margin : float or None
        The per-frame search is skipped when the template at the prediction
        scores below ``min_template_score - template_search_margin`` (0.05):
        on masks that far from any silhouette (the phase mask of a gear well
        out of focus, IoU 0.7-0.85 on the rendered sequences) a search inside
        the trust region does not reach the accepted score, and would cost
        the budget of templates for nothing. The result is then rejected as
        any low score is (``reason`` says "not searched"). None: always search.
    contour_region : {"object", "frame"}
        ``"object"`` (default): the contour is extracted on a crop of the
        last valid contour's detected region (its rims and halos, before the
        boundary moves inwards: ``ContourResult.region_bbox``) plus
        ``contour_margin_px`` (40 px), with the whole frame's background
        level; if the crop holds no valid object the whole frame is searched
        (so a bad frame is judged on the whole frame). About half the cost
        of the whole frame's filters. ``"frame"``: always the whole frame.
    local_max_height_misfit_um : float or None
        A local fit whose in-focus position is more than this (2 um, in
        depth) from where the CAD heights put it given the other features
        (the median of ``-k b_i - z_i``) is marked uncalibrated: its window
        has fitted another face's peak (ours; on `orientation` 8 of the 16
        top-face root corners, 3.5-5 um off, whose depths carried 3-5 um
        biases: the tracker's per-feature depth 1.94 -> 0.69 um, its stage z
        0.41 -> 0.19 um). None: off.
    local_min_r2 : float
        A local fit with a lower coefficient of determination, or whose
        centre b_i is not strictly inside the scanned stage range, is marked
        uncalibrated (its feature is not tracked; the reason is in its
        ``messages`` entry).
    mirror_chi2 : float
        At calibration and reset, focus decides between a pose and its
        mirror twin when the worse candidate's residual sum exceeds the
        better one's by more than ``mirror_chi2`` times the better one's
        residual variance per feature (an F-test-like gap, as the
        registration's ``ambiguity_chi2``); otherwise the prior's choice
        stands and the pose is flagged ambiguous.
    shift_search_um : float
        At reset, the origin's depth is searched within this distance of its
        prior (from the start stage position and the calibration, assuming
        the object rides the stage as it did in calibration).
    click_sigma_px : float, optional
        Click noise for the registration's ambiguity test (estimated if None).
    rigid : bool
        One side of focus for all local features of the rigid body
        (:class:`estimators.depth.RigidSide`, ours); off: each feature alone.
    global_side_cue : {"local_guess", "local", "phase", None}
        The global method's branch (eqs. 5-6: which side of the split z_s)
        measured by other means where they decide it; elsewhere the
        switching rules. ``"local_guess"`` (default): as ``"local"``, but only
        while the global branch is a guess
        (:attr:`estimators.depth.GlobalDepthTracker.branch_is_guess`: the
        sequence starts inside the peak zone, where the sharpness cannot tell
        which way the stage moves) and the local side came from the
        window-mean cue this frame (``side_cue="window"``, at least
        ``side_hint_min_depth`` from focus); on `orientation` (which starts at a peak) the
        stage z goes from 2.84 to 1.22 um, elsewhere nothing changes.
        ``"local"``: on every frame, the branch whose candidate depth is
        nearer the stage position the fresh local depths put the object at
        (the median of ``z_i / k + b_i``: depth ``z_i = k (s - b_i)``, b_i the
        feature's in-focus stage position), when the two candidates are more
        than ``global_cue_min_gap`` apart. ``"phase"``: the sign of the
        gear's TIE phase inside its silhouette at the current pose
        (:func:`estimators.pose.phase.phase_side`), with the flip fitted on
        the calibration scan (:func:`estimators.depth.calibrate_phase_side`).
        None (or ``"none"``): the rules only (the paper).
    global_cue_min_gap : float
        See ``global_side_cue="local"`` (stage um, 2.0).
    contour_bias : {"calibrated", "reset", None}
        The contour centroid's offset from the object (the defocused image
        of a transparent, tilted gear sits beside it and slides with
        defocus), taken off every centroid. ``"calibrated"`` (default, ours):
        measured on every calibration frame against the clicked position
        (:func:`estimators.pose.fit_contour_offset`: a running median over
        +-``contour_bias_window_um`` of stage; :attr:`contour_offset_curve`,
        ``calibrate()["contour_offset"]``), read at the last stage estimate
        while the orientation's axis is within ``contour_bias_max_deg`` of the
        calibration's (the offset follows the tilt, not a spin about the
        axis), else the first frame's offset as with ``"reset"``; on the `orientation` sequence the 2-D
        error falls from 1.7 to 1.1 px. ``"reset"``: at the first frame the
        contour centroid is compared with where the clicked pose puts the
        object's silhouette centroid, and that offset is taken off every
        later centroid (2.9 -> 1.7 px); ``last_reset["contour_bias_px"]``
        holds it. Taken only where it exceeds 3 standard errors of the
        clicked position (sigma sqrt(2 / clicks), sigma the registration's
        click noise), and only for an unambiguous registration, since an
        unbiased contour locates the object better than the clicks; at
        calibration the windows then sit at the clicked position too. Valid
        while the offset stays what it was at the start (the same pose,
        similar defocus). None: the centroid as measured.
    contour_bias_max_deg : float
        See ``contour_bias="calibrated"`` (5 deg between the model z axes).
        Without an unambiguous registration at calibration the offsets are
        measured against the template pose on the sharpest frame, so the
        curve holds the changes from that frame's offset only.
    contour_bias_window_um : float
        Half width of the calibrated curve's stage window (2 um: of the
        order of the tracker's stage error, so that a stage estimate 1-2 um
        off does not read a steep part of the curve; on the `orientation`
        sequence 1 um gives 1.28 px, 2 um 1.08 px, 3 um 0.96 px, and the
        curve flattens towards a constant).
    global_split : {"start", "dominant"}
        Where the global model is split into its two branches for a
        sequence. ``"dominant"``: at the fitted model's highest peak (the
        paper). ``"start"`` (default, ours): at the peak reached by climbing
        the model from the sequence's start stage position
        (``InitialGuess.stage_z``; :func:`estimators.depth.calibrate_global`
        ``split_near``), which is the dominant one unless the sequence starts
        on the flank of another face's peak; ``sequence_global_calibration``
        and ``last_reset["global_split"]`` hold what was used.
    side_cue : {"window", "prediction"}
        With ``rigid``: the side measured from each window's mean grey level
        (odd in defocus; :mod:`estimators.depth.window_side`), calibrated on
        the scan at the calibration pose, instead of the rigid rule's
        prediction where it decides; ``"prediction"`` (or None): the
        prediction only.
    side_hint_min_depth : float
        The cue is taken only where the features' median ``|d|`` is at
        least this (um; see :class:`estimators.paper.LocalDepthEstimator`).
    spin_cue : bool
        When the templates are rejected, measure the rotation about the
        optical axis from the teeth's N-th angular harmonic
        (:func:`estimators.pose.spin.measure_spin`; True by default, ours):
        rotate-translate 13.8 -> 6.6 deg. The measurement is modulo 180/N
        and enters the Kalman filter along the optical axis only.
    spin_sigma_scale_deg, spin_min_amplitude, spin_max_step_deg : float
        Its noise ``spin_sigma_scale_deg / |c|`` (0.15 deg), the gate on the
        coefficient's magnitude |c| (0.02) and on the step from the
        prediction (6 deg, and at most 45/N: half the aliasing period).
    tilt_cue : bool
        When the templates are rejected, also measure the out-of-plane tilt
        with the two-face image model (:class:`estimators.pose.tilt.TwoFaceTilt`;
        objects with two flat faces along the model's z, e.g. the gear), the
        near face chosen from the last stage estimate against the calibration
        (each cap's in-focus stage from the features' and the caps' heights).
        An accepted tilt enters the Kalman filter across the optical axis
        with standard deviation ``tilt_sigma_deg`` (1.5 deg). False by default
        (about 50 ms per frame; results/benchmarks/tilt.md).
    position : {"symmetry", "contour"}
        Where the position measurement comes from. ``"symmetry"`` (default,
        ours): the image's centre of N-fold symmetry
        (:func:`estimators.pose.symmetry_centre.symmetry_centre`, N the
        model's rotational order) less its offset from the origin's
        projection, calibrated against the stage on the calibration scan
        (running median over +-``symmetry_window_um``); its level moved by
        the first frame's clicks weighted by the two registrations' standard
        errors. Used while the model axis is within ``contour_bias_max_deg``
        of the calibration's, the frame is no more asymmetric than
        ``symmetry_residual_factor`` times the calibration's 95th percentile
        (another pose: on `rotate-translate` the tilted frames are 4-8 times
        the flat calibration's) and the global branch is known; else the
        contour centroid as before. On `orientation` the 2-D error falls
        from 0.95 to 0.40 px (the calibration clicks' standard error is
        sigma sqrt(2 / N) = 0.5 px). ``"contour"``: the contour centroid.
        The model's rotational order must be 3 or more.
    symmetry_window_um, r_symmetry, symmetry_residual_factor : float
        Its curve's stage window (1 um: the offsets are smooth, the up and
        down passes within 0.1 px), its measurement noise in the Kalman
        filter (0.02 um) and the asymmetry gate's factor (1.5).
    stage_fusion : bool
        ``Estimate.stage_z`` as the inverse-variance mean of the global
        estimate and the stage the fresh local depths put the object at
        (True by default, ours; :meth:`_fused_stage`): the global variance
        from the sharpness noise over the model's slope, so on a plateau
        of the sharpness curve the local depths decide; the local stage is
        used only within ``stage_fusion_max_gap_um`` (3 um) of the global
        one and where the model at it agrees with the frame's sharpness
        within 3 noise. `orientation` 1.22 -> 0.19 um.
    stage_fusion_max_gap_um, stage_fusion_floor_um : float
        The gap (3 um) and the local stage's least standard error (0.1 um).
    r_centroid : float
        Measurement noise (um, std) of the contour centroid, the position the
        filter measures when the template result is rejected; a defocused
        transparent object's halo moves it by several pixels.

    Attributes
    ----------
    global_calibration : GlobalDepthCalibration or None
    local_calibration : LocalDepthCalibration or None
        In depth units (centre 0, width k c_i), what the local tracker uses.
    local_calibration_stage : LocalDepthCalibration or None
        The same fits in stage units (centre b_i = in-focus stage position).
    calibration_pose : (R, t) or None
        Pose of the static calibration object (t_z NaN).
    """

    def __init__(self, *, global_focus: str = "GDER", global_focus_params: dict | None = None,
                 global_region: str = "object", region_margin_px: int = 24, n_max: int = 4,
                 local_features="*_top", window_size: int = 15, local_focus: str = "GLVN",
                 local_focus_params: dict | None = None, local_offset: bool = True,
                 branch_rule: str = "zone", hold_fraction: float = 0.05, dt: float = 1.0,
                 q_pos: float = 1e-3, q_rot: float = 1e-5, r_pos: float = 0.01,
                 r_rot: float = math.radians(0.1), orientation_params: dict | None = None,
                 init_orientation_params: dict | None = None,
                 contour_params: dict | None = None, local_min_r2: float = 0.5,
                 local_fit_half_range="auto", min_template_score: float = 0.9,
                 max_template_step_deg: float = 3.0, max_init_move_deg: float = 10.0,
                 template_search_margin: float | None = 0.05,
                 contour_region: str = "object", contour_margin_px: int = 40,
                 mirror_chi2: float = 9.0, shift_search_um: float = 1.5,
                 click_sigma_px: float | None = None, rigid: bool = True,
                 r_centroid: float = 0.3, side_cue: str | None = "window",
                 side_hint_min_depth: float = 1.0,
                 global_side_cue: str | None = "local_guess", global_cue_min_gap: float = 2.0,
                 global_split: str = "start", contour_bias: str | None = "calibrated",
                 contour_bias_max_deg: float = 5.0, contour_bias_window_um: float = 2.0,
                 spin_cue: bool = True, spin_sigma_scale_deg: float = 0.15,
                 spin_min_amplitude: float = 0.02, spin_max_step_deg: float = 6.0,
                 tilt_cue: bool = False, tilt_sigma_deg: float = 1.5,
                 stage_fusion: bool = True, stage_fusion_max_gap_um: float = 3.0,
                 stage_fusion_floor_um: float = 0.1,
                 local_max_height_misfit_um: float | None = 2.0,
                 position: str = "symmetry", symmetry_window_um: float = 1.0,
                 r_symmetry: float = 0.02, symmetry_residual_factor: float = 1.5):
        focus_get(global_focus)
        focus_get(local_focus)
        if global_region not in ("object", "frame"):
            raise ConfigError("global_region", global_region, "must be 'object' or 'frame'")
        if not (isinstance(region_margin_px, (int, np.integer)) and region_margin_px >= 0):
            raise ConfigError("region_margin_px", region_margin_px, "must be an integer >= 0 px")
        for name, v in (("dt", dt), ("q_pos", q_pos), ("q_rot", q_rot), ("r_pos", r_pos),
                        ("r_rot", r_rot)):
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be a finite number > 0")
        if not (np.isfinite(mirror_chi2) and mirror_chi2 > 0):
            raise ConfigError("mirror_chi2", mirror_chi2, "must be a finite number > 0")
        self.global_focus = global_focus
        # GDER's width: 2.5 px, as the global method's (results/ablations/tracker-gder:
        # rotate-translate stage z 3.16 -> 2.23 um against the measure's 1 px default)
        self.global_focus_params = dict(global_focus_params if global_focus_params is not None
                                        else ({"sigma": 2.5} if global_focus.upper() == "GDER" else {}))
        self.global_region = global_region
        self.region_margin_px = int(region_margin_px)
        self.n_max = int(n_max)
        self.local_features = local_features
        self.window_size = int(window_size)
        self.local_focus = local_focus
        self.local_focus_params = dict(local_focus_params or {})
        self.local_offset = bool(local_offset)
        self.branch_rule = branch_rule
        self.hold_fraction = float(hold_fraction)
        self.dt = float(dt)
        self.rigid = bool(rigid)
        if side_cue not in ("window", "prediction", None):
            raise ConfigError("side_cue", side_cue, "expected 'window' or 'prediction'")
        self.side_cue = None if side_cue == "prediction" else side_cue
        if not (np.isfinite(side_hint_min_depth) and side_hint_min_depth >= 0):
            raise ConfigError("side_hint_min_depth", side_hint_min_depth, "must be a finite depth >= 0 um")
        self.side_hint_min_depth = float(side_hint_min_depth)
        self.window_cue = None
        if isinstance(global_side_cue, str) and global_side_cue.lower() == "none":
            global_side_cue = None          # (as a TOML ablation spells it)
        if global_side_cue not in ("local", "local_guess", "phase", None):
            raise ConfigError("global_side_cue", global_side_cue,
                              "expected 'local', 'local_guess', 'phase' or None")
        self.global_side_cue = global_side_cue
        if not (np.isfinite(global_cue_min_gap) and global_cue_min_gap >= 0):
            raise ConfigError("global_cue_min_gap", global_cue_min_gap, "must be a distance >= 0 um")
        self.global_cue_min_gap = float(global_cue_min_gap)
        if global_split not in ("start", "dominant"):
            raise ConfigError("global_split", global_split, "expected 'start' or 'dominant'")
        self.global_split = global_split
        if isinstance(contour_bias, str) and contour_bias.lower() == "none":
            contour_bias = None
        if contour_bias not in ("calibrated", "reset", None):
            raise ConfigError("contour_bias", contour_bias, "expected 'calibrated', 'reset' or None")
        self.contour_bias = contour_bias
        if not (np.isfinite(contour_bias_max_deg) and contour_bias_max_deg >= 0):
            raise ConfigError("contour_bias_max_deg", contour_bias_max_deg,
                              "must be a finite angle >= 0 deg")
        self.contour_bias_max_deg = float(contour_bias_max_deg)
        self.contour_bias_window_um = _positive("contour_bias_window_um", contour_bias_window_um,
                                                "distance", " um")
        self.contour_offset_curve = None
        self.spin_cue = _flag("spin_cue", spin_cue)
        self.spin_sigma_scale_deg = _positive("spin_sigma_scale_deg", spin_sigma_scale_deg)
        self.spin_min_amplitude = _positive("spin_min_amplitude", spin_min_amplitude)
        self.spin_max_step_deg = _positive("spin_max_step_deg", spin_max_step_deg)
        self._spin_order = 1
        self.tilt_cue = _flag("tilt_cue", tilt_cue)
        self.tilt_sigma_deg = _positive("tilt_sigma_deg", tilt_sigma_deg, "angle", " deg")
        self._tilt = None
        self.stage_fusion = _flag("stage_fusion", stage_fusion)
        self.stage_fusion_max_gap_um = _positive("stage_fusion_max_gap_um", stage_fusion_max_gap_um,
                                                 "distance", " um")
        self.stage_fusion_floor_um = _positive("stage_fusion_floor_um", stage_fusion_floor_um,
                                               "distance", " um")
        if position not in ("symmetry", "contour"):
            raise ConfigError("position", position, "expected 'symmetry' or 'contour'")
        self.position = position
        self.symmetry_window_um = _positive("symmetry_window_um", symmetry_window_um)
        self.r_symmetry = _positive("r_symmetry", r_symmetry)
        if not (np.isfinite(symmetry_residual_factor) and symmetry_residual_factor >= 1):
            raise ConfigError("symmetry_residual_factor", symmetry_residual_factor,
                              "must be a finite number >= 1")
        self.symmetry_residual_factor = float(symmetry_residual_factor)
        self.symmetry_offset_curve = None
        self._sym_annulus = None
        self._sym_rel_max = math.nan
        self._sym_level = np.zeros(2)
        self._stage_prev = math.nan
        self._start_known = False
        if not (local_max_height_misfit_um is None or (np.isfinite(local_max_height_misfit_um)
                                                       and local_max_height_misfit_um > 0)):
            raise ConfigError("local_max_height_misfit_um", local_max_height_misfit_um,
                              "must be None or a finite depth > 0 um")
        self.local_max_height_misfit_um = (None if local_max_height_misfit_um is None
                                           else float(local_max_height_misfit_um))
        self._contour_bias = np.zeros(2)        # the first frame's offset ("reset")
        self._bias_used = np.zeros(2)           # the offset taken off the last centroid
        self._bias_source = "none"
        self.sequence_global_calibration = None
        self.phase_calibration = None
        self._side = None
        if not (r_centroid > 0):
            raise ConfigError("r_centroid", r_centroid, "must be > 0 (um)")
        self.r_centroid = float(r_centroid)
        self.q_pos, self.q_rot, self.r_pos, self.r_rot = (float(q_pos), float(q_rot),
                                                          float(r_pos), float(r_rot))
        self.orientation_params = {"max_templates": 100, **(orientation_params or {})}
        self.init_orientation_params = {"step_deg": 1.0, "directions": "axes+diagonals",
                                        **(init_orientation_params or {})}
        self.contour_params = {"threshold": "otsu", "boundary": "phase", **(contour_params or {})}
        self.mirror_chi2 = float(mirror_chi2)
        self.shift_search_um = float(shift_search_um)
        self.local_min_r2 = float(local_min_r2)
        if not (local_fit_half_range is None or local_fit_half_range == "auto"
                or (np.isfinite(local_fit_half_range) and local_fit_half_range > 0)):
            raise ConfigError("local_fit_half_range", local_fit_half_range,
                              "must be None, 'auto' or a distance > 0 um")
        self.local_fit_half_range = local_fit_half_range
        self.min_template_score = float(min_template_score)
        if contour_region not in ("object", "frame"):
            raise ConfigError("contour_region", contour_region, "must be 'object' or 'frame'")
        if not (isinstance(contour_margin_px, (int, np.integer)) and contour_margin_px >= 8):
            raise ConfigError("contour_margin_px", contour_margin_px, "must be an integer >= 8 px")
        self.contour_region = contour_region
        self.contour_margin_px = int(contour_margin_px)
        self.max_template_step_deg = float(max_template_step_deg)
        if not (template_search_margin is None or (np.isfinite(template_search_margin)
                                                    and 0 <= template_search_margin < 1)):
            raise ConfigError("template_search_margin", template_search_margin,
                              "must be None or a number in [0, 1)")
        self.template_search_margin = template_search_margin
        self.max_init_move_deg = float(max_init_move_deg)
        self.click_sigma_px = click_sigma_px

        self.microscope: Microscope | None = None
        self.model: ObjectModel | None = None
        self.global_calibration = None
        self.local_calibration = None
        self.local_calibration_stage = None
        self.calibration_pose = None
        self._local_names: list = []
        self._local_idx = np.zeros(0, int)
        self._box_size = None           # (h, w) of the global box
        self._box_offset = None         # box centre minus origin projection (px)
        self._origin_focus_stage = math.nan
        self._orient = None
        self._orient_init = None
        self._kf = None
        self._R_ref = None
        self._global = None
        self._local = None
        self._count = self._n_valid = self._missed = 0
        self._pose = None
        self._stage_z = math.nan
        self._phi = math.nan
        self._ambiguous = False
        self._reason = ""
        self._status = None
        self._expected_area = None
        self._last_bbox = None
        self._contour_crop = False
        self.timings: dict = {}

    # ------------------------------------------------------------ set-up
    def _bind(self, microscope: Microscope, model: ObjectModel) -> None:
        if not isinstance(microscope, Microscope):
            raise ConfigError("microscope", type(microscope).__name__, "must be a Microscope")
        if not isinstance(model, ObjectModel):
            raise ConfigError("model", type(model).__name__, "must be an ObjectModel")
        if self.model is not model or self.microscope != microscope:
            self.microscope, self.model = microscope, model
            self._orient = TemplateOrientationEstimator(model, microscope, **self.orientation_params)
            self._orient_init = TemplateOrientationEstimator(model, microscope,
                                                             **self.init_orientation_params)
        if isinstance(self.local_features, str):
            names = model.select(self.local_features)
        else:
            names = list(self.local_features)
        if not names:
            raise ConfigError("local_features", self.local_features, "selects no model feature")
        self._local_names = names
        self._local_idx = model.feature_index(names)
        self._spin_order = symmetry_order(model.symmetries)
        if self.tilt_cue:
            try:
                self._tilt = TwoFaceTilt(model, microscope)
            except ValueError as exc:
                raise ConfigError("tilt_cue", True, f"the model has no two flat faces: {exc}") from None

    def _check_frame(self, frame, shape) -> str:
        """Why ``frame`` cannot be used ("" if it can)."""
        if not isinstance(frame, np.ndarray):
            return f"frame is a {type(frame).__name__}, not a numpy array"
        if frame.ndim != 2:
            return f"frame has shape {frame.shape}; expected a 2-D grey-level image {shape}"
        if frame.shape != tuple(shape):
            return f"frame shape {frame.shape} differs from the camera's {tuple(shape)}"
        if frame.dtype == bool or not (np.issubdtype(frame.dtype, np.integer)
                                       or np.issubdtype(frame.dtype, np.floating)):
            return f"frame dtype {frame.dtype} is not an integer or float grey level"
        return ""

    def _register(self, clicks, R_prior=None):
        """Registration (eq. 8) from clicks: (R, t, result) with t_z NaN."""
        reg = register_features(self.model, clicks.names, np.asarray(clicks.uv, float),
                                self.microscope, t_z=math.nan, R_prior=R_prior,
                                sigma_px=self.click_sigma_px)
        return reg.R, reg.t, reg

    def _refine(self, frame, R, t, estimator=None):
        """Contour + template search from (R, t). Returns (contour, orientation result)."""
        c = extract_contour(frame, **self.contour_params)
        if not c.valid:
            raise ConfigError("frame", "contour", f"cannot find the object: {c.reason}")
        est = estimator or self._orient_init
        if t is None:
            t = np.r_[self._uv_to_xy(c.centroid), math.nan]
        o = est.update(c.mask, R, np.r_[t[:2], math.nan], centroid=c.centroid)
        return c, o

    def _contour(self, frame):
        """The contour, on a crop around the last pose when ``contour_region="object"``.

        The crop holds the last valid contour's detected region (or the
        object's projected extent at the last pose) plus
        ``contour_margin_px``; the background level is the whole frame's
        (its median, as :func:`extract_contour` takes it). If the crop finds
        no valid object (it moved out of the crop, or the frame is bad) the
        whole frame is searched, so validity is always the whole frame's.
        """
        H, W = frame.shape
        if self.contour_region == "object" and self._pose is not None and not self._pending:
            if self._last_bbox is not None:
                lo, hi = self._last_bbox[:2], self._last_bbox[2:]
            else:
                R, t = self._pose
                uvv = project(self._orient.renderer.vertices, R, np.r_[t[:2], 0.0],
                              self.microscope)
                lo, hi = uvv.min(0), uvv.max(0)
            m = self.contour_margin_px
            c0 = max(int(np.floor(lo[0])) - m, 0)
            r0 = max(int(np.floor(lo[1])) - m, 0)
            c1 = min(int(np.ceil(hi[0])) + m + 1, W)
            r1 = min(int(np.ceil(hi[1])) + m + 1, H)
            if c1 - c0 >= 16 and r1 - r0 >= 16 and (c1 - c0) * (r1 - r0) < 0.7 * H * W:
                params = dict(self.contour_params)
                params.setdefault("background", float(np.median(frame[::4, ::4])))
                params.setdefault("otsu_pixels", H * W)   # the whole frame's Otsu threshold
                c = extract_contour(frame[r0:r1, c0:c1], **params)
                self._contour_crop = True
                if c.valid and self._plausible_area(c.area):
                    off = np.array([c0, r0], float)
                    mask = np.zeros((H, W), bool)
                    mask[r0:r1, c0:c1] = c.mask
                    return replace(c, mask=mask, contour=c.contour + off,
                                   centroid=c.centroid + off,
                                   reference_point=c.reference_point + off,
                                   points={k: v + off for k, v in c.points.items()},
                                   bbox=c.bbox + np.r_[off, off],
                                   region_bbox=c.region_bbox + np.r_[off, off], energy=None)
        self._contour_crop = False
        return extract_contour(frame, **self.contour_params)

    def _plausible_area(self, area: float) -> bool:
        """Is a contour of ``area`` px the object (0.4 to 2.5 times its silhouette)?"""
        a0 = self._expected_area
        return a0 is None or (0.4 * a0 <= area <= 2.5 * a0)

    def _origin_silhouette(self, R):
        """The filled silhouette under R with the origin at the camera centre, on a
        window around it: (mask, (row0, col0))."""
        V = self._orient.renderer.vertices
        uvv = project(V, R, np.zeros(3), self.microscope)
        r0, c0 = int(np.floor(uvv[:, 1].min())) - 2, int(np.floor(uvv[:, 0].min())) - 2
        h = int(np.ceil(uvv[:, 1].max())) + 3 - r0
        w = int(np.ceil(uvv[:, 0].max())) + 3 - c0
        sil = self._orient.renderer.render(R, np.zeros(3), self.microscope, window=(r0, c0, h, w),
                                           fill_holes=True)
        return sil, (r0, c0)

    def _centroid_offset(self, R, silhouette=None) -> np.ndarray:
        """Filled-silhouette centroid minus the origin's projection under R (px)."""
        sil, (r0, c0) = silhouette if silhouette is not None else self._origin_silhouette(R)
        v, u = np.nonzero(sil)
        if len(u) == 0:
            return np.zeros(2)
        return np.array([u.mean() + c0, v.mean() + r0]) - np.asarray(self.microscope.camera.center)

    def _uv_to_xy(self, uv):
        K = self.microscope.K
        cu, cv = self.microscope.camera.center
        return np.array([(uv[0] - cu) / K[0, 0], (uv[1] - cv) / K[1, 1]])

    def _uv(self, R, t) -> np.ndarray:
        return project(np.zeros((1, 3)), R, np.r_[t[:2], 0.0], self.microscope)[0]

    def _silhouette(self, R, t) -> np.ndarray:
        """The filled silhouette (bool, frame shape) at pose (R, t)."""
        return self._orient.renderer.render(R, np.r_[t[:2], 0.0], self.microscope,
                                            shape=self.microscope.camera.shape, fill_holes=True)

    def _feature_uv(self, R, t) -> np.ndarray:
        P = self.model.feature_points[self._local_idx]
        return project(P, R, np.r_[t[:2], 0.0], self.microscope)

    def _box(self, uv) -> tuple:
        """The global measure's region (row0, row1, col0, col1) around the object at ``uv``."""
        H, W = self.microscope.camera.shape
        if self.global_region == "frame" or self._box_size is None:
            return (0, H, 0, W)
        h, w = self._box_size
        cu, cv = np.asarray(uv, float) + self._box_offset
        r0 = int(np.clip(round(cv - h / 2.0), 0, H - h))
        c0 = int(np.clip(round(cu - w / 2.0), 0, W - w))
        return (r0, r0 + h, c0, c0 + w)

    def _near_cap(self, R) -> str | None:
        """The cap ("top": the model's +z face, or "bottom") nearer to the focal
        plane at the last stage estimate, None without one or a calibration.

        Each cap is in focus at s0 - h_cap(R) / k (h_cap its world height over the
        origin, k the axial scale, the tracker's convention of
        ``_local_stage_robust``), s0 the stage where the origin was in focus at
        calibration: the median of b_i + h_i(R_cal) / k over the local features.
        """
        if self.calibration_pose is None or self._tilt is None or not np.isfinite(self._stage_z):
            return None
        b = np.asarray(self.local_calibration_stage.b, float)
        ok = np.isfinite(b)
        if not ok.any():
            return None
        k = self.microscope.optics.axial_scale
        s0 = float(np.median(b[ok] + self._heights(self.calibration_pose[0])[ok] / k))
        R = np.asarray(R, float)
        d = {cap: abs(self._stage_z - (s0 - R[2, 2] * z / k))
             for cap, z in (("top", self._tilt.z_top), ("bottom", self._tilt.z_bot))}
        return min(d, key=d.get)

    def _heights(self, R) -> np.ndarray:
        """World z of the local features relative to the model origin (um)."""
        return self.model.feature_points[self._local_idx] @ np.asarray(R, float)[2]

    def _shift_fit(self, phi, R, delta0):
        """Common depth shift of the origin from the window sharpness under R.

        The measured window sharpness is compared with the calibration's own
        sharpness-vs-depth curves (the calibration samples at depth
        ``k (s - b_i)``, interpolated; closer to the data than the fitted
        Gaussians, whose misfit would otherwise swamp the test), in log
        sharpness, for origin depths ``delta`` within ``shift_search_um`` of
        the prior ``delta0``, and with the features' median depth on the
        prior's side of focus (the twin on the other side of focus shows the
        same pattern).

        Returns (delta, residual sum of squares, number of windows used), or
        (nan, inf, 0) if fewer than 3 windows are usable.
        """
        zt, pt = self._local_table
        ok = self.local_calibration.calibrated & np.isfinite(phi) & (phi > 0)
        if ok.sum() < 3:
            return math.nan, math.inf, 0
        idx = np.flatnonzero(ok)
        h = self._heights(R)[idx]
        lo, hi = delta0 - self.shift_search_um, delta0 + self.shift_search_um
        # stay on the prior's side of focus: the mirror twin with the features on
        # the other side of the focal plane shows the same sharpness pattern
        hm = float(np.median(h))
        if delta0 + hm < 0:
            hi = min(hi, -hm)
        else:
            lo = max(lo, -hm)
        if hi <= lo:
            return math.nan, math.inf, 0
        deltas = np.linspace(lo, hi, 161)
        pred = np.stack([np.interp(deltas + h[j], zt[i], pt[i]) for j, i in enumerate(idx)], 1)
        r = np.log(phi[idx])[None, :] - np.log(np.maximum(pred, 1e-300))
        cost = np.sum(r * r, axis=1)
        m = int(np.argmin(cost))
        return float(deltas[m]), float(cost[m]), len(idx)

    # ------------------------------------------------------------ calibration
    def calibrate(self, run: CalibrationRun) -> dict:
        """Global and local sharpness models and the calibration pose.

        Parameters
        ----------
        run : CalibrationRun
            Frames of an up-and-down stage scan of the static object, the
            stage log, microscope, model and (recommended) the operator's
            clicks on frame 0.

        Returns
        -------
        dict
            JSON-serialisable: ``stage_z`` and ``phi`` per calibration frame
            (global sharpness), ``region`` (the global box), ``pose`` (R, t of
            the static object), the registration and template results, the
            mirror decision, ``global`` (the global calibration's
            ``to_dict``), ``local_phi`` (T, F_local) window sharpness,
            ``local_stage`` and ``local_depth`` (the per-feature fits in stage
            and depth units), ``axial_scale`` k and ``origin_focus_stage``
            (stage position where the model origin is in focus).
        """
        t_start = time.perf_counter()
        self._bind(run.microscope, run.model)
        frames = np.asarray(run.frames)
        s = np.asarray(run.stage_z, float).ravel()
        if frames.ndim != 3 or len(frames) != len(s):
            raise ConfigError("calibration.frames", frames.shape,
                              f"must be (N, H, W) with N = len(stage_z) = {len(s)}")
        H, W = self.microscope.camera.shape
        if frames.shape[1:] != (H, W):
            raise ConfigError("calibration.frames", frames.shape[1:],
                              f"must match the camera's shape {(H, W)}")
        k = self.microscope.optics.axial_scale
        info: dict = {"method": "paper_tracker", "stage_z": s, "axial_scale": k,
                      "local_features": list(self._local_names)}

        # 1. the static object's pose: clicks -> registration; templates on the sharpest frame
        reg = None
        if run.clicks is not None and len(run.clicks.names) >= 4:
            R0, t0, reg = self._register(run.clicks)
            info["registration"] = {"R": R0, "t_xy": t0[:2], "rms_px": reg.rms_px,
                                    "ambiguous": reg.ambiguous, "message": reg.message,
                                    "candidates": [c.R for c in reg.candidates]}
        else:
            R0, t0 = np.eye(3), None
            info["registration"] = None
        # a provisional box from the registered pose (or the contour of frame 0)
        if t0 is None:
            c0 = extract_contour(frames[0], **self.contour_params)
            if not c0.valid:
                raise ConfigError("calibration.clicks", None,
                                  f"no clicks and no object found in frame 0 ({c0.reason})")
            t0 = np.r_[self._uv_to_xy(c0.centroid), math.nan]
        self._set_box(R0, t0)
        region = self._box(self._uv(R0, t0))
        phi_g = measure_frames(self.global_focus, frames, region=region,
                               **self.global_focus_params)
        j = int(np.nanargmax(phi_g)) if np.isfinite(phi_g).any() else 0
        contour, ori = self._refine(frames[j], R0, t0)
        R, t = ori.R, np.r_[ori.t[:2], math.nan]
        used = True
        if reg is not None and not reg.ambiguous:
            # as at a sequence's first frame: a refinement the mask does not support
            # is dropped, and with contour_bias="reset" the position is the clicks'
            # (the tracker's positions are click-consistent: the windows must be too);
            # an ambiguous registration leaves the pair to the templates and the focus
            if not self._refinement_supported(ori, R0):
                R, used = R0, False
            off = (np.asarray(ori.t[:2], float) - np.asarray(t0, float)[:2]) * self.microscope.K[0, 0]
            if not used or (self.contour_bias in ("reset", "calibrated")
                            and self._beyond_clicks(off, reg)):
                t = np.r_[np.asarray(t0, float)[:2], math.nan]
        info["template"] = {"frame": j, "score": ori.score, "ambiguous": ori.ambiguous,
                            "twin_score": ori.twin_score,
                            "twin_distance_deg": ori.twin_distance_deg,
                            "message": ori.message, "used": used}
        # the box from the refined pose (the same box is used while tracking)
        self._set_box(R, t)
        region = self._box(self._uv(R, t))
        phi_g = measure_frames(self.global_focus, frames, region=region,
                               **self.global_focus_params)

        # 2. global model
        self.global_calibration = calibrate_global(s, phi_g, focus_code=self.global_focus,
                                                   focus_params=self.global_focus_params,
                                                   n_max=self.n_max)

        # 3. local models, 4. the mirror twin settled by the in-focus positions
        def local_fit(Rc, tc):
            uv = self._feature_uv(Rc, tc)
            phi_l = local_sharpness_series(frames, uv, self.window_size, self.local_focus,
                                           **self.local_focus_params)
            phi_fit = phi_l
            if self.local_fit_half_range is not None:
                # model-informed fit ranges: each window's sharpness peaks once per face
                # it holds; the CAD model says where feature i must be in focus relative
                # to the others, k s_i = C - z_i; C from a matched filter over the
                # windows of all the model's features (both faces)
                P_all = self.model.feature_points
                uv_all = project(P_all, Rc, np.r_[tc[:2], 0.0], self.microscope)
                phi_all = local_sharpness_series(frames, uv_all, self.window_size,
                                                 self.local_focus, **self.local_focus_params)
                z_all = P_all @ np.asarray(Rc, float)[2]
                fo = focus_offset(phi_all, k * s, z_all,
                                  fitted=self.model.feature_index(self._local_names))
                C = fo.C
                half = (0.5 * float(np.ptp(self._orient.renderer.vertices @ np.asarray(Rc)[2]))
                        if self.local_fit_half_range == "auto" else float(self.local_fit_half_range))
                zi = self._heights(Rc)
                near = np.abs(k * s[:, None] - (C - zi)[None, :]) <= half
                phi_fit = np.where(near, phi_l, np.nan)
                fit_info.update({"focus_offset": fo.to_dict(), "fit_half_range": half})
            cal_s = calibrate_local(phi_fit, s, self._local_names, focus_code=self.local_focus,
                                    focus_params=self.local_focus_params,
                                    window_size=self.window_size, offset=self.local_offset)
            return uv, phi_l, self._screen(cal_s, s)

        fit_info: dict = {}

        def height_misfit(Rc, cal_s):
            ok = cal_s.calibrated
            if ok.sum() < 3:
                return math.inf
            # feature heights from focus (-k b_i), up to a constant; robust: median
            # centring, squared residuals capped at (1 um)^2 (one bad fit must not decide)
            d = -k * cal_s.b[ok] - self._heights(Rc)[ok]
            r = d - np.median(d)
            return float(np.sum(np.minimum(r ** 2, 1.0)))

        uv_l, phi_l, cal_s = local_fit(R, t)
        mirror = {"candidates_distinct": bool(ori.twin_distance_deg > self._orient.twin_min_deg),
                  "decided_by": "single solution", "misfit_um2": None}
        if mirror["candidates_distinct"] and reg is not None and not reg.ambiguous:
            mirror["decided_by"] = "registration (the clicks rule the twin out)"
        elif mirror["candidates_distinct"]:
            Rt = ori.R_twin
            m0, m1 = height_misfit(R, cal_s), height_misfit(Rt, cal_s)
            mirror["misfit_um2"] = [m0, m1]
            pick = self._mirror_pick(m0, m1, int(cal_s.calibrated.sum()))
            if pick == 1:
                R, t = Rt, np.r_[ori.t_twin[:2], math.nan]
                uv_l, phi_l, cal_s = local_fit(R, t)
                mirror["decided_by"] = "focus (in-focus stage positions b_i): twin taken"
            elif pick == 0:
                mirror["decided_by"] = "focus (in-focus stage positions b_i)"
            else:
                mirror["decided_by"] = "undecided: kept the registration's choice"
        info["mirror"] = mirror
        # (after the mirror test, which compares the same fits under both poses)
        self._height_screen_note = "no fit rejected"
        cal_s = self._screen_heights(cal_s, R)
        info["local_height_screen"] = self._height_screen_note
        self.calibration_pose = (R.copy(), t.copy())
        self.contour_offset_curve = None
        self.symmetry_offset_curve = None
        # the offsets of the contour and of the centre of symmetry at every stage
        # position, against the clicked position (the template pose's where the
        # registration is ambiguous or absent), from one contour per scan frame
        clicked = reg is not None and not reg.ambiguous
        ref = np.asarray(t0 if clicked else t, float)
        self._cal_click_se = self._click_position_se(reg) if clicked else math.nan
        use_sym = self.position == "symmetry" and self._spin_order >= 3
        if use_sym or self.contour_bias == "calibrated":
            contours = self._scan_contours(frames)
        if use_sym:
            info["symmetry_offset"] = self._calibrate_symmetry_offset(frames, contours, s, R, ref)
            info["symmetry_offset"]["reference"] = "clicks" if clicked else "template pose"
        if self.contour_bias == "calibrated":
            info["contour_offset"] = self._calibrate_contour_offset(contours, s, R, ref)
            info["contour_offset"]["reference"] = "clicks" if clicked else "template pose"
        # the calibration's sharpness-vs-depth samples of each feature, sorted by depth
        order = np.argsort(s, kind="stable")
        zt, pt = [], []
        for i in range(len(self._local_names)):
            d = k * (s[order] - (cal_s.b[i] if np.isfinite(cal_s.b[i]) else 0.0))
            p = phi_l[order, i]
            fin = np.isfinite(p)
            zt.append(d[fin] if fin.any() else np.array([0.0]))
            pt.append(p[fin] if fin.any() else np.array([np.nan]))
        self._local_table = (zt, pt)
        self.local_calibration_stage = cal_s
        self.local_calibration = depth_calibration_from_stage(cal_s, k)
        if self.rigid and self.side_cue == "window":      # (the cue serves the rigid rule)
            self.window_cue, _ = calibrate_window_side_from_frames(
                frames, uv_l, self.window_size, k * s, k * cal_s.b)
        ok = cal_s.calibrated
        # origin in focus at s0: depth of the origin = k (s - s0)
        h = self._heights(R)
        self._origin_focus_stage = (float(np.median(cal_s.b[ok] + h[ok] / k)) if ok.any()
                                    else float(self.global_calibration.z_s))

        self.phase_calibration = None
        if self.global_side_cue == "phase":
            pc, signs, snr, err = calibrate_phase_side_from_frames(frames, s, self._silhouette(R, t))
            self.phase_calibration = pc
            ph = {"sign": signs, "snr": snr}
            if pc is not None:
                ph.update(flip_stage=pc.flip_stage, polarity=pc.polarity, n_used=pc.n_used,
                          n_wrong=pc.n_wrong)
            else:
                ph["error"] = err
            info["phase_side"] = ph
        info.update({
            "phi": phi_g, "region": list(region), "focus": self.global_focus,
            "pose": {"R": R, "t": t}, "local_uv": uv_l, "local_phi": phi_l,
            "global": self.global_calibration.to_dict(),
            "local_stage": cal_s.to_dict(), "local_depth": self.local_calibration.to_dict(),
            "origin_focus_stage": self._origin_focus_stage,
            "n_local_calibrated": int(ok.sum()), "local_fit": fit_info,
            "seconds": time.perf_counter() - t_start,
        })
        return jsonable(info)

    def _scan_contours(self, frames) -> list:
        """The contour of every calibration frame: (ContourResult or None, why not)
        per frame; a frame the contour refuses (NaN pixels ...) is None."""
        out = []
        for i, f in enumerate(frames):
            try:
                out.append((extract_contour(f, **self.contour_params), ""))
            except ValueError as exc:
                out.append((None, f"frame {i}: {exc}"))
        return out

    def _calibrate_contour_offset(self, contours, s, R, t) -> dict:
        """The contour's offset on every calibration frame (``contours`` from
        :meth:`_scan_contours`) and :attr:`contour_offset_curve`
        (``contour_bias="calibrated"``)."""
        expect = self._uv(R, t) + self._centroid_offset(R)
        area0 = float(np.count_nonzero(self._silhouette(R, np.zeros(3))))
        off = np.full((len(contours), 2), np.nan)
        skipped = [why for c, why in contours if c is None]
        for i, (c, _) in enumerate(contours):
            if c is not None and c.valid and 0.4 * area0 <= c.area <= 2.5 * area0:
                off[i] = np.asarray(c.centroid, float) - expect
        out = {"stage_z": s, "measured_px": off, "skipped": skipped}
        try:
            self.contour_offset_curve = fit_contour_offset(s, off, window_um=self.contour_bias_window_um)
            out["curve"] = self.contour_offset_curve.to_dict()
        except ConfigError as exc:
            out["error"] = str(exc)     # the tracker falls back to the first frame's offset
        return out

    def _calibrate_symmetry_offset(self, frames, contours, s, R, t) -> dict:
        """The image's centre of N-fold symmetry on every calibration frame, against
        the origin's projection at the calibration pose, and its running median
        :attr:`symmetry_offset_curve` (``position="symmetry"``)."""
        (_, _), r_in, r_out = annulus_of(self._origin_silhouette(R)[0])
        m = r_out - r_in
        self._sym_annulus = (max(r_in - 2.0 * m, 0.25 * r_in), r_out + 1.5 * m)
        expect = self._uv(R, t)
        off = np.full((len(frames), 2), np.nan)
        rel = np.full(len(frames), np.nan)
        skipped = []
        for i, (f, (c, why)) in enumerate(zip(frames, contours)):
            if c is None:
                skipped.append(why)
                continue
            if not c.valid:
                continue
            sc = symmetry_centre(f, c.centroid, self._spin_order, *self._sym_annulus)
            if sc.valid:
                off[i], rel[i] = sc.uv - expect, sc.residual
            else:
                skipped.append(f"frame {i}: {sc.reason}")
        # how asymmetric the image of the object in this pose is: a sequence frame
        # beyond that has another pose (a tilt), where the curve does not hold
        fin = np.isfinite(rel)
        self._sym_rel_max = (self.symmetry_residual_factor * float(np.percentile(rel[fin], 95))
                             if fin.sum() >= 3 else math.nan)
        out = {"stage_z": s, "measured_px": off, "residual": rel, "skipped": skipped,
               "annulus_px": list(self._sym_annulus), "residual_max": self._sym_rel_max}
        try:
            self.symmetry_offset_curve = fit_contour_offset(s, off, window_um=self.symmetry_window_um)
            out["curve"] = self.symmetry_offset_curve.to_dict()
        except ConfigError as exc:
            out["error"] = str(exc)     # the tracker falls back to the contour
        return out

    def _lookup_stage(self) -> float:
        """The stage to read the calibrated offset curves at for this frame: the
        last estimate extrapolated by the last step (the curves are steep, up to 2
        px per um, and the stage moves up to 0.8 um per frame), the start's before
        there is one."""
        s1, s0 = self._stage_z, self._stage_prev
        if np.isfinite(s1) and np.isfinite(s0):
            return float(2.0 * s1 - s0)
        return float(s1) if np.isfinite(s1) else float(self._stage0)

    def _near_calibration_axis(self, R) -> bool:
        """Is R's model axis within ``contour_bias_max_deg`` of the calibration's?"""
        if self.calibration_pose is None:
            return False
        cosang = abs(float(np.asarray(R)[:, 2] @ self.calibration_pose[0][:, 2]))
        return math.degrees(math.acos(min(cosang, 1.0))) <= self.contour_bias_max_deg

    def _symmetric_position(self, frame, start, R, stage: float):
        """The origin's projection (px) from the image's centre of symmetry less its
        calibrated offset at ``stage`` (this frame's :meth:`_lookup_stage`), or (None, why)."""
        curve = self.symmetry_offset_curve
        if self.position != "symmetry" or curve is None or self._sym_annulus is None:
            return None, "off"
        if not self._near_calibration_axis(R):
            return None, "axis away from the calibration's"
        if not np.isfinite(stage):
            return None, "no stage estimate"
        first = self._n_valid == 0
        if (first and not self._start_known) or (
                not first and self._global is not None and self._global.branch_is_guess):
            # the curve is steep: read it only at a known stage (the start's, given)
            # or at an estimate whose branch is known
            return None, "no trustworthy stage (the global branch is still a guess)"
        sc = symmetry_centre(frame, start, self._spin_order, *self._sym_annulus)
        if not sc.valid:
            return None, sc.reason
        if not (sc.residual <= self._sym_rel_max):
            return None, (f"asymmetry {sc.residual:.2f} beyond the calibration's "
                          f"{self._sym_rel_max:.2f} (another pose)")
        return sc.uv - (curve(stage) + self._sym_level), ""

    def _sym_level_from_clicks(self, frame, contour, R, t_click) -> None:
        """The symmetry offset curve's level, from both click sets: the curve was
        measured against the calibration's clicked position (its level carries that
        registration's error), the first frame's clicks locate the object again; the
        level moves by their difference weighted by the two standard errors (where
        they agree within 3 of them: else the pose or stage differs and the curve's
        level is kept)."""
        curve = self.symmetry_offset_curve
        note = "not used"
        if (curve is not None and self._registration is not None and not self._registration.ambiguous
                and self._near_calibration_axis(R) and self._start_known):
            # without calibration clicks the curve's level is the template pose's on
            # the sharpest frame: the sequence's clicks are then the only reference
            se_c = self._cal_click_se if np.isfinite(self._cal_click_se) else math.inf
            se_s = self._click_position_se(self._registration)
            sc = symmetry_centre(frame, contour.centroid, self._spin_order, *self._sym_annulus)
            if sc.valid and sc.residual <= self._sym_rel_max and np.isfinite(se_s):
                d = sc.uv - (self._uv(R, np.r_[t_click[:2], 0.0]) + curve(self._stage0))
                lim = 3.0 * (math.hypot(se_c, se_s) if math.isfinite(se_c) else se_s)
                if math.isinf(se_c) or float(np.hypot(*d)) <= lim:
                    w = 1.0 if math.isinf(se_c) else se_c ** 2 / (se_c ** 2 + se_s ** 2)
                    self._sym_level = w * d
                    note = f"moved by {w:.2f} of the clicks' {float(np.hypot(*d)):.2f} px"
                else:
                    note = f"kept: the clicks differ by {float(np.hypot(*d)):.2f} px (> {lim:.2f})"
        self.last_reset["symmetry_level_px"] = self._sym_level.tolist()
        self.last_reset["symmetry_level"] = note

    def _bias_for(self, R, stage: float) -> tuple:
        """The offset (px) to take off the contour centroid under orientation R, and
        where it came from: the calibrated curve at ``stage`` (this frame's
        :meth:`_lookup_stage`) while R's axis is within ``contour_bias_max_deg`` of the
        calibration's (the offset follows the tilt; a spin about the axis leaves
        it), else the first frame's offset."""
        curve = self.contour_offset_curve
        if self.contour_bias == "calibrated" and curve is not None and self.calibration_pose is not None:
            if self._near_calibration_axis(R) and np.isfinite(stage):
                return curve(stage), "calibrated"
        if np.any(self._contour_bias != 0):
            return self._contour_bias, "first frame"
        return self._contour_bias, "none"

    def _mirror_pick(self, c0: float, c1: float, n: int):
        """0 or 1: the candidate focus prefers; None where it cannot tell."""
        if n < 3 or not (math.isfinite(c0) or math.isfinite(c1)):
            return None
        lo, hi = (c0, c1) if c0 <= c1 else (c1, c0)
        var = max(lo / max(n - 1, 1), 1e-12)
        if not math.isfinite(hi) or (hi - lo) > self.mirror_chi2 * var:
            return 0 if c0 <= c1 else 1
        return None

    def _screen(self, cal_s: LocalDepthCalibration, s) -> LocalDepthCalibration:
        """Mark local fits unusable whose peak is not inside the scan or that fit poorly."""
        lo, hi = float(np.min(s)), float(np.max(s))
        with np.errstate(invalid="ignore"):
            outside = cal_s.success & ~((cal_s.b > lo) & (cal_s.b < hi))
            poor = cal_s.success & ~outside & ~(cal_s.r2 >= self.local_min_r2)
        if not (outside.any() or poor.any()):
            return cal_s
        succ = cal_s.success & ~outside & ~poor
        msgs = list(cal_s.messages)
        for i in np.flatnonzero(outside):
            msgs[i] = (f"rejected: fitted focus position b = {cal_s.b[i]:.3g} um is not inside "
                       f"the scanned stage range ({lo:.3g}, {hi:.3g})")
        for i in np.flatnonzero(poor):
            msgs[i] = f"rejected: r2 = {cal_s.r2[i]:.3g} < local_min_r2 = {self.local_min_r2:g}"
        return replace(cal_s, success=succ, messages=msgs)

    def _screen_heights(self, cal_s: LocalDepthCalibration, R) -> LocalDepthCalibration:
        """Mark local fits unusable whose in-focus stage position disagrees with the
        CAD heights: the depth offsets ``-k b_i - z_i`` of a rigid body are one
        constant; a fit more than ``local_max_height_misfit_um`` from their median
        has found another face's peak in its window (a root corner's window holds
        the gap between two teeth, both faces)."""
        lim = self.local_max_height_misfit_um
        ok = cal_s.calibrated
        if lim is None or ok.sum() < 4:
            return cal_s
        k = self.microscope.optics.axial_scale
        d = -k * cal_s.b - self._heights(R)
        # centred on the densest cluster of offsets (the median would fall between
        # two groups of similar size), ties to the one nearest the median
        dk = d[ok]
        counts = np.sum(np.abs(dk[:, None] - dk[None, :]) <= lim, axis=1)
        best = np.flatnonzero(counts == counts.max())
        med0 = float(np.median(dk))
        centre = float(dk[best[np.argmin(np.abs(dk[best] - med0))]])
        med = float(np.median(dk[np.abs(dk - centre) <= lim]))
        with np.errstate(invalid="ignore"):
            bad = ok & (np.abs(d - med) > lim)
        if not bad.any():
            return cal_s
        if not (ok.sum() - bad.sum() > 0.5 * ok.sum() and ok.sum() - bad.sum() >= 3):
            # no clear majority: leave the fits as they are rather than guess
            self._height_screen_note = (f"not applied: only {int(ok.sum() - bad.sum())} of "
                                        f"{int(ok.sum())} fits agree within {lim:g} um")
            return cal_s
        msgs = list(cal_s.messages)
        for i in np.flatnonzero(bad):
            msgs[i] = (f"rejected: in focus at stage {cal_s.b[i]:.3g} um, {abs(d[i] - med):.2g} um "
                       f"(depth) from where the CAD heights put it given the other features "
                       f"(local_max_height_misfit_um = {lim:g})")
        self._height_screen_note = f"{int(bad.sum())} of {int(ok.sum())} fits rejected"
        return replace(cal_s, success=cal_s.success & ~bad, messages=msgs)

    def _set_box(self, R, t) -> None:
        """Fix the global box: the object's projected extent plus the margin."""
        H, W = self.microscope.camera.shape
        if self.global_region == "frame":
            self._box_size, self._box_offset = None, None
            return
        V = self._orient.renderer.vertices
        uvv = project(V, R, np.r_[t[:2], 0.0], self.microscope)
        lo, hi = uvv.min(0), uvv.max(0)
        m = self.region_margin_px
        w = int(min(W, math.ceil(hi[0] - lo[0]) + 2 * m + 1))
        h = int(min(H, math.ceil(hi[1] - lo[1]) + 2 * m + 1))
        self._box_size = (h, w)
        self._box_offset = 0.5 * (lo + hi) - self._uv(R, t)

    # ------------------------------------------------------------ reset
    def reset(self, guess: InitialGuess, frame: np.ndarray | None = None) -> None:
        """Start a sequence: pose from the clicks, trackers initialised.

        Parameters
        ----------
        guess : InitialGuess
            Clicks on the sequence's first frame (needed), and the stage
            position at the start if known (else the calibration's z_s).
        frame : (H, W) ndarray, optional
            The first frame. If given, the pose is refined by the templates
            and the mirror twin tested by focus now; otherwise that happens
            on the first call of :meth:`estimate` (the protocol's way: reset
            gets no frame).
        """
        if self.global_calibration is None:
            raise NotCalibrated("PaperTracker.reset: calibrate() first")
        self._bind(guess.microscope, guess.model)
        if guess.clicks is None or len(guess.clicks.names) < 4:
            raise ConfigError("guess.clicks", guess.clicks,
                              "the tracker needs at least 4 clicked features on the first frame")
        R_prior = None if self.calibration_pose is None else self.calibration_pose[0]
        R, t, reg = self._register(guess.clicks, R_prior=R_prior)
        self._registration = reg
        self._ambiguous = bool(reg.ambiguous)
        z0 = guess.stage_z
        if z0 is None or not np.isfinite(z0):
            z0 = float(self.global_calibration.z_s)
        self._stage0 = float(z0)
        gcal, split_note = self._sequence_split(guess.stage_z)
        self.sequence_global_calibration = gcal
        known = guess.stage_z is not None and np.isfinite(guess.stage_z)
        self._start_known = bool(known)
        self._stage_prev = math.nan
        self._global = GlobalDepthTracker(gcal, z0=self._stage0 if known else None)
        self._pose = (R, np.r_[t[:2], math.nan])
        self._init_filter(R, t)
        F = len(self.model.feature_names)
        self._status = np.full(F, -1, dtype=np.int8)
        self._depth_all = np.full(F, np.nan)
        self._local = None              # set up on the first frame (needs the pose refined)
        self._pending = True
        self._contour_bias = np.zeros(2)
        self._bias_used, self._bias_source = np.zeros(2), "none"
        self._expected_area = None
        self._last_bbox = None
        self._count = self._n_valid = self._missed = 0
        self._stage_z = math.nan
        self._phi = math.nan
        self._reason = ""
        self.last_reset = {"registration_rms_px": reg.rms_px, "ambiguous": reg.ambiguous,
                           "message": reg.message, "global_split": float(gcal.z_s),
                           "global_split_note": split_note}
        if frame is not None:
            why = self._check_frame(frame, self.microscope.camera.shape)
            if why:
                raise ConfigError("frame", getattr(frame, "shape", None), why)
            self._first_frame(frame)

    def _refinement_supported(self, ori, R_click) -> bool:
        """Does the mask support a template refinement of the clicked pose (score at
        least ``min_template_score``, moved at most ``max_init_move_deg``)?"""
        move = symmetric_geodesic_deg(ori.R, R_click, self.model.symmetries)
        return not (ori.score < self.min_template_score or move > self.max_init_move_deg)

    def _beyond_clicks(self, offset_px, reg) -> bool:
        """Is a position offset (px) from the clicked one more than 3 of its standard errors?"""
        return float(np.hypot(*offset_px)) > 3.0 * self._click_position_se(reg)

    @staticmethod
    def _click_position_se(reg) -> float:
        """Standard error (px, radial) of the position registered from clicks:
        ``sigma sqrt(2 / N)``, sigma the click noise the registration used (given
        or estimated with its degrees of freedom), N the clicks; inf without."""
        if reg is None:
            return math.inf
        n = max(len(reg.residuals_px), 1)
        sig = float(reg.sigma_px)
        if not (np.isfinite(sig) and sig > 0):
            sig = float(reg.rms_px) * math.sqrt(2 * n / max(2 * n - 5, 1)) / math.sqrt(2.0)
        return sig * math.sqrt(2.0 / n)

    def _local_stage(self, z, fresh) -> float:
        """The stage position the fresh local depths put the object at (median of
        ``z_i / k + b_i``, b_i the features' in-focus stage positions), NaN if none."""
        if not np.any(fresh):
            return math.nan
        k = self.microscope.optics.axial_scale
        return float(np.median(z[fresh] / k + self.local_calibration_stage.b[fresh]))

    def _fused_stage(self, s_g: float, phi: float, loc, fresh, R) -> tuple:
        """The stage position from the global estimate ``s_g`` and the local depths
        (``stage_fusion``): their inverse-variance mean where the local one lies
        within ``stage_fusion_max_gap_um`` of the global one and the global model
        at it agrees with the frame's sharpness ``phi`` within 3 noise, else the
        global one. Returns (stage, diagnostics).

        The sharpness test, not one on the two standard errors: on a plateau of
        the curve both pass; on a flank the global estimate is precise and the
        local one moves the mean little either way (a gate on the combined
        error rejected the plateau's local stages on `orientation` as often as
        their outliers: 0.30 against 0.19 um). Near the peak the model is
        nearly even, so a local stage on the wrong side within the gap passes
        the test; the gap bounds what it can do."""
        out = {"stage_global": s_g, "stage_local": math.nan, "stage_local_sigma": math.nan,
               "stage_global_sigma": math.nan, "stage_from": "global"}
        s_l, sig_l = self._local_stage_robust(loc, fresh, R)
        if not np.isfinite(s_l):
            return s_g, out
        cal = self.sequence_global_calibration
        # the slope of the global fit, not of the side fit s_g was inverted on: a
        # side's sum of a few Gaussians smooths over a plateau of the data (on
        # `orientation` its rms residual is 4 times the noise), the global fit has it
        noise = float(self._global.noise)
        h = 0.05
        slope = abs(float(cal.model(s_g + h) - cal.model(s_g - h))) / (2 * h)
        sig_g = noise / slope if slope > 0 else math.inf
        out.update(stage_local=s_l, stage_local_sigma=sig_l, stage_global_sigma=sig_g)
        gap = abs(s_l - s_g)
        if gap > self.stage_fusion_max_gap_um:
            out["stage_from"] = "global (local too far)"
            return s_g, out
        if abs(float(cal.model(s_l)) - phi) > 3.0 * noise:
            out["stage_from"] = "global (local inconsistent with the sharpness)"
            return s_g, out
        wg, wl = (0.0 if math.isinf(sig_g) else 1.0 / sig_g ** 2), 1.0 / sig_l ** 2
        fused = (wg * s_g + wl * s_l) / (wg + wl)
        if not np.isfinite(fused):
            return s_g, out
        out["stage_from"] = "fused"
        return float(fused), out

    def _local_stage_robust(self, loc, fresh, R) -> tuple:
        """The stage the fresh, in-range local depths (``loc``: the local tracker's
        estimate, its ``z`` and ``extrapolated``) put the object at under the
        current orientation R, ``s0 + (z_i - h_i(R)) / k`` (s0 where the origin was
        in focus at calibration, h_i the features' heights), and its standard error
        (1.4826 MAD / sqrt(n), at least ``stage_fusion_floor_um``); NaN if fewer than
        3 features."""
        z = np.asarray(loc.z, float)
        use = np.asarray(fresh, bool) & np.isfinite(z)
        if getattr(loc, "extrapolated", None) is not None:
            use &= ~np.asarray(loc.extrapolated, bool)
        if use.sum() < 3 or self.calibration_pose is None:
            return math.nan, math.nan
        k = self.microscope.optics.axial_scale
        # each feature's own in-focus stage b_i (it holds the feature's offset
        # between sharpness peak and focus, which the CAD heights do not), moved by
        # its height change since the calibration's orientation
        dh = self._heights(self.calibration_pose[0])[use] - self._heights(R)[use]
        st = z[use] / k + self.local_calibration_stage.b[use] + dh / k
        s_l = float(np.median(st))
        sig = max(1.4826 * float(np.median(np.abs(st - s_l))) / math.sqrt(len(st)),
                  self.stage_fusion_floor_um)
        return s_l, sig

    def _sequence_split(self, stage0):
        """The global calibration for a sequence starting at stage ``stage0`` (see
        ``global_split``), and a note on the choice."""
        if self.global_split == "dominant":
            return self.global_calibration, "dominant peak"
        return split_for_start(self.global_calibration, stage0, n_max=self.n_max)

    def _init_filter(self, R, t) -> None:
        m = pose_constant_velocity_model(self.dt, self.q_pos, self.q_rot, self.r_pos, self.r_rot,
                                         measured=_MEASURED)
        x = np.zeros(12)
        x[:2] = t[:2]
        P = np.diag(np.r_[np.full(2, self.r_pos ** 2), 1.0, np.full(3, self.r_rot ** 2),
                          np.full(2, (0.05 * self.dt) ** 2), 1.0,
                          np.full(3, (math.radians(0.5) * self.dt) ** 2)])
        self._kf = KalmanFilter.from_model(m, x=x, P=P)
        self._R_ref = np.asarray(R, float).copy()

    def _first_frame(self, frame) -> None:
        """Template refinement, mirror test by focus, local tracker start."""
        R, t = self._pose
        contour, ori = self._refine(frame, R, t)
        t_click = np.asarray(t, float)
        rejected = not self._refinement_supported(ori, R)
        if rejected:
            # the mask does not support the refinement: keep the clicked pose, its
            # position too (the clicks locate the object better than a contour
            # centroid biased by defocus halos)
            xy = np.asarray(t, float)[:2]
            ori = replace(ori, R=R, t=np.r_[xy, math.nan], R_twin=mirror_twin(R),
                          t_twin=np.r_[xy, math.nan], twin_distance_deg=symmetric_geodesic_deg(
                              R, mirror_twin(R), self.model.symmetries))
            self.last_reset["template_rejected"] = True
        # the contour's offset from where the clicks put the object (contour_bias;
        # with "calibrated" the fallback away from the calibration's orientation)
        self._contour_bias = np.zeros(2)
        if self.contour_bias in ("reset", "calibrated") and not self._registration.ambiguous:
            # taken only where it exceeds 3 standard errors of the clicked position:
            # an unbiased contour locates the object better than the clicks (and not
            # for an ambiguous registration: the clicked translation belongs to one
            # member of the mirror pair, the test by focus below picks the member)
            expect = self._uv(ori.R, np.r_[t_click[:2], 0.0]) + self._centroid_offset(ori.R)
            bias = np.asarray(contour.centroid, float) - expect
            self.last_reset["contour_bias_measured_px"] = bias.tolist()
            self.last_reset["click_position_se_px"] = self._click_position_se(self._registration)
            if np.all(np.isfinite(bias)) and self._beyond_clicks(bias, self._registration):
                self._contour_bias = bias
        self._sym_level = np.zeros(2)
        self._sym_level_from_clicks(frame, contour, ori.R, t_click)
        bias, source = self._bias_for(ori.R, self._lookup_stage())
        self.last_reset["contour_bias_px"] = np.asarray(bias, float).tolist()
        self.last_reset["contour_bias_source"] = source
        # a template placed on the offset contour is moved back by the offset (a
        # rejected one already sits at the clicked position)
        shift = np.r_[bias / np.diag(self.microscope.K)[:2], 0.0] * (not rejected)
        cands = [(ori.R, np.asarray(ori.t, float) - shift)]
        if ori.twin_distance_deg > self._orient.twin_min_deg and self._registration.ambiguous:
            cands.append((ori.R_twin, np.asarray(ori.t_twin, float) - shift))
        k = self.microscope.optics.axial_scale
        delta0 = k * (self._stage0 - self._origin_focus_stage)
        fits = []
        for Rc, tc in cands:
            uv = project(self.model.feature_points[self._local_idx], Rc, np.r_[tc[:2], 0.0],
                         self.microscope)
            phi = local_sharpness(frame, uv, self.window_size, self.local_focus,
                                  **self.local_focus_params)
            fits.append(self._shift_fit(phi, Rc, delta0))
        choice = 0
        decided = ("registration (the clicks rule the twin out)"
                   if ori.twin_distance_deg > self._orient.twin_min_deg else "single solution")
        if len(cands) == 2:
            pick = self._mirror_pick(fits[0][1], fits[1][1], min(fits[0][2], fits[1][2]))
            if pick == 1:
                choice, decided = 1, "focus: twin taken"
            elif pick == 0:
                choice, decided = 0, "focus"
            else:
                decided = "undecided: kept the template's choice (nearest the prior)"
        self._ambiguous = decided.startswith("undecided")
        R, t = cands[choice]
        t = np.r_[t[:2], math.nan]
        self.last_reset.update({"mirror": decided, "mirror_cost": [f[1] for f in fits],
                                "template_score": ori.score})
        self._pose = (R, t)
        self._init_filter(R, t)
        delta = fits[choice][0] if math.isfinite(fits[choice][0]) else delta0
        z0 = delta + self._heights(R)
        self._local = LocalDepthTracker(self.local_calibration, self.model.feature_points[self._local_idx],
                                        self.microscope, z0=z0, branch_rule=self.branch_rule,
                                        hold_fraction=self.hold_fraction)
        if self.rigid:
            d0 = np.asarray(z0, float) - self.local_calibration.b
            ok = np.isfinite(d0) & self.local_calibration.success
            self._side = RigidSide(float(np.median(d0[ok])) if ok.any() else 0.0,
                                   hint_min_depth=self.side_hint_min_depth)
        self._expected_area = float(np.count_nonzero(self._silhouette(R, np.zeros(3))))
        self._pending = False

    # ------------------------------------------------------------ per frame
    @property
    def state(self) -> TrackerState:
        """A snapshot of the carried state (see :class:`TrackerState`)."""
        if self._kf is None:
            raise RuntimeError("PaperTracker.state: reset() first")
        R, t = self._pose
        g = self._global
        return TrackerState(frame=self._count, n_valid=self._n_valid, missed=self._missed,
                            R=R.copy(), t=t.copy(), uv=self._uv(R, t),
                            kalman_x=self._kf.x.copy(), kalman_P=self._kf.P.copy(),
                            R_ref=self._R_ref.copy(), stage_z=self._stage_z,
                            global_branch=int(g.branch), global_phi=self._phi,
                            feature_depth=self._depth_all.copy(),
                            feature_status=self._status.copy(), ambiguous=self._ambiguous,
                            reason=self._reason, global_split=float(g.calibration.z_s),
                            global_branch_is_guess=g.branch_is_guess,
                            contour_bias_px=np.asarray(self._bias_used, float).copy())

    def _invalid(self, reason: str, t0: float, timings: dict) -> Estimate:
        self._missed += 1
        self._reason = reason
        self.timings = timings
        timings["total"] = time.perf_counter() - t0
        F = len(self.model.feature_names) if self.model is not None else 0
        return Estimate(feature_depth=np.full(F, np.nan), valid=False, reason=reason,
                        extra={"frame": self._count - 1, "missed": self._missed,
                               "timings": dict(timings)})

    def estimate(self, frame: np.ndarray) -> Estimate:
        """One frame: contour, templates, Kalman, local and global depth.

        Returns
        -------
        Estimate
            ``uv``: projection of the model origin under the filtered pose;
            ``R``; ``t`` with t_z NaN; ``stage_z`` from the global method;
            ``feature_depth`` (F,) for all model features, NaN where not
            tracked, held, invalid or uncalibrated. A frame that cannot be
            used (wrong shape or dtype, NaN pixels, blank, object not wholly
            in the field of view) gives ``valid=False`` with the reason, and
            the carried state is left as it was.
            ``extra``: ``feature_status`` (F,) (-1 not tracked), ``phi``
            (global sharpness), ``branch``, ``global_valid``,
            ``global_reason``, ``region``, ``template_score``,
            ``template_accepted``, ``template_searched``, ``contour_boundary``
            (the rule the contour applied), ``ambiguous``, ``contour`` (its
            (K, 2) u-v points), ``contour_uv`` (centroid), ``offset_stage``
            (the stage the contour's and the symmetry's offset curves were
            read at), ``contour_bias_px`` and its ``contour_bias_source``,
            ``timings`` (s per stage).
        """
        if self._kf is None:
            raise RuntimeError("PaperTracker.estimate: reset() first")
        t0 = time.perf_counter()
        timings: dict = {}
        self._count += 1
        why = self._check_frame(frame, self.microscope.camera.shape)
        if why:
            return self._invalid(why, t0, timings)
        # -- contour
        ta = time.perf_counter()
        if np.issubdtype(frame.dtype, np.floating) and not np.isfinite(frame).all():
            n = int(np.count_nonzero(~np.isfinite(frame)))
            return self._invalid(f"frame contains {n} NaN/inf pixels", t0, timings)
        try:
            contour = self._contour(frame)
        except ValueError as exc:
            return self._invalid(f"frame rejected by the contour: {exc}", t0, timings)
        timings["contour"] = time.perf_counter() - ta
        timings["contour_on_crop"] = bool(self._contour_crop)
        if not contour.valid:
            return self._invalid(f"contour: {contour.reason}", t0, timings)
        if not self._plausible_area(contour.area):
            return self._invalid(f"contour: area {contour.area:.0f} px is not the object's (its "
                                 f"silhouette has {self._expected_area:.0f} px; accepted 0.4 to "
                                 "2.5 times that)", t0, timings)
        if self._pending:
            try:
                self._first_frame(frame)
            except (ConfigError, ValueError) as exc:
                return self._invalid(f"first frame: {exc}", t0, timings)
        # -- Kalman prediction over the frames since the last valid one
        ta = time.perf_counter()
        kf = self._kf
        x_keep, P_keep = kf.x.copy(), kf.P.copy()
        for _ in range(self._missed + 1):
            kf.predict()
        R_pred, t_pred = state_to_pose(kf.x, self._R_ref)
        timings["kalman"] = time.perf_counter() - ta
        # -- the position from the centre of symmetry (position="symmetry"); the offset
        # curves (symmetry's and the contour's) are read at one stage for the frame
        ta = time.perf_counter()
        offset_stage = self._lookup_stage()
        sym_uv, sym_why = self._symmetric_position(frame, contour.centroid, R_pred, offset_stage)
        timings["symmetry"] = time.perf_counter() - ta
        # -- templates from the prediction
        ta = time.perf_counter()
        try:
            floor = (None if self.template_search_margin is None
                     else self.min_template_score - self.template_search_margin)
            bias, bias_source = self._bias_for(R_pred, offset_stage)
            centroid = contour.centroid - bias
            ori = self._orient.update(contour.mask, R_pred, np.r_[t_pred[:2], math.nan],
                                      centroid=centroid,
                                      min_start_score=floor if floor and floor > 0 else None,
                                      max_move_deg=self.max_template_step_deg)
        except ValueError as exc:
            kf.x, kf.P = x_keep, P_keep
            return self._invalid(f"orientation: {exc}", t0, timings)
        timings["orientation"] = time.perf_counter() - ta
        # -- Kalman update with the template pose
        ta = time.perf_counter()
        move = symmetric_geodesic_deg(ori.R, R_pred, self.model.symmetries)
        accepted = ori.score >= self.min_template_score and move <= self.max_template_step_deg
        spin = tilt = near = None
        if accepted:
            z = pose_to_measurement(ori.R, np.r_[ori.t[:2], 0.0], self._R_ref,
                                    self.model.symmetries, R_pred)[_MEAS_IDX]
            Rm = None
            if sym_uv is not None:
                # the position from the centre of symmetry (the templates' from the
                # contour centroid)
                z[:2] = self._uv_to_xy(sym_uv)
                Rm = self._kf.R.copy()
                Rm[:2, :2] = np.eye(2) * self.r_symmetry ** 2
            kf.update(z, R=Rm)
        else:
            # a poor mask (defocus halo, clutter): the position from the contour
            # centroid, the spin about the object's axis from the tooth harmonic
            # (spin_cue), the tilt from the two faces (tilt_cue) or predicted
            sil = self._origin_silhouette(R_pred)
            big = 1e6
            if sym_uv is not None:
                xy, r_xy = self._uv_to_xy(sym_uv), self.r_symmetry
            else:
                xy, r_xy = self._uv_to_xy(centroid - self._centroid_offset(R_pred, sil)), self.r_centroid
            Rm = np.diag([r_xy ** 2, r_xy ** 2, big, big, big])
            z = np.r_[xy, kf.x[3:6]]
            a = np.array([0.0, 0.0, 1.0])          # the optical axis
            R_spun = R_pred                        # the prediction turned by the spin, if measured
            if self.spin_cue:
                tspin = time.perf_counter()
                spin = measure_spin(frame, sil[0], centroid, self.microscope, self._spin_order,
                                    sigma_scale_deg=self.spin_sigma_scale_deg,
                                    min_amplitude=self.spin_min_amplitude)
                timings["spin"] = time.perf_counter() - tspin
                ta += timings["spin"]           # (not counted twice in the Kalman line)
                # a step of more than half the aliasing period (90/N) is not trusted
                max_step = min(self.spin_max_step_deg, 45.0 / max(self._spin_order, 1))
                if spin.valid and abs(spin.delta_deg) <= max_step:
                    # the image turned about the optical axis: a rotation measured along
                    # z only (the rate and the tilt across it stay unmeasured)
                    R_spun = rot_z(math.radians(spin.delta_deg)) @ R_pred
                    z[2:5] = pose_to_measurement(R_spun, np.zeros(3), self._R_ref)[3:6]
                    sig = math.radians(spin.sigma_deg)
                    Rm[2:5, 2:5] = sig ** 2 * np.outer(a, a) + big * (np.eye(3) - np.outer(a, a))
                else:
                    spin = replace(spin, valid=False, reason=spin.reason or (
                        f"step {spin.delta_deg:.1f} deg beyond {max_step:g} deg "
                        "(spin_max_step_deg, at most 45/N)"))
            near = self._near_cap(R_pred)
            if near is not None:
                tt = time.perf_counter()
                spun = spin is not None and spin.valid
                tilt = self._tilt.measure(frame, R_spun, xy, near)
                timings["tilt"] = time.perf_counter() - tt
                ta += timings["tilt"]           # (not counted twice in the Kalman line)
                if tilt.valid:
                    # the whole rotation measured: across the optical axis by the tilt,
                    # along it by the spin where that was measured
                    z[2:5] = pose_to_measurement(tilt.R, np.zeros(3), self._R_ref)[3:6]
                    st = math.radians(self.tilt_sigma_deg)
                    s_ax = math.radians(spin.sigma_deg) ** 2 if spun else big
                    Rm[2:5, 2:5] = s_ax * np.outer(a, a) + st ** 2 * (np.eye(3) - np.outer(a, a))
            kf.update(z, R=Rm)
            # no rotation rate measured: stop the rotation where it is (extrapolating a
            # noisy angular rate over many unmeasured frames drifts without bound, and
            # the tilt cue measures where the tilt is, not how fast it turns), all but
            # the spin rate where the spin was measured
            kf.x = kf.x.copy()
            w = kf.x[9:12]
            kf.x[9:12] = float(w @ a) * a if (spin is not None and spin.valid) else 0.0
        kf.x, self._R_ref = recentre(kf.x, self._R_ref)
        R, t = state_to_pose(kf.x, self._R_ref)
        t = np.r_[t[:2], math.nan]
        uv = self._uv(R, t)
        timings["kalman"] += time.perf_counter() - ta
        # -- local depth at the features under the filtered pose
        ta = time.perf_counter()
        loc = self._local.update(frame, R, t)
        fd = np.full(len(self.model.feature_names), np.nan)
        st = np.full(len(self.model.feature_names), -1, dtype=np.int8)
        fresh = (loc.status == OK) | (loc.status == PEAK)
        hint = None
        if self._side is not None:     # one side of focus for the rigid body
            b = self.local_calibration.b
            d_f = np.where(fresh, loc.z - b, np.nan)
            if self.window_cue is not None:
                # the windows the local tracker has just measured (loc.uv)
                hint, _ = self.window_cue.side_hint(
                    d_f, window_mean_deviation(frame, loc.uv, self.window_size))
            d, _ = self._side.apply(d_f, self._local, hint=hint)
            loc.z[fresh] = b[fresh] + d[fresh]
        fd[self._local_idx] = np.where(fresh, loc.z, np.nan)
        st[self._local_idx] = loc.status
        self._depth_all = np.full_like(fd, np.nan)
        self._depth_all[self._local_idx] = loc.z
        timings["local_depth"] = time.perf_counter() - ta
        # -- global depth in the box around the object
        ta = time.perf_counter()
        region = self._box(uv)
        phi = focus_measure(self.global_focus, frame, region=region, **self.global_focus_params)
        branch = None
        sgn, q = 0, math.nan
        if self.global_side_cue == "local" or (self.global_side_cue == "local_guess"
                                                and self._global.branch_is_guess
                                                and self._side is not None
                                                and self._side.hint_used):
            c1, c2 = self._global.candidates(phi)
            s_loc = self._local_stage(loc.z, fresh)
            if np.isfinite(s_loc) and abs(c1 - c2) > self.global_cue_min_gap:
                branch = 1 if abs(c1 - s_loc) <= abs(c2 - s_loc) else 2
        if self.phase_calibration is not None:
            sgn, q = phase_side(frame, self._silhouette(R, t))
            branch = self.phase_calibration.branch_hint(*self._global.candidates(phi), sgn, q)
        g = self._global.update(phi, branch=branch)
        stage, fusion = float(g.value), {"stage_global": float(g.value), "stage_local": math.nan,
                                         "stage_local_sigma": math.nan,
                                         "stage_global_sigma": math.nan, "stage_from": "global"}
        if self.stage_fusion and g.valid:
            stage, fusion = self._fused_stage(float(g.value), float(phi), loc, fresh, R)
        timings["global_depth"] = time.perf_counter() - ta
        # -- commit
        self._pose = (R, t)
        self._bias_used, self._bias_source = np.asarray(bias, float).copy(), bias_source
        self._last_bbox = np.asarray(contour.region_bbox, float)
        self._missed = 0
        self._n_valid += 1
        self._stage_prev = self._stage_z
        self._stage_z, self._phi = stage, float(phi)
        self._status = st
        self._ambiguous = bool(self._ambiguous and ori.ambiguous)
        reasons = []
        if not g.valid:
            reasons.append(f"global depth: {g.reason}")
        n_held = int(np.sum(loc.status == HELD))
        n_bad = int(np.sum((loc.status == INVALID) | (loc.status == UNCALIBRATED)))
        if n_bad:
            reasons.append(f"local depth: {n_bad} feature(s) invalid or uncalibrated")
        if self._ambiguous:
            reasons.append("mirror twin not ruled out (tilt sign)")
        if not accepted:
            searched = "" if ori.n_polls else ", not searched"
            tilt_note = ("tilt from the two faces" if tilt is not None and tilt.valid
                         else "tilt predicted")
            how = (f"spin from the tooth harmonic, {tilt_note}" if spin is not None and spin.valid
                   else ("orientation predicted" if tilt_note == "tilt predicted"
                         else f"spin predicted, {tilt_note}"))
            reasons.append(f"template rejected (IoU {ori.score:.3f}, move {move:.2f} deg{searched}): "
                           f"{how}, position from the "
                           f"{'centre of symmetry' if sym_uv is not None else 'contour'}")
        self._reason = "; ".join(reasons)
        timings["total"] = time.perf_counter() - t0
        self.timings = timings
        return Estimate(stage_z=stage, uv=uv, R=R.copy(), t=t.copy(), feature_depth=fd,
                        valid=True, reason=self._reason,
                        extra={"feature_status": st, "n_held": n_held, "phi": float(phi),
                               "branch": int(g.branch), "global_valid": bool(g.valid),
                               "global_reason": g.reason, "region": region,
                               "template_score": float(ori.score),
                               "phase_sign": int(sgn), "global_branch_measured": branch,
                               "side_hint": hint,
                               "template_accepted": bool(accepted),
                               "template_searched": bool(ori.n_polls),
                               "contour_boundary": contour.boundary,
                               "ambiguous": self._ambiguous, "contour": contour.contour,
                               "contour_uv": contour.centroid, "offset_stage": offset_stage,
                               "contour_bias_px": np.asarray(bias, float).copy(),
                               "contour_bias_source": bias_source,
                               "position_source": "symmetry" if sym_uv is not None else "contour",
                               "symmetry_note": sym_why,
                               **fusion,
                               "spin_used": bool(spin is not None and spin.valid),
                               "spin_delta_deg": math.nan if spin is None else spin.delta_deg,
                               "spin_sigma_deg": math.nan if spin is None else spin.sigma_deg,
                               "spin_amplitude": math.nan if spin is None else spin.amplitude,
                               "tilt_used": bool(tilt is not None and tilt.valid),
                               "tilt_near": near,
                               "tilt_gain": math.nan if tilt is None else tilt.gain,
                               "tilt_twin_ratio": math.nan if tilt is None else tilt.twin_ratio,
                               "timings": dict(timings)})
