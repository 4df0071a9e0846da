"""Linear Kalman filter: pure predict/update functions and a small class.

In the style of filterpy (textbook names: state x, covariance P, transition
F, process noise Q, measurement matrix H, measurement noise R, innovation y,
its covariance S, gain K). States and measurements are 1-D arrays (n,) and
(m,); (n, 1) column vectors are accepted and flattened.

The paper adds Kalman filtering to the template-matching orientation
(section II-E.3). :func:`pose_constant_velocity_model` builds the model used
for a pose track:

- state (12,): position t = (x, y, z) in um, rotation vector r = (rx, ry, rz)
  in rad, then their rates (um/s, rad/s);
- rotation parametrisation: ``R = exp([r]) R_ref`` about a reference
  rotation ``R_ref`` (world-frame perturbation, the same as the template
  search). A rotation vector is a minimal, singularity-free chart near
  R_ref (|r| < pi), and for the small inter-frame rotations of a tracked
  gear a constant angular velocity is, to first order, a constant rate of r.
  :func:`recentre` moves the chart to the current estimate (R_ref <- exp([r])
  R_ref, r <- 0) after each update (the "multiplicative" / error-state
  practice), so r stays small and never wraps at pi;
  :func:`pose_to_measurement` chooses the symmetry-equivalent measurement
  nearest to the prediction so the gear's N-fold symmetry does not make r
  jump;
- dynamics: white-noise acceleration (continuous Wiener process), per axis
  ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError

from scenes.geometry import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["KalmanPrediction", "KalmanUpdate", "predict", "update", "KalmanFilter",
           "FilterResult", "rts_smoother", "LinearGaussianModel", "constant_velocity_model",
           "pose_constant_velocity_model", "pose_to_measurement", "state_to_pose", "Pose", "PoseChart", "recentre"]


class KalmanPrediction(NamedTuple):
    """Predicted state (n,) and covariance (n, n)."""
    x: np.ndarray
    P: np.ndarray


class KalmanUpdate(NamedTuple):
    """Posterior x (n,), P (n, n); innovation y (m,), its covariance S (m, m),
    gain K (n, m) and the log-likelihood of the measurement."""
    x: np.ndarray
    P: np.ndarray
    y: np.ndarray
    S: np.ndarray
    K: np.ndarray
    log_likelihood: float


def _vec(a, name, n=None):
    v = np.asarray(a, dtype=float)
    if v.ndim == 2 and v.shape[1] == 1:
        v = v[:, 0]
    if v.ndim != 1 or (n is not None and v.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise ValueError(f"{name}: expected a vector of shape {want}, got shape {np.shape(a)}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: contains NaN or inf")
    return v


def _mat(a, name, shape):
    M = np.asarray(a, dtype=float)
    if M.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name}: contains NaN or inf")
    return M


def predict(x, P, F, Q, B=None, u=None) -> KalmanPrediction:
    """Kalman prediction: ``x = F x + B u``, ``P = F P F^T + Q``.

    Parameters
    ----------
    x : (n,) ndarray
    P : (n, n) ndarray
    F : (n, n) ndarray
    Q : (n, n) ndarray
    B : (n, k) ndarray, optional
    u : (k,) ndarray, optional

    Returns
    -------
    KalmanPrediction
        Named tuple (x, P).
    """
    x = _vec(x, "x")
    n = len(x)
    P = _mat(P, "P", (n, n))
    F = _mat(F, "F", (n, n))
    Q = _mat(Q, "Q", (n, n))
    xp = F @ x
    if B is not None or u is not None:
        if B is None or u is None:
            raise ValueError("B, u: give both the control matrix and the control input, or neither")
        u = _vec(u, "u")
        xp = xp + _mat(B, "B", (n, len(u))) @ u
    Pp = F @ P @ F.T + Q
    return KalmanPrediction(xp, 0.5 * (Pp + Pp.T))


def update(x, P, z, R, H) -> KalmanUpdate:
    """Kalman measurement update (Joseph form for the covariance).

    Parameters
    ----------
    x : (n,) ndarray
        Prior state.
    P : (n, n) ndarray
        Prior covariance.
    z : (m,) ndarray
        Measurement.
    R : (m, m) ndarray
        Measurement noise covariance.
    H : (m, n) ndarray
        Measurement matrix.

    Returns
    -------
    KalmanUpdate
        Named tuple (x, P, y, S, K, log_likelihood).

    Raises
    ------
    ValueError
        Bad shapes, NaN, or an innovation covariance S that is not positive
        definite.
    """
    x = _vec(x, "x")
    n = len(x)
    P = _mat(P, "P", (n, n))
    z = _vec(z, "z")
    m = len(z)
    R = _mat(R, "R", (m, m))
    H = _mat(H, "H", (m, n))
    y = z - H @ x
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    try:
        c = cho_factor(S, lower=True)
    except LinAlgError as exc:
        raise ValueError(f"S = H P H^T + R is not positive definite (check R and P): {exc}") from exc
    K = cho_solve(c, PHt.T).T
    xn = x + K @ y
    IKH = np.eye(n) - K @ H
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    maha = float(y @ cho_solve(c, y))
    logdet = 2.0 * float(np.sum(np.log(np.diag(c[0]))))
    ll = -0.5 * (maha + logdet + m * np.log(2.0 * np.pi))
    return KalmanUpdate(xn, 0.5 * (Pn + Pn.T), y, S, K, ll)


@dataclass
class FilterResult:
    """Output of :meth:`KalmanFilter.batch_filter`.

    Attributes
    ----------
    x : (T, n) ndarray
        Posterior states.
    P : (T, n, n) ndarray
        Posterior covariances.
    x_prior : (T, n) ndarray
        Predicted states.
    P_prior : (T, n, n) ndarray
    log_likelihood : float
        Sum over the measured steps.
    measured : (T,) bool ndarray
        Which steps had a measurement (NaN rows are skipped).
    """

    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray
    log_likelihood: float
    measured: np.ndarray


class KalmanFilter:
    """A linear Kalman filter holding its state; uses :func:`predict`/:func:`update`.

    Parameters
    ----------
    dim_x, dim_z : int
        State and measurement sizes.
    F, H, Q, R : ndarray, optional
        Model matrices (identity / zero defaults as in filterpy:
        F = I, H = 0, Q = I, R = I).
    x : (dim_x,) ndarray, optional
        Initial state (zeros).
    P : (dim_x, dim_x) ndarray, optional
        Initial covariance (identity).

    Attributes
    ----------
    y, S, K, log_likelihood
        Of the last update.
    """

    def __init__(self, dim_x: int, dim_z: int, F=None, H=None, Q=None, R=None, x=None, P=None):
        if not (isinstance(dim_x, (int, np.integer)) and dim_x >= 1):
            raise ValueError(f"dim_x: must be an integer >= 1, got {dim_x!r}")
        if not (isinstance(dim_z, (int, np.integer)) and dim_z >= 1):
            raise ValueError(f"dim_z: must be an integer >= 1, got {dim_z!r}")
        self.dim_x, self.dim_z = int(dim_x), int(dim_z)
        n, m = self.dim_x, self.dim_z
        self.F = np.eye(n) if F is None else _mat(F, "F", (n, n))
        self.H = np.zeros((m, n)) if H is None else _mat(H, "H", (m, n))
        self.Q = np.eye(n) if Q is None else _mat(Q, "Q", (n, n))
        self.R = np.eye(m) if R is None else _mat(R, "R", (m, m))
        self.x = np.zeros(n) if x is None else _vec(x, "x", n)
        self.P = np.eye(n) if P is None else _mat(P, "P", (n, n))
        self.y = np.zeros(m)
        self.S = np.zeros((m, m))
        self.K = np.zeros((n, m))
        self.log_likelihood = 0.0

    @classmethod
    def from_model(cls, model: "LinearGaussianModel", x=None, P=None) -> "KalmanFilter":
        """A filter with the matrices of a :class:`LinearGaussianModel`."""
        n, m = model.F.shape[0], model.H.shape[0]
        return cls(n, m, F=model.F, H=model.H, Q=model.Q, R=model.R, x=x, P=P)

    def predict(self, B=None, u=None) -> np.ndarray:
        """Predict one step; returns the predicted state."""
        self.x, self.P = predict(self.x, self.P, self.F, self.Q, B, u)
        return self.x

    def update(self, z, R=None) -> np.ndarray:
        """Update with measurement z (None or NaN: skipped, the frame had none)."""
        if z is None or not np.all(np.isfinite(np.asarray(z, dtype=float))):
            return self.x
        r = self.update_result = update(self.x, self.P, z, self.R if R is None else R, self.H)
        self.x, self.P, self.y, self.S, self.K, self.log_likelihood = r
        return self.x

    def batch_filter(self, zs) -> FilterResult:
        """Run predict/update over measurements zs (T, dim_z); NaN rows skipped."""
        Z = np.asarray(zs, dtype=float)
        if Z.ndim != 2 or Z.shape[1] != self.dim_z:
            raise ValueError(f"zs: expected shape (T, {self.dim_z}), got {Z.shape}")
        T, n = len(Z), self.dim_x
        xs, Ps = np.empty((T, n)), np.empty((T, n, n))
        xp, Pp = np.empty((T, n)), np.empty((T, n, n))
        meas = np.all(np.isfinite(Z), axis=1)
        ll = 0.0
        for k in range(T):
            self.predict()
            xp[k], Pp[k] = self.x, self.P
            if meas[k]:
                self.update(Z[k])
                ll += self.log_likelihood
            xs[k], Ps[k] = self.x, self.P
        return FilterResult(xs, Ps, xp, Pp, ll, meas)


def rts_smoother(xs, Ps, F, Q) -> KalmanPrediction:
    """Rauch-Tung-Striebel smoother of filtered states (T, n), covariances (T, n, n).

    Returns
    -------
    KalmanPrediction
        Named tuple (x, P) of smoothed states and covariances.
    """
    xs = np.asarray(xs, dtype=float)
    Ps = np.asarray(Ps, dtype=float)
    if xs.ndim != 2 or Ps.shape != (len(xs), xs.shape[1], xs.shape[1]):
        raise ValueError(f"xs, Ps: expected (T, n) and (T, n, n), got {xs.shape} and {Ps.shape}")
    n = xs.shape[1]
    F = _mat(F, "F", (n, n))
    Q = _mat(Q, "Q", (n, n))
    x, P = xs.copy(), Ps.copy()
    for k in range(len(xs) - 2, -1, -1):
        Pp = F @ P[k] @ F.T + Q
        C = np.linalg.solve(Pp.T, (P[k] @ F.T).T).T
        x[k] = x[k] + C @ (x[k + 1] - F @ x[k])
        P[k] = P[k] + C @ (P[k + 1] - Pp) @ C.T
    return KalmanPrediction(x, P)


@dataclass
class LinearGaussianModel:
    """F, Q, H, R of a linear-Gaussian state-space model, with names.

    Attributes
    ----------
    F : (n, n) ndarray
    Q : (n, n) ndarray
    H : (m, n) ndarray
    R : (m, m) ndarray
    dt : float
        Time step, s.
    state_names : list of str
    measurement_names : list of str
    """

    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray
    dt: float
    state_names: list
    measurement_names: list


def _cv_blocks(dim, dt, q):
    F = np.eye(2 * dim)
    F[:dim, dim:] = dt * np.eye(dim)
    q = np.broadcast_to(np.asarray(q, dtype=float), (dim,))
    Q = np.zeros((2 * dim, 2 * dim))
    i = np.arange(dim)
    Q[i, i] = q * dt ** 3 / 3
    Q[i, i + dim] = Q[i + dim, i] = q * dt ** 2 / 2
    Q[i + dim, i + dim] = q * dt
    return F, Q


def constant_velocity_model(dim: int, dt: float, q, r, names=None) -> LinearGaussianModel:
    """Constant velocity in ``dim`` coordinates, positions measured.

    State: ``[p_1 .. p_dim, v_1 .. v_dim]``.

    Parameters
    ----------
    dim : int
        Number of coordinates.
    dt : float
        Time step (s), > 0.
    q : float or (dim,) array-like
        Spectral density of the white-noise acceleration per coordinate
        (unit^2 / s^3), >= 0.
    r : float or (dim,) array-like
        Measurement noise standard deviation per coordinate (unit), > 0.
    names : list of str, optional
        Coordinate names.
    """
    if not (isinstance(dim, (int, np.integer)) and dim >= 1):
        raise ValueError(f"dim: must be an integer >= 1, got {dim!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be > 0 s, got {dt!r}")
    qa = np.broadcast_to(np.asarray(q, float), (dim,))
    ra = np.broadcast_to(np.asarray(r, float), (dim,))
    if np.any(~np.isfinite(qa)) or np.any(qa < 0):
        raise ValueError(f"q: must be >= 0, got {q!r}")
    if np.any(~np.isfinite(ra)) or np.any(ra <= 0):
        raise ValueError(f"r: measurement noise std must be > 0, got {r!r}")
    names = list(names) if names is not None else [f"p{i}" for i in range(dim)]
    if len(names) != dim:
        raise ValueError(f"names: expected {dim} names, got {len(names)}")
    F, Q = _cv_blocks(dim, float(dt), qa)
    H = np.hstack([np.eye(dim), np.zeros((dim, dim))])
    return LinearGaussianModel(F=F, Q=Q, H=H, R=np.diag(ra ** 2), dt=float(dt),
                               state_names=names + [f"d{n}" for n in names],
                               measurement_names=list(names))


_POSE_NAMES = ["x", "y", "z", "rx", "ry", "rz"]


def pose_constant_velocity_model(dt: float, q_pos: float, q_rot: float, r_pos, r_rot,
                                 measured=("x", "y", "z", "rx", "ry", "rz")) -> LinearGaussianModel:
    """Constant-velocity model of a pose (position + rotation vector), 12 states.

    Parameters
    ----------
    dt : float
        Frame interval, s.
    q_pos : float
        White-noise acceleration density of the position, um^2/s^3.
    q_rot : float
        White-noise angular acceleration density, rad^2/s^3.
    r_pos : float or (3,) array-like
        Measurement std of x, y, z (um); z usually comes from focus and is
        noisier.
    r_rot : float or (3,) array-like
        Measurement std of the rotation vector (rad).
    measured : sequence of str
        Which of x, y, z, rx, ry, rz are measured (H has one row each).

    Returns
    -------
    LinearGaussianModel
    """
    base = constant_velocity_model(6, dt, np.r_[np.full(3, q_pos), np.full(3, q_rot)],
                                   np.r_[np.broadcast_to(r_pos, (3,)), np.broadcast_to(r_rot, (3,))],
                                   names=_POSE_NAMES)
    meas = list(measured)
    bad = [m for m in meas if m not in _POSE_NAMES]
    if bad or not meas or len(set(meas)) != len(meas):
        raise ValueError(f"measured: expected distinct names from {_POSE_NAMES}, got {measured!r}")
    idx = [_POSE_NAMES.index(m) for m in meas]
    return LinearGaussianModel(F=base.F, Q=base.Q, H=base.H[idx], R=base.R[np.ix_(idx, idx)],
                               dt=base.dt, state_names=base.state_names, measurement_names=meas)


def pose_to_measurement(R, t, R_ref, symmetries=None, R_pred=None) -> np.ndarray:
    """Measurement vector (6,) = (t_x, t_y, t_z, r) with ``R = exp([r]) R_ref``.

    Parameters
    ----------
    R : (3, 3) ndarray
        Measured rotation.
    t : (3,) ndarray
        Measured translation, um.
    R_ref : (3, 3) ndarray
        Reference rotation of the chart.
    symmetries : (S, 4, 4) ndarray, optional
        Model symmetries; R is replaced by the equivalent R S nearest to
        ``R_pred`` (or to ``R_ref``), so r does not jump between equivalents.
    R_pred : (3, 3) ndarray, optional
        Predicted rotation.
    """
    R = np.asarray(R, float)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected (3, 3), got {R.shape}")
    t = _vec(t, "t", 3)
    R_ref = np.asarray(R_ref, float)
    if symmetries is not None:
        S = np.asarray(symmetries, float)
        S = S[:, :3, :3] if S.shape[1:] == (4, 4) else S
        target = R_ref if R_pred is None else np.asarray(R_pred, float)
        cand = R @ S
        R = cand[int(np.argmax(np.einsum("ij,sij->s", target, cand)))]
    return np.r_[t, matrix_to_axis_angle(R @ R_ref.T)]


class PoseChart(NamedTuple):
    """Pose state x (n,) and the reference rotation R_ref (3, 3) of its chart."""
    x: np.ndarray
    R_ref: np.ndarray


def recentre(x, R_ref) -> PoseChart:
    """Move the rotation chart to the current estimate: R_ref <- exp([r]) R_ref, r <- 0.

    The rates (x[9:12]) are world-frame angular rates and are kept. The
    covariance is left as it is: the chart change has Jacobian I + O(|r|),
    so recentring every frame (|r| ~ one frame's correction) is exact to
    first order.
    """
    x = _vec(x, "x")
    if x.size < 6:
        raise ValueError(f"x: expected at least 6 entries (t, r), got {x.size}")
    R_new = axis_angle_to_matrix(x[3:6]) @ np.asarray(R_ref, float)
    U, _, Vt = np.linalg.svd(R_new)
    x = x.copy()
    x[3:6] = 0.0
    return PoseChart(x, U @ Vt)


class Pose(NamedTuple):
    """Rotation (3, 3) and translation (3,) um."""
    R: np.ndarray
    t: np.ndarray


def state_to_pose(x, R_ref) -> Pose:
    """Pose (R, t) of a pose state (first 6 entries: t, r) about ``R_ref``."""
    x = np.asarray(x, float).ravel()
    if x.size < 6:
        raise ValueError(f"x: expected at least 6 entries (t, r), got {x.size}")
    return Pose(axis_angle_to_matrix(x[3:6]) @ np.asarray(R_ref, float), x[:3].copy())
