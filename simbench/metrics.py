"""Error metrics: estimates against exact ground truth.

One pure function per error, in the style of the BOP toolkit's
``bop_toolkit_lib/pose_error.py`` (``err(R_est, t_est, R_gt, t_gt, ...)``),
vectorised over frames: every pose error accepts a single pose ((3, 3) and
(3,)) and returns a float, or a trajectory ((N, 3, 3) and (N, 3)) and returns
an (N,) array. Definitions and units are listed in ``docs/metrics.md``.

References
----------
.. [BOP18] T. Hodan, F. Michel et al., "BOP: Benchmark for 6D Object Pose
   Estimation", ECCV 2018.
.. [BOP20] T. Hodan, M. Sundermeyer et al., "BOP Challenge 2020 on 6D Object
   Localization", ECCV Workshops 2020.
.. [HIN12] S. Hinterstoisser et al., "Model Based Training, Detection and Pose
   Estimation of Texture-Less 3D Objects in Heavily Cluttered Scenes",
   ACCV 2012 (ADD and ADI).

Conventions
-----------
- Lengths in um, image positions in px as (u, v) = (col, row), angles in
  degrees at this interface (people read them).
- A pose (R, t) maps model points to world: ``X = R p + t``.
- Symmetries are BOP-style (S, 4, 4) model-frame transforms ``S`` (identity
  included): the pose (R S_R, R S_t + t) looks the same as (R, t).
- Invalid estimates are NaN. Per-frame error functions propagate them (the
  frame's error is NaN); summaries exclude them and *report* how many there
  were (``n_invalid``, ``invalid_fraction``). Recall scores count them as
  misses, as BOP counts a missing estimate. Nothing is dropped silently:
  the scalar depth errors refuse NaN unless asked to omit them.
- Ground truth must be finite everywhere.

Parallel projection and MSPD: the microscope is object-space telecentric
(paper eq. 1-2, :func:`scenes.camera.project`), so a pixel position does not
depend on world z. MSPD here projects with that model instead of BOP's pinhole
``K``; it is therefore blind to an error in t_z *by construction* (and to any
error that only moves points along z). Depth must be scored with the depth
errors, te or MSSD.

This module needs numpy, scipy and :mod:`scenes` only (no Mitsuba).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from scipy import spatial

from scenes.camera import Microscope, project_points
from scenes.jsonable import jsonable
from scenes.errors import ConfigError

__all__ = [
    # thresholds
    "MSSD_THRESHOLDS_REL", "MSPD_THRESHOLDS_PX", "MSPD_REFERENCE_WIDTH_PX",
    "ADD_THRESHOLD_REL", "ROTATION_TOLERANCE",
    # depth
    "depth_rmse", "depth_mae", "depth_max_abs", "depth_bias", "depth_errors",
    "cycle_index", "depth_errors_per_cycle",
    # image position, rotation, translation
    "xy_error_px", "xy_error_um", "rotation_error_deg", "rotation_error_sym_deg", "spin_error_deg",
    "translation_error",
    # local (per-feature) depth
    "feature_depth_errors",
    # BOP 6-DoF errors
    "mssd", "mspd", "add", "add_sym", "adi", "add_s",
    # scores
    "summarize_errors", "recall", "average_recall", "mssd_thresholds",
    "mspd_thresholds", "add_thresholds",
    # trajectory
    "TRAJECTORY_FIELDS", "score_trajectory", "interval_coverage",
]

#: BOP 2019/2020 MSSD correctness thresholds, as fractions of the object
#: diameter: 0.05, 0.10, ..., 0.50 [BOP20].
MSSD_THRESHOLDS_REL = np.round(np.arange(0.05, 0.51, 0.05), 10)
#: BOP 2019/2020 MSPD correctness thresholds in px for a 640 px wide image:
#: 5, 10, ..., 50 [BOP20]. BOP scales them by image width / 640.
MSPD_THRESHOLDS_PX = np.arange(5.0, 51.0, 5.0)
#: Image width (px) at which :data:`MSPD_THRESHOLDS_PX` hold.
MSPD_REFERENCE_WIDTH_PX = 640.0
#: ADD / ADI correctness threshold: 0.1 of the object diameter [HIN12].
ADD_THRESHOLD_REL = 0.1
#: Largest |R^T R - I| entry (and |det R - 1|) accepted as a rotation.
ROTATION_TOLERANCE = 1e-5

# Frames per chunk x symmetries x points kept below this many 3-vectors.
_CHUNK_POINTS = 1_000_000


# ----------------------------------------------------------------------------
# input checking
# ----------------------------------------------------------------------------

def _shape_error(name: str, arr: np.ndarray, expected: str) -> ConfigError:
    return ConfigError(name, f"array of shape {tuple(arr.shape)}", f"must have shape {expected}")


def _as_frames(x, name: str, tail: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    """``x`` as (N, *tail) float array and whether a single frame was given."""
    a = np.asarray(x, dtype=float)
    k = len(tail)
    if a.shape == tail:
        return a[None], True
    if a.ndim == k + 1 and a.shape[1:] == tail:
        return a, False
    exp = "(" + ", ".join(map(str, tail)) + ")"
    expn = "(N, " + ", ".join(map(str, tail)) + ")"
    raise _shape_error(name, a, f"{exp} or {expn}")


def _as_series(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = a[None]
    if a.ndim != 1:
        raise _shape_error(name, a, "(N,)")
    return a


def _same_frames(names_arrays) -> int:
    """Common frame count of (name, array) pairs, else a ConfigError."""
    (n0, a0), *rest = names_arrays
    for n, a in rest:
        if len(a) != len(a0):
            raise ConfigError(n, f"{len(a)} frames",
                              f"must have as many frames as {n0} ({len(a0)})")
    return len(a0)


def _require_finite(a: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ConfigError(name, f"non-finite value at index {tuple(int(i) for i in idx)}",
                          "ground truth must be finite everywhere")


def _frame_valid(*arrays: np.ndarray) -> np.ndarray:
    """(N,) True where every array is finite in that frame."""
    ok = None
    for a in arrays:
        f = np.isfinite(a).reshape(len(a), -1).all(axis=1)
        ok = f if ok is None else ok & f
    return ok


def _check_rotations(R: np.ndarray, name: str, valid: np.ndarray | None = None) -> None:
    """Raise unless each (finite) R[i] is a proper rotation within tolerance."""
    idx = np.arange(len(R)) if valid is None else np.flatnonzero(valid)
    if idx.size == 0:
        return
    Rv = R[idx]
    orth = np.abs(np.einsum("nki,nkj->nij", Rv, Rv) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(Rv)
    bad = (orth > ROTATION_TOLERANCE) | (np.abs(det - 1.0) > ROTATION_TOLERANCE)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"{name}[{int(idx[j])}]",
                          f"|R^T R - I|max = {orth[j]:.3g}, det = {det[j]:.6g}",
                          f"must be a proper rotation (tolerance {ROTATION_TOLERANCE}); "
                          "project it with scenes.geometry.nearest_rotation")


def _as_points(pts, name: str = "pts") -> np.ndarray:
    p = np.asarray(pts, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise _shape_error(name, p, "(P, 3) with P >= 1")
    _require_finite(p, name)
    return p


def _as_symmetries(syms, name: str = "symmetries") -> np.ndarray:
    s = np.asarray(syms, dtype=float)
    if s.shape == (4, 4):
        s = s[None]
    if s.ndim != 3 or s.shape[1:] != (4, 4) or len(s) == 0:
        raise _shape_error(name, s, "(S, 4, 4) with S >= 1")
    _require_finite(s, name)
    _check_rotations(s[:, :3, :3], f"{name}[:, :3, :3]")
    return s


def _pair(est, gt, name: str, tail: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, bool]:
    """Estimate and truth as (N, *tail) arrays with the same N; truth finite."""
    e, s1 = _as_frames(est, f"{name}_est", tail)
    g, s2 = _as_frames(gt, f"{name}_gt", tail)
    if s1 != s2:
        raise ConfigError(f"{name}_est", f"array of shape {np.shape(est)}",
                          f"must be one frame or N frames like {name}_gt {np.shape(gt)}")
    _same_frames([(f"{name}_gt", g), (f"{name}_est", e)])
    _require_finite(g, f"{name}_gt")
    return e, g, s1


def _out(values: np.ndarray, single: bool):
    return float(values[0]) if single else values


# ----------------------------------------------------------------------------
# depth errors (global depth, paper Sec. II-C)
# ----------------------------------------------------------------------------

def _depth_residuals(z_est, z_gt, nan_policy: str) -> np.ndarray:
    """Signed residuals z_est - z_gt of the valid frames, after checks."""
    ze, zg = _as_series(z_est, "z_est"), _as_series(z_gt, "z_gt")
    _same_frames([("z_gt", zg), ("z_est", ze)])
    _require_finite(zg, "z_gt")
    if nan_policy not in ("raise", "omit"):
        raise ConfigError("nan_policy", nan_policy, "must be 'raise' or 'omit'")
    ok = np.isfinite(ze)
    if not ok.all():
        if nan_policy == "raise":
            raise ConfigError("z_est", f"{int((~ok).sum())} of {len(ze)} frames not finite",
                              "pass nan_policy='omit' to exclude them, or use depth_errors(), "
                              "which excludes and counts them")
    return ze[ok] - zg[ok]


def depth_rmse(z_est, z_gt, nan_policy: str = "raise") -> float:
    """Root-mean-square depth error.

    ``rmse = sqrt( mean_i (z_est[i] - z_gt[i])^2 )``, over the valid frames.

    Parameters
    ----------
    z_est, z_gt : (N,) array_like
        Estimated and true depth, um. ``z_gt`` must be finite.
    nan_policy : {'raise', 'omit'}
        What to do with non-finite estimates: refuse, or leave those frames
        out (count them with :func:`depth_errors`).

    Returns
    -------
    float
        um; NaN if no frame is valid.
    """
    r = _depth_residuals(z_est, z_gt, nan_policy)
    return float(np.sqrt(np.mean(r ** 2))) if r.size else math.nan


def depth_mae(z_est, z_gt, nan_policy: str = "raise") -> float:
    """Mean absolute depth error ``mean_i |z_est[i] - z_gt[i]|`` (um).

    Parameters as :func:`depth_rmse`.
    """
    r = _depth_residuals(z_est, z_gt, nan_policy)
    return float(np.mean(np.abs(r))) if r.size else math.nan


def depth_max_abs(z_est, z_gt, nan_policy: str = "raise") -> float:
    """Largest absolute depth error ``max_i |z_est[i] - z_gt[i]|`` (um).

    Parameters as :func:`depth_rmse`.
    """
    r = _depth_residuals(z_est, z_gt, nan_policy)
    return float(np.max(np.abs(r))) if r.size else math.nan


def depth_bias(z_est, z_gt, nan_policy: str = "raise") -> float:
    """Mean signed depth error ``mean_i (z_est[i] - z_gt[i])`` (um).

    Positive: the estimate lies deeper (larger z) than the truth on average.
    Parameters as :func:`depth_rmse`.
    """
    r = _depth_residuals(z_est, z_gt, nan_policy)
    return float(np.mean(r)) if r.size else math.nan


def interval_coverage(err, se, level: float = 0.95) -> dict:
    """How often the estimator's own intervals hold the truth.

    Parameters
    ----------
    err : (N,) or (N, D) array_like
        Estimate minus truth; NaN marks a frame without an estimate.
    se : array_like, the shape of ``err``
        The estimator's standard error of each estimate (> 0); NaN where it
        gave none.
    level : float
        The intervals' nominal coverage, in (0, 1): ``+- z se`` with z the
        normal quantile (1.96 at 0.95).

    Returns
    -------
    dict
        ``level``, ``coverage`` (the fraction of entries with both finite whose
        interval holds the truth; NaN if none), ``n`` (those entries),
        ``rms_normalised`` (the root mean square of err / se: 1 for honest
        standard errors) and ``median_se``.
    """
    from scipy.stats import norm
    if not (0 < level < 1):
        raise ConfigError("level", level, "must be in (0, 1)")
    e = np.asarray(err, dtype=float)
    s_ = np.asarray(se, dtype=float)
    if e.shape != s_.shape:
        raise ConfigError("se", f"shape {s_.shape}", f"must match err's {e.shape}")
    if (s_[np.isfinite(s_)] <= 0).any():
        raise ConfigError("se", "a value <= 0", "standard errors must be > 0 (NaN where none)")
    ok = np.isfinite(e) & np.isfinite(s_)
    n = int(ok.sum())
    if not n:
        return {"level": level, "coverage": math.nan, "n": 0, "rms_normalised": math.nan,
                "median_se": math.nan}
    q = float(norm.ppf(0.5 + level / 2))
    ratio = e[ok] / s_[ok]
    return {"level": level, "coverage": float(np.mean(np.abs(ratio) <= q)), "n": n,
            "rms_normalised": float(np.sqrt(np.mean(ratio ** 2))), "median_se": float(np.median(s_[ok]))}


def depth_errors(z_est, z_gt) -> dict:
    """All depth errors at once, NaN estimates excluded and counted.

    Parameters
    ----------
    z_est : (N,) array_like
        Estimated depth, um; NaN marks an invalid frame.
    z_gt : (N,) array_like
        True depth, um (finite).

    Returns
    -------
    dict
        ``rmse, mae, max_abs, bias`` (um, NaN when no frame is valid),
        ``n_frames, n_valid, n_invalid`` and ``invalid_fraction``
        (n_invalid / n_frames).
    """
    ze, zg = _as_series(z_est, "z_est"), _as_series(z_gt, "z_gt")
    n = _same_frames([("z_gt", zg), ("z_est", ze)])
    r = _depth_residuals(ze, zg, "omit")
    out = {
        "rmse": float(np.sqrt(np.mean(r ** 2))) if r.size else math.nan,
        "mae": float(np.mean(np.abs(r))) if r.size else math.nan,
        "max_abs": float(np.max(np.abs(r))) if r.size else math.nan,
        "bias": float(np.mean(r)) if r.size else math.nan,
        "n_frames": int(n),
        "n_valid": int(r.size),
        "n_invalid": int(n - r.size),
        "invalid_fraction": float((n - r.size) / n) if n else math.nan,
    }
    return out


def cycle_index(n_frames: int, period_frames: float | None = None, phase=None,
                start_frame: float = 0.0) -> np.ndarray:
    """Cycle number of each frame of a periodic trajectory.

    Exactly one of ``period_frames`` and ``phase`` must be given.

    Parameters
    ----------
    n_frames : int
        Number of frames N.
    period_frames : float, optional
        Period in frames (need not be an integer). Frame i belongs to cycle
        ``floor((i - start_frame) / period_frames)``.
    phase : (N,) array_like, optional
        Unwrapped phase of the trajectory, radians, non-decreasing (use
        ``np.unwrap`` on a wrapped phase). Frame i belongs to cycle
        ``floor(phase[i] / (2 pi))``.
    start_frame : float
        Frame at which cycle 0 starts (``period_frames`` only).

    Returns
    -------
    (N,) ndarray of int
    """
    if (period_frames is None) == (phase is None):
        raise ConfigError("period_frames/phase", (period_frames, "array" if phase is not None else None),
                          "give exactly one of period_frames and phase")
    if period_frames is not None:
        p = float(period_frames)
        if not (np.isfinite(p) and p > 0):
            raise ConfigError("period_frames", period_frames, "must be a finite number > 0")
        return np.floor((np.arange(n_frames) - float(start_frame)) / p).astype(int)
    ph = _as_series(phase, "phase")
    if len(ph) != n_frames:
        raise ConfigError("phase", f"{len(ph)} frames", f"must have one value per frame ({n_frames})")
    _require_finite(ph, "phase")
    if np.any(np.diff(ph) < 0):
        raise ConfigError("phase", "decreasing values",
                          "must be unwrapped and non-decreasing (apply np.unwrap)")
    return np.floor(ph / (2.0 * np.pi) + 1e-12).astype(int)


def depth_errors_per_cycle(z_est, z_gt, period_frames: float | None = None, phase=None,
                           start_frame: float = 0.0) -> dict:
    """Depth errors cycle by cycle for a periodic trajectory.

    The paper (Sec. III-C) notes that the global-depth reconstruction error is
    similar for all cycles ("phases") of its periodic triangular trajectory;
    this breakdown checks that. Each cycle gets :func:`depth_errors`; the
    spread of the RMSE over the *complete* cycles summarises how similar they
    are.

    Parameters
    ----------
    z_est, z_gt : (N,) array_like
        Estimated (NaN = invalid) and true depth, um.
    period_frames, phase, start_frame
        Cycle assignment, see :func:`cycle_index` (exactly one of
        ``period_frames`` and ``phase``).

    Returns
    -------
    dict
        ``cycles``: list, one dict per cycle present, in order, with
        ``cycle`` (index), ``first_frame``, ``last_frame``, ``complete``
        (the cycle lies wholly inside the recording: for a period, its
        whole span of frames is present; for a phase, its frames reach to
        within one median phase step of both cycle boundaries) and the
        :func:`depth_errors` keys. ``n_cycles``, ``n_complete``;
        ``rmse_min``, ``rmse_max``, ``rmse_mean``, ``rmse_std`` (population)
        over the complete cycles with a finite RMSE (NaN if none).
    """
    ze, zg = _as_series(z_est, "z_est"), _as_series(z_gt, "z_gt")
    n = _same_frames([("z_gt", zg), ("z_est", ze)])
    _require_finite(zg, "z_gt")
    cyc = cycle_index(n, period_frames=period_frames, phase=phase, start_frame=start_frame)
    if phase is not None:
        ph = _as_series(phase, "phase")
        steps = np.diff(ph)
        dphi = float(np.median(steps)) if steps.size else 2 * np.pi
    cycles = []
    for k in np.unique(cyc):
        idx = np.flatnonzero(cyc == k)
        if period_frames is not None:
            p = float(period_frames)
            lo, hi = start_frame + k * p, start_frame + (k + 1) * p  # frames in [lo, hi)
            complete = bool(lo >= 0 - 1e-9 and hi <= n + 1e-9)
        else:
            lo_ph, hi_ph = 2 * np.pi * k, 2 * np.pi * (k + 1)
            tol = dphi * (1 + 1e-9) + 1e-12
            complete = bool(ph[idx[0]] - lo_ph <= tol and hi_ph - ph[idx[-1]] <= tol)
        entry = {"cycle": int(k), "first_frame": int(idx[0]), "last_frame": int(idx[-1]),
                 "complete": complete}
        entry.update(depth_errors(ze[idx], zg[idx]))
        cycles.append(entry)
    rm = np.array([c["rmse"] for c in cycles if c["complete"] and np.isfinite(c["rmse"])])
    stats = {
        "rmse_min": float(rm.min()) if rm.size else math.nan,
        "rmse_max": float(rm.max()) if rm.size else math.nan,
        "rmse_mean": float(rm.mean()) if rm.size else math.nan,
        "rmse_std": float(rm.std()) if rm.size else math.nan,
    }
    return {"cycles": cycles, "n_cycles": len(cycles),
            "n_complete": int(sum(c["complete"] for c in cycles)), **stats}


# ----------------------------------------------------------------------------
# image position, rotation, translation
# ----------------------------------------------------------------------------

def xy_error_px(uv_est, uv_gt):
    """Image-plane position error in pixels.

    ``e[i] = || uv_est[i] - uv_gt[i] ||_2`` with (u, v) = (col, row).

    Parameters
    ----------
    uv_est, uv_gt : (2,) or (N, 2) array_like
        Estimated and true image position of the object (e.g. the projected
        model origin, or the contour centroid), px.

    Returns
    -------
    float or (N,) ndarray
        px; NaN where the estimate is not finite.
    """
    e, g, single = _pair(uv_est, uv_gt, "uv", (2,))
    return _out(np.linalg.norm(e - g, axis=1), single)


def _um_per_px(microscope) -> tuple[float, float]:
    """Object-space (x, y) pixel size in um from a Microscope or a number."""
    if isinstance(microscope, Microscope):
        K = np.asarray(microscope.K, dtype=float)
        return 1.0 / K[0, 0], 1.0 / K[1, 1]
    s = float(microscope)
    if not (np.isfinite(s) and s > 0):
        raise ConfigError("um_per_px", microscope, "must be a Microscope or a number > 0")
    return s, s


def xy_error_um(uv_est, uv_gt, microscope):
    """Object-space x-y position error in um, from image positions in px.

    ``e[i] = || K^-1 (uv_est[i] - uv_gt[i]) ||_2``, K = diag(p_x, p_y) px/um
    (paper eq. 2), i.e. the pixel error times ``um_per_px`` for square pixels.

    Parameters
    ----------
    uv_est, uv_gt : (2,) or (N, 2) array_like
        Image positions, px.
    microscope : Microscope or float
        The microscope (its K), or the object-space pixel size in um/px.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    e, g, single = _pair(uv_est, uv_gt, "uv", (2,))
    sx, sy = _um_per_px(microscope)
    d = (e - g) * np.array([sx, sy])
    return _out(np.linalg.norm(d, axis=1), single)


