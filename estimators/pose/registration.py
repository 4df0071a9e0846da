"""Orthographic 2-D/3-D registration from clicked correspondences (paper eq. 8).

Model points P_M (N, 3) and their clicked pixels P_c (N, 2) give

    R0, t0 = argmin_{R, t} sum_i || P_c,i - K P (R P_M,i + t) ||^2,  R^T R = I.

Under the parallel projection t_z does not enter (third column of P is zero):
it is **not observable** and is returned as given (default 0); depth comes
from focus (sections II-C, II-D).

Solution
--------
Write a_i = K^-1 (P_c,i - c) (um) and M = P R (the first two rows of R). For
fixed R the best t_xy is ``mean(a) - M mean(P_M)``, so t is eliminated and
only R is searched (variable projection).

1. Closed-form start: the affine camera ``a_c = M X_c`` (centred points) by
   linear least squares; its rows are made orthonormal (polar factor of the
   2x3 matrix, ``U V^T`` from its SVD; the scale is known from K, so no scale
   is fitted) and the third row is their cross product. If the points are
   coplanar (normal n) the component of M along n is not determined by the
   linear fit; it follows from the row norms and orthogonality,
   ``m_k = A_k B^T + lambda_k n^T`` with ``lambda_k^2 = 1 - |A_k|^2`` and
   ``lambda_1 lambda_2 = -A_1 . A_2``: two solutions, +-lambda.
2. Refinement: ``scipy.optimize.least_squares`` (Levenberg-Marquardt) over a
   rotation vector w, ``R = exp([w]) R_start``, residuals in pixels.

The mirror ambiguity
--------------------
Let D = diag(1, 1, -1) (reflection of the world through a plane parallel to
the image) and H = I - 2 n n^T the reflection of the model through its plane
of least extent (normal n, through the points' mean). Because P D = P,

    P (D R H) X = P R (H X).

D R H is a proper rotation (det = (-1)(+1)(-1) = 1). For coplanar points
H X = X (about their own plane), so (D R H, t') projects *exactly* like
(R, t): the Necker-type twin of parallel projection, a rotation that tilts the
plane the other way. For non-planar points the twin differs by the off-plane
extent of the points times the tilt (e.g. for the gear's top/bottom corners,
11.2 um x sin(tilt)), which clicking noise can swamp. Both candidates are
refined and returned. Rule for the choice:

- if the larger residual sum exceeds the smaller by more than
  ``ambiguity_chi2`` x sigma^2 (sigma: the given ``sigma_px`` or the estimate
  from the best fit's residual, ``SSE / (2N - 5)``), the data decide: the
  lower residual wins and ``ambiguous`` is False;
- otherwise ``ambiguous`` is True and the candidate closest (geodesic) to
  ``R_prior`` is chosen; with no prior, the lower residual.

(For the special case of a model symmetric about the plane z = 0 with n = z,
D R H = D R D, the form often quoted.)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from scenes.camera import Microscope, project
from scenes.geometry import axis_angle_to_matrix

__all__ = ["PoseCandidate", "RegistrationResult", "register_orthographic", "register_features",
           "simulate_clicks", "mirror_twin", "geodesic_deg"]

_D = np.diag([1.0, 1.0, -1.0])


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees."""
    c = (np.trace(np.asarray(R1).T @ np.asarray(R2)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def mirror_twin(R: np.ndarray, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The parallel-projection twin D R H of R.

    Parameters
    ----------
    R : (3, 3) ndarray
        Model-to-world rotation.
    normal : (3,) array-like
        Model-frame normal n of the mirror plane H = I - 2 n n^T.

    Returns
    -------
    (3, 3) ndarray
        D R H with D = diag(1, 1, -1): a proper rotation whose projection of a
        point set symmetric under H equals that of R.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    H = np.eye(3) - 2.0 * np.outer(n, n)
    return _D @ np.asarray(R, dtype=float) @ H


@dataclass
class PoseCandidate:
    """One refined solution of eq. (8).

    Attributes
    ----------
    R : (3, 3) ndarray
    t : (3,) ndarray
        um; t[2] is the given t_z (unobservable).
    rms_px : float
        Root-mean-square reprojection error, px (over the N points, 2-D).
    sse_px2 : float
        Sum of squared residuals, px^2.
    success : bool
        The least-squares refinement converged.
    """

    R: np.ndarray
    t: np.ndarray
    rms_px: float
    sse_px2: float
    success: bool


@dataclass
class RegistrationResult:
    """Result of :func:`register_orthographic`.

    Attributes
    ----------
    R : (3, 3) ndarray
        Chosen model-to-world rotation.
    t : (3,) ndarray
        Translation, um; ``t[2]`` is the given ``t_z`` (not observable).
    rms_px : float
        RMS reprojection error of the chosen pose, px.
    residuals_px : (N, 2) ndarray
        Clicked minus reprojected pixels.
    success : bool
    message : str
    candidates : list of PoseCandidate
        Both mirror solutions (the second is the twin of the first start).
    chosen : int
        Index of the chosen candidate.
    ambiguous : bool
        True if the data do not separate the two candidates.
    distinct : bool
        True if the two candidates are different rotations (> 0.01 deg).
    planar : bool
        The model points are coplanar.
    sigma_px : float
        Noise level used in the ambiguity test (given or estimated).
    t_z_observable : bool
        Always False: parallel projection.
    nfev : int
        Residual evaluations of both refinements.
    """

    R: np.ndarray
    t: np.ndarray
    rms_px: float
    residuals_px: np.ndarray
    success: bool
    message: str
    candidates: list = field(default_factory=list)
    chosen: int = 0
    ambiguous: bool = False
    distinct: bool = True
    planar: bool = False
    sigma_px: float = float("nan")
    t_z_observable: bool = False
    nfev: int = 0


def _check(model_points, pixel_points):
    X = np.asarray(model_points, dtype=float)
    uv = np.asarray(pixel_points, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"model_points: expected an (N, 3) array (um), got shape {X.shape}")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"pixel_points: expected an (N, 2) array of (u, v) px, got shape {uv.shape}")
    if len(X) != len(uv):
        raise ValueError(f"model_points/pixel_points: {len(X)} model points but {len(uv)} clicks")
    if len(X) < 4:
        raise ValueError(f"model_points: need at least 4 correspondences, got {len(X)}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(uv))):
        raise ValueError("model_points/pixel_points: contain NaN or inf")
    return X, uv


def _orthonormal_rows(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M, full_matrices=False)
    Q = U @ Vt
    return np.vstack([Q, np.cross(Q[0], Q[1])])


def register_orthographic(model_points, pixel_points, microscope: Microscope, *,
                          t_z: float = 0.0, R_prior=None, sigma_px: float | None = None,
                          ambiguity_chi2: float = 9.0) -> RegistrationResult:
    """Pose from 2-D/3-D correspondences under parallel projection (eq. 8).

    Parameters
    ----------
    model_points : (N, 3) ndarray
        Model-frame points, um (N >= 4, not collinear).
    pixel_points : (N, 2) ndarray
        Their clicked image positions (u, v), px.
    microscope : Microscope
        Supplies K and the principal point.
    t_z : float
        Value returned as t[2] (um): not observable from the image (NaN
        allowed: "unknown").
    R_prior : (3, 3) ndarray, optional
        Breaks the mirror tie when the data cannot.
    sigma_px : float, optional
        Click noise (px) for the ambiguity test; estimated if omitted.
    ambiguity_chi2 : float
        Residual-sum difference, in sigma^2, that separates the candidates.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ValueError
        Shapes, fewer than 4 points, NaN, collinear points.
    """
    if not isinstance(microscope, Microscope):
        raise TypeError(f"microscope: expected scenes.camera.Microscope, got {type(microscope).__name__}")
    X, uv = _check(model_points, pixel_points)
    if np.isinf(t_z):
        raise ValueError(f"t_z: must be finite or NaN (unknown), got {t_z!r}")
    if sigma_px is not None and not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px: must be > 0, got {sigma_px!r}")
    if R_prior is not None:
        R_prior = np.asarray(R_prior, dtype=float)
        if R_prior.shape != (3, 3):
            raise ValueError(f"R_prior: expected a (3, 3) rotation, got shape {R_prior.shape}")
    N = len(X)
    K = microscope.K
    kdiag = np.array([K[0, 0], K[1, 1]])
    cu, cv = microscope.camera.center
    a = (uv - [cu, cv]) / kdiag                      # um in the world x-y plane
    Xm, am = X.mean(0), a.mean(0)
    Xc, ac = X - Xm, a - am
    _, s, Vt = np.linalg.svd(Xc, full_matrices=False)
    if s[0] <= 1e-9 or s[1] < 1e-6 * s[0]:
        raise ValueError("model_points: the points are collinear (or coincide): the rotation about "
                         "their line is not determined; click points spanning a plane or a volume")
    planar = bool(s[2] < 1e-6 * s[0])
    n = Vt[2]

    if planar:
        B = Vt[:2].T                                   # (3, 2) plane basis
        q = Xc @ B                                     # (N, 2)
        A = np.linalg.lstsq(q, ac, rcond=None)[0].T    # (2, 2): ac = A q
        l1 = np.sqrt(max(0.0, 1.0 - A[0] @ A[0]))
        l2 = np.sqrt(max(0.0, 1.0 - A[1] @ A[1]))
        if l1 * l2 > 0 and A[0] @ A[1] > 0:
            l2 = -l2
        M = A @ B.T + np.outer([l1, l2], n)
    else:
        M = np.linalg.lstsq(Xc, ac, rcond=None)[0].T   # (2, 3)
    R_start = _orthonormal_rows(M)
    starts = [R_start, mirror_twin(R_start, n)]

    def residual_px(w, R0):
        R = axis_angle_to_matrix(w) @ R0
        return ((ac - Xc @ R[:2].T) * kdiag).ravel()

    cands, nfev = [], 0
    for R0 in starts:
        sol = least_squares(residual_px, np.zeros(3), args=(R0,), method="lm", xtol=1e-12, ftol=1e-12)
        nfev += int(sol.nfev)
        R = axis_angle_to_matrix(sol.x) @ R0
        U, _, Wt = np.linalg.svd(R)
        R = U @ Wt
        txy = am - R[:2] @ Xm
        sse = float(np.sum(residual_px(np.zeros(3), R) ** 2))
        cands.append(PoseCandidate(R=R, t=np.array([txy[0], txy[1], float(t_z)]),
                                   rms_px=float(np.sqrt(sse / N)), sse_px2=sse,
                                   success=bool(sol.success)))

    order = np.argsort([c.sse_px2 for c in cands], kind="stable")
    best, other = int(order[0]), int(order[1])
    distinct = geodesic_deg(cands[0].R, cands[1].R) > 0.01
    dof = max(2 * N - 5, 1)
    sig = float(sigma_px) if sigma_px is not None else max(np.sqrt(cands[best].sse_px2 / dof), 1e-3)
    gap = (cands[other].sse_px2 - cands[best].sse_px2) / sig ** 2
    ambiguous = bool(distinct and gap < ambiguity_chi2)
    chosen = best
    if ambiguous and R_prior is not None:
        chosen = int(np.argmin([geodesic_deg(c.R, R_prior) for c in cands]))
    c = cands[chosen]
    res = (uv - project(X, c.R, c.t, microscope))
    if not distinct:
        msg = "both starts converged to one solution: no mirror ambiguity"
    elif ambiguous:
        msg = (f"mirror ambiguity: the twin's residual sum is only {gap:.2f} sigma^2 larger; chosen "
               + ("closest to R_prior" if R_prior is not None else "by lower residual (no prior)"))
    else:
        msg = f"mirror twin rejected by the data ({gap:.1f} sigma^2 worse)"
    msg += "; t_z is not observable under parallel projection (returned as given)"
    return RegistrationResult(R=c.R, t=c.t, rms_px=c.rms_px, residuals_px=res,
                              success=all(k.success for k in cands), message=msg, candidates=cands,
                              chosen=chosen, ambiguous=ambiguous, distinct=bool(distinct),
                              planar=planar, sigma_px=sig, t_z_observable=False, nfev=nfev)


def register_features(model, names, pixel_points, microscope: Microscope,
                      **kwargs) -> RegistrationResult:
    """Eq. (8) from clicks on named model features (e.g. ``protocol.Clicks``).

    Parameters
    ----------
    model : ObjectModel
        Supplies the feature points by name.
    names : sequence of str
        Clicked feature names.
    pixel_points : (N, 2) ndarray
        Clicked (u, v), px, in the order of ``names``.
    microscope : Microscope
    **kwargs
        Passed to :func:`register_orthographic`.
    """
    names = list(names)
    X = model.feature_points[model.feature_index(names)]
    return register_orthographic(X, pixel_points, microscope, **kwargs)


def simulate_clicks(model_points, R, t, microscope: Microscope, sigma_px: float = 1.0,
                    seed=None, round_to_pixel: bool = False) -> np.ndarray:
    """An operator's clicks on projected model points: truth plus Gaussian noise.

    Parameters
    ----------
    model_points : (N, 3) ndarray
        Model-frame points, um.
    R : (3, 3) ndarray
        True model-to-world rotation.
    t : (3,) ndarray
        True translation, um.
    microscope : Microscope
    sigma_px : float
        Standard deviation of the click error per axis, px (>= 0).
    seed : int or numpy.random.Generator, optional
    round_to_pixel : bool
        Round clicks to whole pixels (as a GUI would).

    Returns
    -------
    (N, 2) ndarray
        Clicked (u, v), px.
    """
    X = np.asarray(model_points, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"model_points: expected an (N, 3) array (um), got shape {X.shape}")
    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise ValueError(f"sigma_px: must be >= 0, got {sigma_px!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    uv = project(X, R, t, microscope) + rng.normal(0.0, sigma_px, (len(X), 2))
    return np.round(uv) if round_to_pixel else uv