def _geodesic_rad(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) of Ra^T Rb for stacks (..., 3, 3).

    arccos((tr M - 1) / 2) computed as atan2(|vee(M - M^T)| / 2, (tr M - 1) / 2),
    equal on SO(3) and accurate near 0 and pi (arccos loses half the digits
    near 0).
    """
    M = np.swapaxes(Ra, -1, -2) @ Rb
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    w = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                  M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    s = 0.5 * np.linalg.norm(w, axis=-1)
    return np.arctan2(s, np.clip(c, -1.0, 1.0))


def rotation_error_deg(R_est, R_gt):
    """Geodesic rotation error (BOP's ``re``, [BOP18]) in degrees.

    ``e = arccos( clip( (tr(R_est^T R_gt) - 1) / 2, -1, 1 ) )``, the angle of
    the relative rotation, in [0, 180] deg. Evaluated with the equivalent
    atan2 form for accuracy at small angles.

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (N, 3, 3) array_like
        Estimated and true model-to-world rotations (proper rotations within
        :data:`ROTATION_TOLERANCE`; NaN estimates allowed).

    Returns
    -------
    float or (N,) ndarray
        Degrees; NaN where the estimate is not finite.
    """
    Re, Rg, single = _pair(R_est, R_gt, "R", (3, 3))
    _check_rotations(Rg, "R_gt")
    ok = _frame_valid(Re)
    _check_rotations(Re, "R_est", ok)
    e = np.full(len(Re), np.nan)
    e[ok] = np.degrees(_geodesic_rad(Re[ok], Rg[ok]))
    return _out(e, single)


def _twist_rad(Q: np.ndarray) -> np.ndarray:
    """Signed angle (rad) of the twist about the world z axis in the swing-twist
    decomposition of Q (..., 3, 3): ``2 atan2(q_z, q_w)`` of its quaternion, which is
    ``atan2(Q10 - Q01, Q00 + Q11)``, in (-pi, pi]."""
    return np.arctan2(Q[..., 1, 0] - Q[..., 0, 1], Q[..., 0, 0] + Q[..., 1, 1])


def spin_error_deg(R_est, R_gt, symmetries=None):
    """Spin error in degrees: the twist about the optical (world z) axis of ``R_est R_gt^T``.

    The part of the rotation error that turns the image in its plane (what
    a matcher of the image against a turned reference measures), apart from
    the tilt. With ``symmetries`` (rotation parts of the model's discrete
    symmetries, identity included) the least over the equivalent truths
    ``R_gt S``, so a gear's spin is scored modulo its tooth angle.

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (N, 3, 3) array_like
        Estimated and true model-to-world rotations.
    symmetries : (S, 4, 4) array_like, optional
        As :func:`rotation_error_sym_deg` takes them (``model.symmetries``).

    Returns
    -------
    float or (N,) ndarray
        |twist| in [0, 180] deg; NaN where the estimate is not finite.
    """
    Re, Rg, single = _pair(R_est, R_gt, "R", (3, 3))
    _check_rotations(Rg, "R_gt")
    ok = _frame_valid(Re)
    _check_rotations(Re, "R_est", ok)
    S = np.eye(3)[None] if symmetries is None else _as_symmetries(symmetries)[:, :3, :3]
    e = np.full(len(Re), np.nan)
    if ok.any():
        Q = Re[ok][:, None] @ np.swapaxes(S, -1, -2)[None] @ np.swapaxes(Rg[ok], -1, -2)[:, None]
        e[ok] = np.degrees(np.abs(_twist_rad(Q)).min(axis=1))
    return _out(e, single)


def rotation_error_sym_deg(R_est, R_gt, symmetries):
    """Symmetry-aware geodesic rotation error in degrees.

    ``e = min_s  angle(R_est^T R_gt S_s)``, S_s the rotation parts of the
    model's discrete symmetries (identity included), so an estimate that is
    off by a symmetry of the object (e.g. 45 deg about the axis of an 8-tooth
    gear) scores 0. Rotational analogue of BOP's MSSD symmetry handling
    [BOP18, BOP20].

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (N, 3, 3) array_like
        Rotations, as in :func:`rotation_error_deg`.
    symmetries : (S, 4, 4) array_like
        Model-frame symmetry transforms (``ObjectModel.symmetries``).

    Returns
    -------
    float or (N,) ndarray
        Degrees; NaN where the estimate is not finite.
    """
    Re, Rg, single = _pair(R_est, R_gt, "R", (3, 3))
    _check_rotations(Rg, "R_gt")
    S = _as_symmetries(symmetries)[:, :3, :3]
    ok = _frame_valid(Re)
    _check_rotations(Re, "R_est", ok)
    e = np.full(len(Re), np.nan)
    if ok.any():
        Rgs = Rg[ok][:, None] @ S[None]                      # (n, S, 3, 3)
        ang = _geodesic_rad(Re[ok][:, None], Rgs)            # (n, S)
        e[ok] = np.degrees(ang.min(axis=1))
    return _out(e, single)


def translation_error(t_est, t_gt):
    """Translation error (BOP's ``te``, [BOP18]): ``||t_est - t_gt||_2`` in um.

    Parameters
    ----------
    t_est, t_gt : (3,) or (N, 3) array_like
        Estimated and true translations, um.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    e, g, single = _pair(t_est, t_gt, "t", (3,))
    return _out(np.linalg.norm(e - g, axis=1), single)


# ----------------------------------------------------------------------------
# local (per-feature) depth, paper Sec. II-D
# ----------------------------------------------------------------------------

def _residual_stats(r: np.ndarray) -> dict:
    return {
        "rmse": float(np.sqrt(np.mean(r ** 2))) if r.size else math.nan,
        "mae": float(np.mean(np.abs(r))) if r.size else math.nan,
        "max_abs": float(np.max(np.abs(r))) if r.size else math.nan,
        "bias": float(np.mean(r)) if r.size else math.nan,
    }


def feature_depth_errors(z_est, z_gt, in_range=None, feature_names=None) -> dict:
    """Per-feature local-depth errors (paper eq. 7 estimates vs. truth).

    For each feature j, with residuals ``r_ij = z_est[i, j] - z_gt[i, j]``
    over the *used* entries (finite estimate and ``in_range[i, j]``):
    rmse, mae, max_abs and bias as in :func:`depth_errors`. Entries are
    counted, never dropped silently: ``n_entries = n_used + n_nan +
    n_out_of_range`` where n_nan counts non-finite estimates and
    n_out_of_range finite estimates whose true depth lay outside the
    feature's calibrated range (the caller's mask).

    Parameters
    ----------
    z_est : (N, F) array_like
        Estimated local depth of each feature in each frame, um (NaN =
        invalid).
    z_gt : (N, F) array_like
        True local depth, um (finite).
    in_range : (N, F) or (F,) array_like of bool, optional
        True where the feature was within its calibrated range; None means
        everywhere.
    feature_names : sequence of F str, optional
        Names for the per-feature table; ``f00, f01, ...`` if omitted.

    Returns
    -------
    dict
        ``per_feature``: {name: {rmse, mae, max_abs, bias, n_entries, n_used,
        n_nan, n_out_of_range, invalid_fraction}}; ``overall``: the same over
        all used entries pooled; ``overall_all_finite``: errors over every
        finite entry regardless of range (what ignoring the mask would give);
        ``n_frames``, ``n_features``.
    """
    ze, zg = np.asarray(z_est, dtype=float), np.asarray(z_gt, dtype=float)
    if zg.ndim != 2:
        raise _shape_error("feature_z_gt", zg, "(N, F)")
    if ze.shape != zg.shape:
        raise _shape_error("feature_z_est", ze, f"{zg.shape} like feature_z_gt")
    _require_finite(zg, "feature_z_gt")
    N, F = zg.shape
    if in_range is None:
        m = np.ones((N, F), dtype=bool)
    else:
        m0 = np.asarray(in_range)
        if m0.dtype != bool:
            if not (np.issubdtype(m0.dtype, np.number) and np.isin(m0, (0, 1)).all()):
                raise ConfigError("feature_in_range", f"dtype {m0.dtype}",
                                  "must be a boolean mask (or 0/1)")
            m0 = m0.astype(bool)
        if m0.shape not in ((N, F), (F,)):
            raise _shape_error("feature_in_range", m0, f"({N}, {F}) or ({F},)")
        m = np.broadcast_to(m0, (N, F))
    if feature_names is None:
        names = [f"f{j:02d}" for j in range(F)]
    else:
        names = [str(n) for n in feature_names]
        if len(names) != F:
            raise ConfigError("feature_names", f"{len(names)} names", f"must name all {F} features")
    fin = np.isfinite(ze)
    used = fin & m
    r = ze - zg

    def block(cols) -> dict:
        u, f = used[:, cols], fin[:, cols]
        n_entries = int(u.size)
        d = _residual_stats(r[:, cols][u])
        n_nan = int((~f).sum())
        d.update({"n_entries": n_entries, "n_used": int(u.sum()), "n_nan": n_nan,
                  "n_out_of_range": int((f & ~m[:, cols]).sum()),
                  "invalid_fraction": float(n_nan / n_entries) if n_entries else math.nan})
        return d

    per = {names[j]: block([j]) for j in range(F)}
    allc = list(range(F))
    return {"per_feature": per, "overall": block(allc),
            "overall_all_finite": _residual_stats(r[fin]),
            "n_frames": int(N), "n_features": int(F)}


# ----------------------------------------------------------------------------
# BOP 6-DoF pose errors
# ----------------------------------------------------------------------------

def _pose_inputs(R_est, t_est, R_gt, t_gt):
    Re, single = _as_frames(R_est, "R_est", (3, 3))
    te_, s2 = _as_frames(t_est, "t_est", (3,))
    Rg, s3 = _as_frames(R_gt, "R_gt", (3, 3))
    tg, s4 = _as_frames(t_gt, "t_gt", (3,))
    if len({single, s2, s3, s4}) != 1:
        raise ConfigError("R_est/t_est/R_gt/t_gt", "mixed single-frame and (N, ...) inputs",
                          "give all four for one frame or all four for N frames")
    _same_frames([("R_gt", Rg), ("t_gt", tg), ("R_est", Re), ("t_est", te_)])
    _require_finite(Rg, "R_gt")
    _require_finite(tg, "t_gt")
    _check_rotations(Rg, "R_gt")
    ok = _frame_valid(Re, te_)
    _check_rotations(Re, "R_est", ok)
    return Re, te_, Rg, tg, ok, single


def _chunks(n: int, per_frame: int):
    step = max(1, _CHUNK_POINTS // max(1, per_frame))
    for a in range(0, n, step):
        yield slice(a, min(n, a + step))


def _sym_differences(Re, te_, Rg, tg, S, pts):
    """World displacements X_est - X_gt,S of every model point: (n, S, P, 3).

    ``(R_est - R_gt S_R) x + (t_est - t_gt - R_gt S_t)``: the difference form,
    so that the identity symmetry of an exact estimate gives exactly 0.
    """
    D = Re[:, None] - Rg[:, None] @ S[None, :, :3, :3]                         # (n, S, 3, 3)
    dt = te_[:, None] - tg[:, None] - np.einsum("nij,sj->nsi", Rg, S[:, :3, 3])  # (n, S, 3)
    return np.einsum("nsij,pj->nspi", D, pts) + dt[:, :, None]


def mssd(R_est, t_est, R_gt, t_gt, pts, symmetries):
    """Maximum Symmetry-Aware Surface Distance (MSSD) [BOP20].

    ``e = min_{S in symmetries} max_{x in pts} || (R_est x + t_est)
    - (R_gt S_R x + R_gt S_t + t_gt) ||_2``  (um).

    Parameters
    ----------
    R_est, t_est : (3, 3), (3,) or (N, 3, 3), (N, 3)
        Estimated pose(s); R model-to-world, t in um. NaN frames allowed.
    R_gt, t_gt : same shapes
        True pose(s).
    pts : (P, 3) array_like
        Model points, um (BOP: the mesh vertices).
    symmetries : (S, 4, 4) array_like
        Discrete model-frame symmetries, identity included.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    Re, te_, Rg, tg, ok, single = _pose_inputs(R_est, t_est, R_gt, t_gt)
    p = _as_points(pts)
    S = _as_symmetries(symmetries)
    e = np.full(len(Re), np.nan)
    idx = np.flatnonzero(ok)
    for sl in _chunks(idx.size, len(S) * len(p)):
        i = idx[sl]
        d = np.linalg.norm(_sym_differences(Re[i], te_[i], Rg[i], tg[i], S, p), axis=-1)
        e[i] = d.max(axis=2).min(axis=1)                                    # (n, S, P) -> (n,)
    return _out(e, single)


def mspd(R_est, t_est, R_gt, t_gt, pts, symmetries, microscope: Microscope):
    """Maximum Symmetry-Aware Projection Distance (MSPD) [BOP20], parallel projection.

    ``e = min_{S in symmetries} max_{x in pts} || proj(R_est x + t_est)
    - proj(R_gt S_R x + R_gt S_t + t_gt) ||_2``  (px),

    with ``proj`` the microscope's object-space telecentric projection
    ``K P X + c`` (paper eq. 1-2, :func:`scenes.camera.project_points`)
    instead of BOP's pinhole. Because ``P`` drops world z, MSPD ignores an
    error in t_z (and any error moving points only along z) by construction.
    The projection being affine, the distance is evaluated as
    ``proj(X_est - X_gt) - proj(0)`` (exactly 0 for an exact estimate).

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts, symmetries
        As in :func:`mssd`.
    microscope : Microscope
        Supplies K and the principal point.

    Returns
    -------
    float or (N,) ndarray
        px; NaN where the estimate is not finite.
    """
    if not isinstance(microscope, Microscope):
        raise ConfigError("microscope", type(microscope).__name__, "must be a scenes.camera.Microscope")
    Re, te_, Rg, tg, ok, single = _pose_inputs(R_est, t_est, R_gt, t_gt)
    p = _as_points(pts)
    S = _as_symmetries(symmetries)
    # The projection is affine (K P X + c), so proj(X_e) - proj(X_g) = proj(X_e - X_g) - proj(0).
    origin = project_points(np.zeros(3), microscope)
    e = np.full(len(Re), np.nan)
    idx = np.flatnonzero(ok)
    for sl in _chunks(idx.size, len(S) * len(p)):
        i = idx[sl]
        dX = _sym_differences(Re[i], te_[i], Rg[i], tg[i], S, p)           # (n, S, P, 3)
        du = project_points(dX, microscope) - origin                        # (n, S, P, 2)
        e[i] = np.linalg.norm(du, axis=-1).max(axis=2).min(axis=1)
    return _out(e, single)


def add(R_est, t_est, R_gt, t_gt, pts):
    """Average Distance of model points (ADD) [HIN12], no symmetry handling.

    ``e = mean_{x in pts} || (R_est x + t_est) - (R_gt x + t_gt) ||_2``  (um).

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts
        As in :func:`mssd`.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    Re, te_, Rg, tg, ok, single = _pose_inputs(R_est, t_est, R_gt, t_gt)
    p = _as_points(pts)
    e = np.full(len(Re), np.nan)
    i = np.flatnonzero(ok)
    if i.size:
        D = Re[i] - Rg[i]
        d = p @ np.swapaxes(D, -1, -2) + (te_[i] - tg[i])[:, None]
        e[i] = np.linalg.norm(d, axis=-1).mean(axis=1)
    return _out(e, single)


def add_sym(R_est, t_est, R_gt, t_gt, pts, symmetries):
    """ADD minimised over the model's discrete symmetries.

    ``e = min_{S in symmetries} mean_{x in pts} || (R_est x + t_est)
    - (R_gt S_R x + R_gt S_t + t_gt) ||_2``  (um): ADD [HIN12] with the
    symmetry handling of MSSD [BOP20] (the mean in place of the max). Unlike
    :func:`adi` it keeps point correspondences, so it does not reward a pose
    that merely overlaps the surface. When every symmetry permutes ``pts``,
    ``adi <= add_sym <= add``.

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts, symmetries
        As in :func:`mssd`.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    Re, te_, Rg, tg, ok, single = _pose_inputs(R_est, t_est, R_gt, t_gt)
    p = _as_points(pts)
    S = _as_symmetries(symmetries)
    e = np.full(len(Re), np.nan)
    idx = np.flatnonzero(ok)
    for sl in _chunks(idx.size, len(S) * len(p)):
        i = idx[sl]
        dX = _sym_differences(Re[i], te_[i], Rg[i], tg[i], S, p)
        e[i] = np.linalg.norm(dX, axis=-1).mean(axis=2).min(axis=1)
    return _out(e, single)


def adi(R_est, t_est, R_gt, t_gt, pts):
    """Average distance for objects with indistinguishable views (ADI, "ADD-S") [HIN12].

    ``e = mean_{x1 in pts} min_{x2 in pts} || (R_gt x1 + t_gt)
    - (R_est x2 + t_est) ||_2``  (um): each ground-truth model point to its
    nearest estimated model point (as BOP's ``adi``). It needs no symmetry
    list (it is invariant to any symmetry that permutes ``pts``) but it also
    forgives poses that only overlap the surface.

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts
        As in :func:`mssd`.

    Returns
    -------
    float or (N,) ndarray
        um; NaN where the estimate is not finite.
    """
    Re, te_, Rg, tg, ok, single = _pose_inputs(R_est, t_est, R_gt, t_gt)
    p = _as_points(pts)
    e = np.full(len(Re), np.nan)
    for i in np.flatnonzero(ok):
        pe = p @ Re[i].T + te_[i]
        pg = p @ Rg[i].T + tg[i]
        d, _ = spatial.cKDTree(pe).query(pg, k=1)
        e[i] = d.mean()
    return _out(e, single)


#: Common name of :func:`adi`.
add_s = adi


# ----------------------------------------------------------------------------
# summaries and recall scores
# ----------------------------------------------------------------------------

def summarize_errors(errors) -> dict:
    """Statistics of a per-frame error series, NaN frames excluded and counted.

    Parameters
    ----------
    errors : (N,) array_like
        Non-negative per-frame errors (any unit); NaN = invalid frame.

    Returns
    -------
    dict
        ``mean, median, rmse, max`` over the valid frames (NaN if none),
        ``n_frames, n_valid, n_invalid, invalid_fraction``.
    """
    e = _as_series(errors, "errors")
    ok = np.isfinite(e)
    v = e[ok]
    n = len(e)
    return {
        "mean": float(v.mean()) if v.size else math.nan,
        "median": float(np.median(v)) if v.size else math.nan,
        "rmse": float(np.sqrt(np.mean(v ** 2))) if v.size else math.nan,
        "max": float(v.max()) if v.size else math.nan,
        "n_frames": int(n), "n_valid": int(v.size), "n_invalid": int(n - v.size),
        "invalid_fraction": float((n - v.size) / n) if n else math.nan,
    }


def recall(errors, thresholds) -> np.ndarray:
    """Fraction of frames whose error is below each threshold [BOP20].

    ``recall[k] = #{i : errors[i] < thresholds[k]} / N``: strictly below, as
    BOP's pose matching; an invalid (NaN) frame is a miss, as BOP counts a
    missing estimate.

    Parameters
    ----------
    errors : (N,) array_like
        Per-frame errors; NaN = invalid.
    thresholds : (T,) array_like
        Correctness thresholds, in the unit of ``errors``.

    Returns
    -------
    (T,) ndarray
        Recall in [0, 1] (NaN for N = 0).
    """
    e = _as_series(errors, "errors")
    th = _as_series(thresholds, "thresholds")
    if not np.all(np.isfinite(th)):
        raise ConfigError("thresholds", th.tolist(), "must be finite")
    if len(e) == 0:
        return np.full(len(th), np.nan)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(e)[:, None] & (e[:, None] < th[None, :])
    return hit.mean(axis=0)


def average_recall(errors, thresholds) -> float:
    """BOP average recall: the mean of :func:`recall` over the thresholds [BOP20]."""
    return float(np.mean(recall(errors, thresholds)))


def mssd_thresholds(diameter: float, rel=MSSD_THRESHOLDS_REL) -> np.ndarray:
    """Absolute MSSD thresholds (um): ``rel * diameter`` [BOP20].

    Parameters
    ----------
    diameter : float
        Object diameter, um (``ObjectModel.diameter``).
    rel : (T,) array_like
        Fractions of the diameter; BOP's 0.05 .. 0.50 by default.
    """
    d = float(diameter)
    if not (np.isfinite(d) and d > 0):
        raise ConfigError("diameter", diameter, "must be a finite length > 0 (um)")
    return _as_series(rel, "rel") * d


def mspd_thresholds(image_width_px: float, px=MSPD_THRESHOLDS_PX) -> np.ndarray:
    """Absolute MSPD thresholds (px): ``px * image_width / 640`` [BOP20].

    BOP normalises the MSPD error by 640 / image width before comparing it
    with 5 .. 50 px; scaling the thresholds instead is the same test.

    Parameters
    ----------
    image_width_px : float
        Image width, px (``microscope.camera.width``).
    px : (T,) array_like
        Thresholds for a 640 px wide image; BOP's 5 .. 50 by default.
    """
    w = float(image_width_px)
    if not (np.isfinite(w) and w > 0):
        raise ConfigError("image_width_px", image_width_px, "must be > 0")
    return _as_series(px, "px") * (w / MSPD_REFERENCE_WIDTH_PX)


def add_thresholds(diameter: float, rel=ADD_THRESHOLD_REL) -> np.ndarray:
    """Absolute ADD / ADI thresholds (um): ``rel * diameter``, 0.1 by default [HIN12]."""
    return mssd_thresholds(diameter, rel=np.atleast_1d(rel))


# ----------------------------------------------------------------------------
# a whole trajectory
# ----------------------------------------------------------------------------

#: Fields :func:`score_trajectory` reads from the estimate / ground-truth
#: dicts, with their shapes and units.
TRAJECTORY_FIELDS = {
    "z": "(N,) global depth, um",
    "uv": "(N, 2) image position of the object (u, v), px",
    "R": "(N, 3, 3) model-to-world rotation",
    "t": "(N, 3) translation, um",
    "feature_z": "(N, F) local depth of each feature, um",
    "z_se": "(N,) est only: the estimator's standard error of z, um (scored as interval coverage)",
    "uv_se": "(N, 2) est only: the estimator's standard errors of u and v, px",
    "feature_in_range": "(N, F) or (F,) bool: entries the estimator places in its calibrated range "
                        "(from its own estimates, never from the truth); scored beside every entry",
}


def _recall_block(errors, thresholds, unit: str, rel=None) -> dict:
    r = recall(errors, thresholds)
    d = {"thresholds": thresholds, "unit": unit, "recall": r,
         "average_recall": float(np.mean(r))}
    if rel is not None:
        d["thresholds_rel"] = rel
    return d


def score_trajectory(est: Mapping, gt: Mapping, model, microscope: Microscope, *,
                     period_frames: float | None = None, phase=None,
                     feature_in_range=None, feature_names=None, points=None,
                     mssd_rel=MSSD_THRESHOLDS_REL, mspd_px=MSPD_THRESHOLDS_PX,
                     add_rel=ADD_THRESHOLD_REL, per_frame: bool = False) -> dict:
    """Every metric the fields present allow, as a JSON-serialisable dict.

    Parameters
    ----------
    est, gt : mapping of str to array_like
        Estimates and ground truth by field (see :data:`TRAJECTORY_FIELDS`):
        ``z`` (N,), ``uv`` (N, 2) px, ``R`` (N, 3, 3), ``t`` (N, 3) um,
        ``feature_z`` (N, F) um; ``gt`` may also hold ``feature_in_range``.
        All arrays hold the same N frames. NaN in ``est`` marks invalid
        frames. A metric is computed when its fields are in both dicts;
        others are listed under ``skipped``; unknown keys under ``ignored``.
        A side without ``uv`` but with ``t`` takes the projection of ``t``
        (the model origin) as its image position.
    model : scenes.model.ObjectModel
        The object: mesh vertices (MSSD/MSPD/ADD points), symmetries,
        diameter, feature names.
    microscope : Microscope
        K, principal point and image width (xy in um, MSPD, thresholds).
    period_frames, phase : optional
        Periodic trajectory: adds the per-cycle depth breakdown
        (:func:`depth_errors_per_cycle`). ``phase`` may also be ``gt["phase"]``.
    feature_in_range : (N, F) or (F,) bool, optional
        Overrides ``gt["feature_in_range"]``: the restricted per-feature
        figure (``feature_depth.overall``) counts only these entries; the
        figure over every finite estimate (``overall_all_finite``) stands
        beside it. The mask must come from the estimator (what it knows),
        never from the truth.
    feature_names : sequence of str, optional
        Default: ``model.feature_names`` when F matches.
    points : (P, 3) array_like, optional
        Model points for the 6-DoF errors; default the mesh vertices.
    mssd_rel, mspd_px, add_rel
        Recall thresholds (BOP's by default), see :func:`mssd_thresholds`,
        :func:`mspd_thresholds`, :func:`add_thresholds`.
    per_frame : bool
        Also return the per-frame error series (NaN as None).

    Returns
    -------
    dict
        Sections ``depth``, ``xy``, ``rotation``, ``translation``, ``pose``
        (MSSD, MSPD, ADD, ADD-sym, ADI with recall scores), ``feature_depth``,
        as available, plus ``n_frames``, ``fields``, ``skipped``,
        ``ignored``, ``notes``. Only plain Python types; NaN becomes None.
    """
    if not isinstance(microscope, Microscope):
        raise ConfigError("microscope", type(microscope).__name__, "must be a scenes.camera.Microscope")
    known_est = {"z", "uv", "R", "t", "feature_z", "z_se", "uv_se"}
    known_gt = {"z", "uv", "R", "t", "feature_z", "feature_in_range", "phase"}
    ignored = sorted([f"est.{k}" for k in est if k not in known_est]
                     + [f"gt.{k}" for k in gt if k not in known_gt])
    arrays = {}
    for side, d in (("gt", gt), ("est", est)):  # truth first: a mismatch blames est
        for k in ("z", "uv", "R", "t", "feature_z"):
            if k in d:
                arrays[f"{side}.{k}"] = np.asarray(d[k], dtype=float)
    if not arrays:
        raise ConfigError("est/gt", "no known fields", f"expected some of {sorted(known_est)}")
    for name, a in arrays.items():
        if a.ndim == 0:
            raise _shape_error(name, a, "(N, ...) with one row per frame")
    n = _same_frames(list(arrays.items()))

    def both(k):
        return f"est.{k}" in arrays and f"gt.{k}" in arrays

    out: dict = {"n_frames": n, "fields": sorted(arrays), "skipped": [], "ignored": ignored,
                 "notes": []}
    series: dict = {}
    for k in ("z", "uv", "R", "t", "feature_z"):
        if (f"est.{k}" in arrays) != (f"gt.{k}" in arrays):
            missing = "gt" if f"est.{k}" in arrays else "est"
            out["skipped"].append(f"{k}: not in {missing}")

    # global depth
    if both("z"):
        ze, zg = arrays["est.z"], arrays["gt.z"]
        out["depth"] = depth_errors(ze, zg)
        ph = phase if phase is not None else gt.get("phase")
        if period_frames is not None or ph is not None:
            out["depth"]["per_cycle"] = depth_errors_per_cycle(ze, zg, period_frames=period_frames,
                                                               phase=ph)
        series["depth_error_um"] = ze - zg
        if "z_se" in est:
            out["depth"]["interval"] = interval_coverage(ze - zg, _as_series(est["z_se"], "est.z_se"))

    # image position: uv where given, else the projection of t (the model origin)
    def uv_of(side):
        if f"{side}.uv" in arrays:
            return arrays[f"{side}.uv"], f"{side}.uv"
        if f"{side}.t" in arrays:
            tt = _as_frames(arrays[f"{side}.t"], f"{side}.t", (3,))[0]
            return project_points(tt, microscope), f"{side}.t"
        return None, None

    (uv_e, src_e), (uv_g, src_g) = uv_of("est"), uv_of("gt")
    if uv_e is not None and uv_g is not None:
        e_px = xy_error_px(uv_e, uv_g)
        e_um = xy_error_um(uv_e, uv_g, microscope)
        d = uv_e - uv_g
        okf = np.isfinite(d).all(axis=1)
        out["xy"] = {"source": {"est": src_e, "gt": src_g},
                     "px": summarize_errors(e_px), "um": summarize_errors(e_um),
                     "bias_uv_px": d[okf].mean(axis=0) if okf.any() else [math.nan, math.nan]}
        if "t" in (src_e[-1], src_g[-1]):
            out["notes"].append(f"xy error of {src_e} against {src_g}; a t is taken as the "
                                "projection of the model origin")
        series["xy_error_px"] = e_px
        if "uv_se" in est and src_e == "est.uv":
            out["xy"]["interval"] = interval_coverage(d, _as_frames(est["uv_se"], "est.uv_se", (2,))[0])
        out["skipped"] = [k for k in out["skipped"] if not k.startswith("uv:")]

    syms = model.symmetries
    if both("R"):
        re_ = rotation_error_deg(arrays["est.R"], arrays["gt.R"])
        rs_ = rotation_error_sym_deg(arrays["est.R"], arrays["gt.R"], syms)
        sp_ = spin_error_deg(arrays["est.R"], arrays["gt.R"], syms)
        out["rotation"] = {"geodesic_deg": summarize_errors(re_),
                           "geodesic_sym_deg": summarize_errors(rs_),
                           "spin_sym_deg": summarize_errors(sp_),
                           "n_symmetries": int(len(syms))}
        series["spin_error_sym_deg"] = sp_
        series["rotation_error_deg"] = re_
        series["rotation_error_sym_deg"] = rs_

    if both("t"):
        te_e, te_g = arrays["est.t"], arrays["gt.t"]
        te_ = translation_error(te_e, te_g)
        d = te_e - te_g
        okf = np.isfinite(d).all(axis=1)
        out["translation"] = {"te_um": summarize_errors(te_),
                              "bias_xyz_um": d[okf].mean(axis=0) if okf.any() else [math.nan] * 3,
                              "rmse_xyz_um": np.sqrt((d[okf] ** 2).mean(axis=0)) if okf.any()
                              else [math.nan] * 3}
        series["te_um"] = te_

    if both("R") and both("t"):
        pts = np.asarray(model.mesh.vertices if points is None else points, dtype=float)
        args = (arrays["est.R"], arrays["est.t"], arrays["gt.R"], arrays["gt.t"])
        e_mssd = mssd(*args, pts, syms)
        e_mspd = mspd(*args, pts, syms, microscope)
        e_add = add(*args, pts)
        e_adds = add_sym(*args, pts, syms)
        e_adi = adi(*args, pts)
        diam = float(model.diameter)
        add_th = add_thresholds(diam, add_rel)
        out["pose"] = {
            "diameter_um": diam, "n_points": int(len(pts)), "n_symmetries": int(len(syms)),
            "mssd_um": summarize_errors(e_mssd), "mspd_px": summarize_errors(e_mspd),
            "add_um": summarize_errors(e_add), "add_sym_um": summarize_errors(e_adds),
            "adi_um": summarize_errors(e_adi),
            "recall": {
                "mssd": _recall_block(e_mssd, mssd_thresholds(diam, mssd_rel), "um", rel=mssd_rel),
                "mspd": _recall_block(e_mspd, mspd_thresholds(microscope.camera.width, mspd_px),
                                      "px"),
                "add": _recall_block(e_add, add_th, "um", rel=np.atleast_1d(add_rel)),
                "add_sym": _recall_block(e_adds, add_th, "um", rel=np.atleast_1d(add_rel)),
                "adi": _recall_block(e_adi, add_th, "um", rel=np.atleast_1d(add_rel)),
            },
        }
        out["notes"].append("MSPD uses the parallel (telecentric) projection: it ignores t_z by "
                            "construction; depth is scored by depth, te and MSSD")
        series.update({"mssd_um": e_mssd, "mspd_px": e_mspd, "add_um": e_add,
                       "add_sym_um": e_adds, "adi_um": e_adi})
    elif both("R") or both("t"):
        out["skipped"].append("pose (MSSD/MSPD/ADD/ADI): needs both R and t in est and gt")

    if both("feature_z"):
        fz_e, fz_g = arrays["est.feature_z"], arrays["gt.feature_z"]
        mask = feature_in_range if feature_in_range is not None else gt.get("feature_in_range")
        names = feature_names
        if names is None and fz_g.ndim == 2 and fz_g.shape[1] == len(model.feature_names):
            names = model.feature_names
        out["feature_depth"] = feature_depth_errors(fz_e, fz_g, mask, names)
        series["feature_depth_error_um"] = fz_e - fz_g

    if per_frame:
        out["per_frame"] = series
    return jsonable(out)
