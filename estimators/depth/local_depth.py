"""Local depth of CAD feature points from window sharpness (paper section II-D).

Windows (15 x 15 px by default, about 1.1 um at the paper's 0.074 um/px)
sit on the projections of the CAD model's feature points under the current
pose (:func:`scenes.camera.project`, eq. 1). Their sharpness (GLVN, the
normalised variance, by default: a normalised measure gives every feature's
curve the same reference) follows one Gaussian of the feature's depth,

    phi_i(z_i) = a_i exp(-(z_i - b_i)^2 / c_i^2)   (+ d_i, optional)

calibrated per feature from a calibration run (II-D.1). The depth is
recovered by eq. (7),

    z_i = argmin_z | phi_m,i - a_i exp(-(z - b_i)^2 / c_i^2) |,

which has two solutions, b_i +- c_i sqrt(ln(a_i / (phi_m,i - d_i))), one
either side of b_i. The paper runs a quasi-Newton optimiser (BFGS) from the
previous estimate, which lands on the solution on the previous estimate's
side. Here the branch is explicit: :func:`solve_local_depth` takes the side
(default: that of the reference depth, normally the previous estimate) and
evaluates the closed form for all features at once; ``method="bfgs"`` keeps
the scipy reference path (``scipy.optimize.minimize(method="BFGS")`` per
feature, started at the reference).

When the focal plane no longer meets a feature its window sharpness stops
changing: it sits in the Gaussian's tail, where the depth is unobservable
(and where BFGS, started there, does not move: the paper's "the method
assumes the object is static"). We make that explicit: a feature whose
sharpness is below ``hold_fraction`` of its amplitude above the baseline is
flagged ``HELD`` and keeps its reference (previous) depth.

Depth convention: a feature's depth is its world z minus the focal plane's
world z, in um (positive: beyond the focal plane, deeper into the sample).
The calibration takes these depths from the caller; :func:`feature_depths`
computes them from poses and focal-plane positions (e.g.
``Microscope.focal_plane_z(stage_z)``, which applies the oil-to-water focal
shift).

The larger-window extension of II-D.2 (several features in one window, the
model a sum of their Gaussians, one common depth shift) is
:func:`solve_window_shift`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize

from scenes.camera import Microscope, project
from scenes.errors import ConfigError
from scenes.model import ObjectModel
from estimators.focus import get as _focus_get
from estimators.focus.registry import window_stack as _window_stack

from .gaussians import fit_gaussian_sum

__all__ = ["feature_depths", "windows_inside", "local_sharpness", "local_sharpness_series",
           "LocalDepthCalibration", "calibrate_local", "calibrate_local_from_frames",
           "LocalDepthEstimate", "solve_local_depth", "LocalDepthTracker",
           "WindowShiftResult", "solve_window_shift", "RigidSide",
           "OK", "HELD", "PEAK", "INVALID", "UNCALIBRATED", "STATUS_NAMES"]

#: status codes of a feature's estimate
OK, HELD, PEAK, INVALID, UNCALIBRATED = 0, 1, 2, 3, 4
STATUS_NAMES = {
    OK: "ok",
    HELD: "held: sharpness in the Gaussian's tail (focal plane no longer meets the feature); "
          "depth unobservable, previous value kept",
    PEAK: "at the peak: sharpness at or above the calibrated maximum, depth set to b",
    INVALID: "invalid: window off the image or non-finite sharpness; previous value kept",
    UNCALIBRATED: "uncalibrated feature (its calibration fit failed); previous value kept",
}


# ---------------------------------------------------------------- geometry

def feature_depths(points_model, R, t, focal_z) -> np.ndarray:
    """Depth of feature points relative to the focal plane, z_world - z_focal.

    Parameters
    ----------
    points_model : (F, 3) array_like
        Feature points in the model frame (um).
    R : (3, 3) or (T, 3, 3) array_like
        Model-to-world rotation(s).
    t : (3,) or (T, 3) array_like
        Translation(s), um.
    focal_z : float or (T,) array_like
        World z of the focal plane (um), e.g. ``Microscope.focal_plane_z``.

    Returns
    -------
    depth : (F,) or (T, F) ndarray
        um; positive beyond the focal plane.
    """
    P = np.asarray(points_model, dtype=float).reshape(-1, 3)
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    fz = np.asarray(focal_z, dtype=float)
    zw = np.einsum("...j,fj->...f", R[..., 2, :], P) + t[..., 2, None]
    return zw - fz[..., None]


def windows_inside(centers_uv, image_shape, size: int = 15) -> np.ndarray:
    """Which windows lie wholly inside the image (the rule of ``window_stack``).

    Parameters
    ----------
    centers_uv : (K, 2) array_like
        Window centres (u, v) = (col, row) in px; rounded to the nearest pixel.
    image_shape : (H, W)
    size : int
        Window side (px).

    Returns
    -------
    inside : (K,) bool ndarray
        False for a window crossing the border, or a non-finite centre.
    """
    c = np.asarray(centers_uv, dtype=float).reshape(-1, 2)
    H, W = int(image_shape[0]), int(image_shape[1])
    ok = np.all(np.isfinite(c), axis=1)
    cc = np.where(ok[:, None], c, 0.0)
    col0 = np.rint(cc[:, 0]) - size // 2
    row0 = np.rint(cc[:, 1]) - size // 2
    return ok & (col0 >= 0) & (row0 >= 0) & (col0 + size <= W) & (row0 + size <= H)


def _check_size(size):
    if not (isinstance(size, (int, np.integer)) and size >= 3):
        raise ConfigError("window_size", size, "must be an integer >= 3 px")
    return int(size)


def local_sharpness(image, centers_uv, size: int = 15, code: str = "GLVN",
                    **params) -> np.ndarray:
    """Sharpness of square windows around K image points, NaN where off the image.

    The windows inside the image are cut with ``estimators.focus`` 's
    ``window_stack`` and measured in one batched call of the registered
    operator ``code`` (what ``measure_windows`` does, without converting and
    checking the whole frame); a window that falls off the image, or has a
    non-finite centre, gets NaN instead of an exception.

    Parameters
    ----------
    image : (H, W) ndarray
    centers_uv : (K, 2) array_like
        Window centres (u, v) in px.
    size : int
        Window side in px (default 15, the paper's).
    code : str
        Focus-measure code, GLVN by default (paper II-D.1).
    **params
        Operator parameters.

    Returns
    -------
    phi : (K,) ndarray
        NaN for off-image windows (and for windows containing NaN pixels).
    """
    size = _check_size(size)
    fm = _focus_get(code)
    img = np.asarray(image)
    if img.ndim != 2:
        raise ConfigError("image", img.shape, "expected a 2-D array (rows, cols)")
    c = np.asarray(centers_uv, dtype=float).reshape(-1, 2)
    out = np.full(len(c), np.nan)
    inside = windows_inside(c, img.shape, size)
    if inside.any():
        stack = _window_stack(img, c[inside], size).astype(np.float64)
        p = {**fm.defaults, **params}
        if fm.batched is not None:
            vals = np.asarray(fm.batched(stack, **p), dtype=float)
        else:
            vals = np.array([fm.func(w, **p) for w in stack], dtype=float)
        out[inside] = vals
    return out


def local_sharpness_series(frames, centers_uv, size: int = 15, code: str = "GLVN",
                           **params) -> np.ndarray:
    """Window sharpness of every frame: (T, K), NaN where a window is off the image.

    ``centers_uv`` is (K, 2) for fixed windows or (T, K, 2) per frame.
    """
    frames = list(frames) if not isinstance(frames, np.ndarray) else frames
    c = np.asarray(centers_uv, dtype=float)
    T = len(frames)
    if c.ndim == 2:
        c = np.broadcast_to(c, (T,) + c.shape)
    if c.ndim != 3 or c.shape[0] != T or c.shape[2] != 2:
        raise ConfigError("centers_uv", c.shape, f"must be (K, 2) or (T={T}, K, 2)")
    return np.stack([local_sharpness(f, cc, size, code, **params) for f, cc in zip(frames, c)])


# ---------------------------------------------------------------- calibration

@dataclass
class LocalDepthCalibration:
    """Per-feature single-Gaussian sharpness models (paper II-D.1, Fig. 3).

    Attributes
    ----------
    feature_names : list of str
        F features, in the order of all arrays.
    a, b, c, offset : (F,) ndarray
        phi_i(z) = offset_i + a_i exp(-(z - b_i)^2 / c_i^2); z the feature's
        depth relative to the focal plane (um). NaN for a failed feature.
    rmse, r2 : (F,) ndarray
        Fit quality (phi units, and coefficient of determination).
    n_points : (F,) int ndarray
        Calibration samples used per feature (finite sharpness only).
    success : (F,) bool ndarray
        Whether the feature's fit succeeded (and had enough samples).
    depth_range : (F, 2) ndarray
        Lowest and highest calibrated depth per feature (um).
    focus_code : str
    focus_params : dict
    window_size : int
    has_offset : bool
    messages : list of str
        The fit message of each feature (why it failed, if it did).
    """

    feature_names: list
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    offset: np.ndarray
    rmse: np.ndarray
    r2: np.ndarray
    n_points: np.ndarray
    success: np.ndarray
    depth_range: np.ndarray
    focus_code: str = "GLVN"
    focus_params: dict = field(default_factory=dict)
    window_size: int = 15
    has_offset: bool = False
    messages: list = field(default_factory=list)

    def __post_init__(self):
        F = len(self.feature_names)
        for name in ("a", "b", "c", "offset", "rmse", "r2"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (F,):
                raise ConfigError(f"calibration.{name}", v.shape, f"must have {F} entries")
            setattr(self, name, v)
        self.n_points = np.asarray(self.n_points, dtype=int).reshape(F)
        self.success = np.asarray(self.success, dtype=bool).reshape(F)
        self.depth_range = np.asarray(self.depth_range, dtype=float).reshape(F, 2)
        if not self.messages:
            self.messages = [""] * F

    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    @property
    def calibrated(self) -> np.ndarray:
        """(F,) bool: usable features (fit succeeded, finite, a > 0, c > 0)."""
        return (self.success & np.isfinite(self.a) & np.isfinite(self.b) & np.isfinite(self.c)
                & (self.a > 0) & (self.c > 0))

    def model(self, z) -> np.ndarray:
        """Expected sharpness of every feature at depths ``z`` (..., F) -> (..., F)."""
        z = np.asarray(z, dtype=float)
        u = (z - self.b) / self.c
        return self.offset + self.a * np.exp(-u * u)

    def index(self, names) -> np.ndarray:
        """Indices of the named features (ConfigError names an unknown one)."""
        lookup = {n: i for i, n in enumerate(self.feature_names)}
        out = []
        for n in names:
            if n not in lookup:
                raise ConfigError("features", n, "not in this calibration")
            out.append(lookup[n])
        return np.array(out, dtype=int)

    def subset(self, names) -> "LocalDepthCalibration":
        """The calibration of the named features only, in that order."""
        i = self.index(names)
        return LocalDepthCalibration(
            feature_names=[self.feature_names[k] for k in i], a=self.a[i], b=self.b[i],
            c=self.c[i], offset=self.offset[i], rmse=self.rmse[i], r2=self.r2[i],
            n_points=self.n_points[i], success=self.success[i],
            depth_range=self.depth_range[i], focus_code=self.focus_code,
            focus_params=dict(self.focus_params), window_size=self.window_size,
            has_offset=self.has_offset, messages=[self.messages[k] for k in i])

    def to_dict(self) -> dict:
        def lst(v):
            return [None if not np.isfinite(x) else float(x) for x in np.asarray(v, float).ravel()]
        return {
            "kind": "local_depth_calibration", "version": 1,
            "feature_names": list(self.feature_names), "a": lst(self.a), "b": lst(self.b),
            "c": lst(self.c), "offset": lst(self.offset), "rmse": lst(self.rmse),
            "r2": lst(self.r2), "n_points": self.n_points.tolist(),
            "success": self.success.tolist(),
            "depth_range": [lst(r) for r in self.depth_range],
            "focus_code": self.focus_code, "focus_params": dict(self.focus_params),
            "window_size": int(self.window_size), "has_offset": bool(self.has_offset),
            "messages": list(self.messages),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "LocalDepthCalibration":
        if d.get("kind") != "local_depth_calibration":
            raise ConfigError("calibration.kind", d.get("kind"), "not a local depth calibration")

        def arr(v):
            return np.array([np.nan if x is None else x for x in v], dtype=float)
        return cls(feature_names=list(d["feature_names"]), a=arr(d["a"]), b=arr(d["b"]),
                   c=arr(d["c"]), offset=arr(d["offset"]), rmse=arr(d["rmse"]),
                   r2=arr(d["r2"]), n_points=np.array(d["n_points"], dtype=int),
                   success=np.array(d["success"], dtype=bool),
                   depth_range=np.array([arr(r) for r in d["depth_range"]]).reshape(-1, 2),
                   focus_code=d.get("focus_code", "GLVN"),
                   focus_params=dict(d.get("focus_params", {})),
                   window_size=int(d.get("window_size", 15)),
                   has_offset=bool(d.get("has_offset", False)),
                   messages=list(d.get("messages", [])))

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path) -> "LocalDepthCalibration":
        p = Path(path)
        if not p.is_file():
            raise ConfigError("calibration.path", str(p), "file not found")
        return cls.from_dict(json.loads(p.read_text()))


def calibrate_local(phi, depth, feature_names=None, *, focus_code: str = "GLVN",
                    focus_params: dict | None = None, window_size: int = 15,
                    offset: bool = False, min_points: int = 6) -> LocalDepthCalibration:
    """Fit one Gaussian per feature to its window sharpness vs its depth (II-D.1).

    Parameters
    ----------
    phi : (T, F) array_like
        Window sharpness of F features in T calibration frames; NaN for a
        window that was off the image (left out of that feature's fit).
    depth : (T, F) or (T,) array_like
        Depth of each feature relative to the focal plane in each frame (um;
        see :func:`feature_depths`). A (T,) array is one depth for all
        features (a flat object scanned along z).
    feature_names : list of str, optional
        Names of the F features (default ``f00, f01, ...``).
    focus_code, focus_params, window_size :
        How ``phi`` was measured (recorded for the tracker).
    offset : bool
        Also fit a constant baseline per feature.
    min_points : int
        Finite samples a feature needs; fewer marks it uncalibrated.

    Returns
    -------
    LocalDepthCalibration
        A feature whose fit fails is kept with ``success = False`` and NaN
        parameters, its message saying why; no exception for one bad feature.
    """
    phi = np.asarray(phi, dtype=float)
    if phi.ndim != 2:
        raise ConfigError("calibration.phi", phi.shape, "must be (T frames, F features)")
    T, F = phi.shape
    depth = np.asarray(depth, dtype=float)
    if depth.shape == (T,):
        depth = np.broadcast_to(depth[:, None], (T, F))
    if depth.shape != (T, F):
        raise ConfigError("calibration.depth", depth.shape, f"must be (T, F) = {(T, F)} or (T,)")
    if feature_names is None:
        feature_names = [f"f{i:02d}" for i in range(F)]
    feature_names = list(feature_names)
    if len(feature_names) != F:
        raise ConfigError("feature_names", len(feature_names), f"must name the {F} features")
    window_size = _check_size(window_size)
    min_points = max(int(min_points), 3 + int(offset) + 1)
    out = {k: np.full(F, np.nan) for k in ("a", "b", "c", "offset", "rmse", "r2")}
    n_pts = np.zeros(F, dtype=int)
    succ = np.zeros(F, dtype=bool)
    rng = np.full((F, 2), np.nan)
    msgs = []
    for i in range(F):
        ok = np.isfinite(phi[:, i]) & np.isfinite(depth[:, i])
        n_pts[i] = int(ok.sum())
        if n_pts[i] < min_points:
            msgs.append(f"{n_pts[i]} finite samples, need {min_points}")
            continue
        zi, pi = depth[ok, i], phi[ok, i]
        rng[i] = (zi.min(), zi.max())
        try:
            f = fit_gaussian_sum(zi, pi, n=1, offset=offset)
        except ConfigError as exc:
            msgs.append(str(exc))
            continue
        out["a"][i], out["b"][i], out["c"][i] = f.a[0], f.b[0], f.c[0]
        out["offset"][i], out["rmse"][i], out["r2"][i] = f.offset, f.rmse, f.r2
        succ[i] = f.success and f.a[0] > 0
        msgs.append(f.message if succ[i] else f"fit failed: {f.message}")
    return LocalDepthCalibration(feature_names=feature_names, n_points=n_pts, success=succ,
                                 depth_range=rng, focus_code=str(focus_code).upper(),
                                 focus_params=dict(focus_params or {}),
                                 window_size=window_size, has_offset=bool(offset),
                                 messages=msgs, **out)


def _feature_points(model, names):
    if isinstance(model, ObjectModel):
        return model.feature_points[model.feature_index(names)]
    P = np.asarray(model, dtype=float)
    if P.ndim != 2 or P.shape != (len(names), 3):
        raise ConfigError("model", P.shape, f"must be an ObjectModel or ({len(names)}, 3) points")
    return P


def calibrate_local_from_frames(frames, model, R, t, focal_z, microscope: Microscope,
                                feature_names=None, *, window_size: int = 15,
                                focus_code: str = "GLVN", focus_params: dict | None = None,
                                offset: bool = False,
                                min_points: int = 6) -> LocalDepthCalibration:
    """Calibrate from frames and the known poses of a calibration run.

    Parameters
    ----------
    frames : (T, H, W) array_like
    model : ObjectModel or (F, 3) array_like
        The CAD model (its features ``feature_names``, default all), or the
        F feature points themselves (then ``feature_names`` names them).
    R : (3, 3) or (T, 3, 3); t : (3,) or (T, 3)
        Known object poses per frame (model to world, um).
    focal_z : float or (T,)
        World z of the focal plane per frame (``Microscope.focal_plane_z``
        of the stage log).
    microscope : Microscope
        For the projection of the windows' centres (eq. 1).

    Returns
    -------
    LocalDepthCalibration
    """
    if feature_names is None:
        if not isinstance(model, ObjectModel):
            raise ConfigError("feature_names", None, "needed when model is an array of points")
        feature_names = list(model.feature_names)
    P = _feature_points(model, list(feature_names))
    frames = np.asarray(frames)
    T = len(frames)
    R = np.broadcast_to(np.asarray(R, dtype=float), (T, 3, 3))
    t = np.broadcast_to(np.asarray(t, dtype=float), (T, 3))
    uv = np.stack([project(P, R[k], t[k], microscope) for k in range(T)])
    phi = local_sharpness_series(frames, uv, window_size, focus_code, **(focus_params or {}))
    depth = feature_depths(P, R, t, np.broadcast_to(np.asarray(focal_z, float), (T,)))
    return calibrate_local(phi, depth, feature_names, focus_code=focus_code,
                           focus_params=focus_params, window_size=window_size, offset=offset,
                           min_points=min_points)


# ---------------------------------------------------------------- eq. (7)

@dataclass
class LocalDepthEstimate:
    """Per-feature depths of one frame.

    Attributes
    ----------
    z : (F,) ndarray
        Depth relative to the focal plane (um); for HELD, INVALID and
        UNCALIBRATED features the reference (previous) value.
    status : (F,) int ndarray
        OK, HELD, PEAK, INVALID or UNCALIBRATED (see ``STATUS_NAMES``).
    branch : (F,) int ndarray
        +1 if the solution lies beyond b (z >= b), -1 before it.
    phi : (F,) ndarray
        Measured sharpness.
    extrapolated : (F,) bool ndarray
        Estimate outside the feature's calibrated depth range.
    uv : (F, 2) ndarray or None
        Window centres used (when computed from a frame and a pose).
    nit : (F,) int ndarray
        Optimiser iterations (0 for the closed form).
    """

    z: np.ndarray
    status: np.ndarray
    branch: np.ndarray
    phi: np.ndarray
    extrapolated: np.ndarray
    uv: np.ndarray | None = None
    nit: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(F,) bool: a fresh measurement (OK or PEAK)."""
        return (self.status == OK) | (self.status == PEAK)

    @property
    def held(self) -> np.ndarray:
        """(F,) bool: the depth is the held previous value (status HELD)."""
        return self.status == HELD

    def reasons(self) -> list[str]:
        """A sentence per feature."""
        return [STATUS_NAMES[int(s)] for s in self.status]


def _bfgs_one(phi, a, b, c, d, z0, gtol):
    def fun(x):
        u = (x[0] - b) / c
        e = math.exp(-u * u)
        r = (phi - d - a * e) / a
        return r * r, np.array([2.0 * r * 2.0 * u * e / c])
    res = optimize.minimize(fun, np.array([z0]), jac=True, method="BFGS",
                            options={"gtol": gtol, "maxiter": 200})
    return float(res.x[0]), int(res.nit)


def solve_local_depth(phi, calibration: LocalDepthCalibration, z_ref, *, branch=None,
                      method: str = "closed", hold_fraction: float = 0.05,
                      gtol: float = 1e-10) -> LocalDepthEstimate:
    """Eq. (7) for all features: depth from window sharpness and its Gaussian.

    Parameters
    ----------
    phi : (F,) array_like
        Measured window sharpness (NaN: invalid window).
    calibration : LocalDepthCalibration
    z_ref : float or (F,) array_like
        Reference depths (um), normally the previous estimates: the held
        value, the start of BFGS, and (unless ``branch`` is given) the side
        of b the solution is taken on.
    branch : (F,) array_like of +1 / -1, optional
        Side of b for each feature; default ``sign(z_ref - b)`` (+1 at b).
    method : {"closed", "bfgs"}
        ``"closed"``: z = b + branch * c sqrt(ln(a / (phi - d))), vectorised.
        ``"bfgs"``: scipy.optimize.minimize(method="BFGS") per feature on
        ((phi - model(z)) / a)^2 from z_ref (the paper's quasi-Newton; the
        reference for the closed form; ``branch`` is then implied by z_ref).
    hold_fraction : float
        Sharpness at or below ``d + hold_fraction * a`` is the tail: status
        HELD, z = z_ref.
    gtol : float
        BFGS gradient tolerance.

    Returns
    -------
    LocalDepthEstimate
    """
    cal = calibration
    F = cal.n_features
    phi = np.asarray(phi, dtype=float).reshape(-1)
    if phi.shape != (F,):
        raise ConfigError("phi", phi.shape, f"must have one value per feature ({F})")
    z_ref = np.broadcast_to(np.asarray(z_ref, dtype=float), (F,)).astype(float)
    if not (0 < hold_fraction < 1):
        raise ConfigError("hold_fraction", hold_fraction, "must be in (0, 1)")
    method = str(method).lower()
    if method not in ("closed", "bfgs"):
        raise ConfigError("method", method, "must be 'closed' or 'bfgs'")
    a, b, c, d = cal.a, cal.b, cal.c, cal.offset
    if branch is None:
        br = np.where(z_ref >= b, 1, -1)
    else:
        br = np.broadcast_to(np.asarray(branch), (F,)).astype(int)
        if not np.all(np.isin(br, (-1, 1))):
            raise ConfigError("branch", br.tolist(), "entries must be +1 or -1")
    status = np.full(F, OK, dtype=np.int8)
    calibrated = cal.calibrated
    finite = np.isfinite(phi)
    status[~finite] = INVALID
    status[~calibrated] = UNCALIBRATED
    live = finite & calibrated
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (phi - d) / a                         # in (0, 1] on the curve
    tail = live & (q <= hold_fraction)
    peak = live & (q >= 1.0)
    status[tail] = HELD
    status[peak] = PEAK
    solve = live & ~tail & ~peak
    z = z_ref.copy()
    nit = np.zeros(F, dtype=int)
    z[peak] = b[peak]
    if method == "closed":
        z[solve] = b[solve] + br[solve] * c[solve] * np.sqrt(-np.log(q[solve]))
    else:
        for i in np.flatnonzero(solve):
            z[i], nit[i] = _bfgs_one(phi[i], a[i], b[i], c[i], d[i], z_ref[i], gtol)
        br = np.where(solve, np.where(z >= b, 1, -1), br)
    lo, hi = cal.depth_range[:, 0], cal.depth_range[:, 1]
    with np.errstate(invalid="ignore"):
        extra = (status == OK) & ((z < lo) | (z > hi))
    return LocalDepthEstimate(z=z, status=status, branch=br.astype(np.int8), phi=phi,
                              extrapolated=extra, nit=nit)


class LocalDepthTracker:
    """Per-feature local depth over a frame sequence (paper II-D.2, Fig. 7).

    Each frame: project the calibrated features with the current pose
    (eq. 1), measure their windows' sharpness (``calibration.focus_code``,
    GLVN by default), solve eq. (7) for all features at once.

    Branch rule (which of the two solutions of eq. 7):

    - ``"previous"``: the side of b the previous estimate is on (what BFGS
      started at the previous estimate finds; a feature only changes side
      through the peak, where z = b counts as the far side).
    - ``"zone"`` (default): hysteresis through the peak, the rules of
      :class:`~estimators.depth.global_depth.GlobalDepthTracker` per
      feature: a feature whose sharpness rises into its peak zone
      (``phi >= d + a - zone_enter * rmse``) and later falls out of it
      (``phi < d + a - zone_exit * rmse``) has passed through focus and
      changes side; an entry counts only once the sharpness has been below
      ``d + a - zone_rearm * rmse`` since the last passage (no switching on
      noise flickers at the zone's edge). Inside the zone the reported depth
      follows the entry velocity through b. A turn-around inside the zone
      is taken for a passage; a feature already inside its zone at the first
      frame after ``reset`` keeps the side of its z0.

    Held features (the tail, see :func:`solve_local_depth`) keep their value;
    invalid ones (off-image window, NaN) too, and both lose their zone state.

    Parameters
    ----------
    calibration : LocalDepthCalibration
    model : ObjectModel or (F, 3) array_like, optional
        Where the features are (needed by :meth:`update`, not by
        :meth:`update_phi`).
    microscope : Microscope, optional
        For the projection (default ``Microscope()``).
    z0 : float or (F,) array_like
        Initial depths.
    branch_rule : {"zone", "previous"}
    hold_fraction : float
    zone_enter, zone_exit, zone_rearm : float
        In units of each feature's calibration rmse (floored at 0.1 % of a).
    velocity_smoothing : float
        beta in (0, 1] of the per-feature velocity average
        ``v <- (1 - beta) v + beta Delta z``.
    method : {"closed", "bfgs"}
    """

    def __init__(self, calibration: LocalDepthCalibration, model=None,
                 microscope: Microscope | None = None, z0=0.0, *, branch_rule: str = "zone",
                 hold_fraction: float = 0.05, zone_enter: float = 2.0, zone_exit: float = 5.0,
                 zone_rearm: float = 8.0, velocity_smoothing: float = 0.3,
                 method: str = "closed"):
        if not isinstance(calibration, LocalDepthCalibration):
            raise ConfigError("calibration", type(calibration).__name__,
                              "must be a LocalDepthCalibration")
        if branch_rule not in ("zone", "previous"):
            raise ConfigError("branch_rule", branch_rule, "must be 'zone' or 'previous'")
        if not (0 <= zone_enter < zone_exit):
            raise ConfigError("zone_exit", zone_exit, f"must exceed zone_enter = {zone_enter} >= 0")
        if not (zone_rearm >= zone_exit):
            raise ConfigError("zone_rearm", zone_rearm, f"must be >= zone_exit = {zone_exit}")
        if not (0 < velocity_smoothing <= 1):
            raise ConfigError("velocity_smoothing", velocity_smoothing, "must be in (0, 1]")
        self.beta = float(velocity_smoothing)
        self.calibration = cal = calibration
        self.points = None if model is None else _feature_points(model, cal.feature_names)
        self.microscope = microscope or Microscope()
        self.branch_rule = branch_rule
        self.hold_fraction = float(hold_fraction)
        self.method = method
        noise = np.where(np.isfinite(cal.rmse), cal.rmse, 0.0)
        noise = np.maximum(noise, 1e-3 * np.abs(np.nan_to_num(cal.a)))
        top = cal.offset + cal.a
        self.zone_hi = top - zone_enter * noise
        self.zone_lo = top - zone_exit * noise
        self.zone_rearm = np.maximum(top - zone_rearm * noise,
                                     cal.offset + 0.5 * (self.hold_fraction * cal.a
                                                         + (self.zone_lo - cal.offset)))
        self.reset(z0)

    def reset(self, z0=0.0) -> None:
        """Start again at depths ``z0`` (float or (F,))."""
        z0 = np.broadcast_to(np.asarray(z0, dtype=float), (self.calibration.n_features,))
        if not np.all(np.isfinite(z0)):
            raise ConfigError("z0", z0.tolist(), "initial depths must be finite")
        self.z = z0.copy()
        self.branch = np.where(self.z >= self.calibration.b, 1, -1)
        F = len(self.z)
        self.in_zone = np.zeros(F, dtype=bool)
        self.approach = np.zeros(F, dtype=bool)    # the zone was entered by an approach
        self.armed = np.ones(F, dtype=bool)        # a new entry would count as one
        self.v = np.zeros(F)
        self._z_entry = self.z.copy()
        self._v_entry = np.zeros(F)
        self._n_zone = np.zeros(F)
        self._first = True

    def update_phi(self, phi, uv=None) -> LocalDepthEstimate:
        """Advance one frame from measured window sharpness ``phi`` (F,)."""
        phi = np.asarray(phi, dtype=float).reshape(-1)
        if phi.shape != self.z.shape:
            raise ConfigError("phi", phi.shape, f"must have one value per feature "
                              f"({self.z.shape[0]})")
        b = self.calibration.b
        if self.branch_rule == "zone":
            fin = np.isfinite(phi)
            with np.errstate(invalid="ignore"):
                leave = self.in_zone & fin & (phi < self.zone_lo)
                enter = ~self.in_zone & fin & (phi >= self.zone_hi)
                rearm = ~self.in_zone & fin & (phi < self.zone_rearm)
            self.armed |= rearm
            # leaving after an approach = a passage through focus
            self.branch = np.where(leave & self.approach, -self.branch, self.branch)
            self.armed &= ~leave
            self.approach = np.where(leave, False, self.approach)
            # an entry is an approach if armed (a feature already in its zone at
            # the first frame keeps the side z0 gave it)
            new = enter & self.armed & (not self._first)
            self.approach |= new
            self._z_entry = np.where(new, self.z, self._z_entry)
            self._v_entry = np.where(new, np.abs(self.v), self._v_entry)
            self._n_zone = np.where(new, 0.0, self._n_zone)
            self.in_zone = (self.in_zone | enter) & ~leave & fin
            # inside the zone after an approach: report on the side the entry
            # velocity has carried the feature to (towards b is -branch)
            inz = self.in_zone & self.approach
            self._n_zone = np.where(inz, self._n_zone + 1.0, self._n_zone)
            z_pred = self._z_entry - self.branch * self._v_entry * self._n_zone
            report = np.where(inz, np.where(z_pred >= b, 1, -1), self.branch)
            est = solve_local_depth(phi, self.calibration, self.z, branch=report,
                                    method=self.method, hold_fraction=self.hold_fraction)
        else:
            inz = np.zeros(len(phi), dtype=bool)
            est = solve_local_depth(phi, self.calibration, self.z, method=self.method,
                                    hold_fraction=self.hold_fraction)
            self.branch = np.where(est.z >= b, 1, -1)
        lost = (est.status == HELD) | (est.status == INVALID)
        self.in_zone &= ~lost
        self.approach &= ~lost
        dz = est.z - self.z
        self.v = np.where(lost, 0.0, np.where(inz, self.v, (1 - self.beta) * self.v
                                              + self.beta * dz))
        self._first = False
        self.z = est.z.copy()
        est.uv = uv
        return est

    def update(self, image, R, t) -> LocalDepthEstimate:
        """Advance one frame: windows at the features projected with pose (R, t)."""
        if self.points is None:
            raise ConfigError("model", None, "the tracker needs the model's feature points "
                              "to place windows; pass model= or use update_phi")
        cal = self.calibration
        uv = project(self.points, R, t, self.microscope)
        phi = local_sharpness(image, uv, cal.window_size, cal.focus_code, **cal.focus_params)
        return self.update_phi(phi, uv)


# ---------------------------------------------------------------- wider windows

@dataclass
class WindowShiftResult:
    """One common depth shift from windows holding several features.

    Attributes
    ----------
    x : float
        The shift Delta (um): feature i sits at depth Delta + offsets_i.
    success : bool
    message : str
    nit : int
    cost : float
        0.5 * sum of squared residuals.
    residuals : (W,) ndarray
        Measured minus modelled window sharpness.
    """

    x: float
    success: bool
    message: str
    nit: int
    cost: float
    residuals: np.ndarray


def _window_model(delta, members, a, b, c, d, offsets):
    u = (delta + offsets - b) / c
    e = a * np.exp(-u * u)                       # (F,)
    m = members @ e + (members @ d) / np.maximum(members.sum(axis=1), 1e-300)
    dm = members @ (-2.0 * u / c * e)
    return m, dm


def solve_window_shift(phi, calibration: LocalDepthCalibration, members, offsets=0.0,
                       delta0: float = 0.0, *, method: str = "gauss-newton",
                       max_iter: int = 100, tol: float = 1e-10) -> WindowShiftResult:
    """Common depth shift from windows whose model is a sum of feature Gaussians.

    The paper's extension of eq. (7) to larger windows: window w, holding the
    features i with ``members[w, i]``, is modelled by the sum of their
    calibrated Gaussians (plus the mean of their baselines, if fitted),

        phi_w(Delta) = sum_i members[w, i] a_i exp(-(Delta + o_i - b_i)^2 / c_i^2),

    with o_i the features' known depth offsets (e.g. their z in the current
    pose relative to the object's origin) and Delta one unknown depth shift
    (the origin's depth relative to the focal plane), found by least squares
    over the windows: ``argmin_Delta sum_w (phi_w - phi_w(Delta))^2``.

    Parameters
    ----------
    phi : (W,) array_like
        Measured sharpness of W windows (finite).
    calibration : LocalDepthCalibration
        The F features' Gaussians (all must be calibrated where used).
    members : (W, F) array_like of bool or weights
    offsets : float or (F,) array_like
        Depth offsets o_i (um).
    delta0 : float
        Start (the previous shift): like eq. (7) the problem has a solution
        either side of each peak; the iteration stays on delta0's side.
    method : {"gauss-newton", "bfgs"}
        Damped Gauss-Newton (Levenberg) on the scalar in numpy, or
        ``scipy.optimize.minimize(method="BFGS")`` as the reference.
    max_iter, tol : int, float
        Iteration cap and step tolerance (um).

    Returns
    -------
    WindowShiftResult
    """
    cal = calibration
    F = cal.n_features
    phi = np.asarray(phi, dtype=float).reshape(-1)
    M = np.asarray(members, dtype=float)
    if M.ndim == 1:
        M = M[None]
    if M.shape != (len(phi), F):
        raise ConfigError("members", M.shape, f"must be (W={len(phi)}, F={F})")
    if not np.all(np.isfinite(phi)):
        raise ConfigError("phi", phi.tolist(), "window sharpness must be finite")
    used = M.any(axis=0)
    if not np.all(cal.calibrated[used]):
        bad = [cal.feature_names[i] for i in np.flatnonzero(used & ~cal.calibrated)]
        raise ConfigError("members", bad, "uses uncalibrated features")
    o = np.broadcast_to(np.asarray(offsets, dtype=float), (F,))
    a, b, c = np.nan_to_num(cal.a), np.nan_to_num(cal.b), np.nan_to_num(cal.c, nan=1.0)
    d = np.nan_to_num(cal.offset) if cal.has_offset else np.zeros(F)
    method = str(method).lower()
    if method == "bfgs":
        def fun(x):
            m, dm = _window_model(x[0], M, a, b, c, d, o)
            r = phi - m
            return 0.5 * float(r @ r), np.array([-float(r @ dm)])
        res = optimize.minimize(fun, np.array([float(delta0)]), jac=True, method="BFGS",
                                options={"gtol": 1e-12, "maxiter": max_iter})
        m, _ = _window_model(res.x[0], M, a, b, c, d, o)
        r = phi - m
        return WindowShiftResult(float(res.x[0]), bool(res.success), str(res.message),
                                 int(res.nit), 0.5 * float(r @ r), r)
    if method != "gauss-newton":
        raise ConfigError("method", method, "must be 'gauss-newton' or 'bfgs'")
    x = float(delta0)
    lam = 1e-3
    m, dm = _window_model(x, M, a, b, c, d, o)
    r = phi - m
    cost = 0.5 * float(r @ r)
    msg, ok, it = "maximum number of iterations reached", False, 0
    for it in range(1, max_iter + 1):
        g = -float(r @ dm)                      # d cost / d x
        h = float(dm @ dm)                      # Gauss-Newton curvature
        if h == 0 and g == 0:
            msg, ok = "zero gradient: the windows do not depend on the shift here", False
            break
        step = -g / (h * (1.0 + lam) + 1e-300)
        m2, dm2 = _window_model(x + step, M, a, b, c, d, o)
        r2 = phi - m2
        cost2 = 0.5 * float(r2 @ r2)
        if cost2 <= cost:
            x, m, dm, r, cost = x + step, m2, dm2, r2, cost2
            lam = max(lam / 10.0, 1e-12)
            if abs(step) < tol:
                msg, ok = "step below tolerance", True
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                msg, ok = "no further decrease", True
                break
    return WindowShiftResult(x, ok, msg, it, cost, r)


class RigidSide:
    """One side of focus for all the features of a rigid body (ours, beyond the paper).

    Eq. (7) has a solution either side of each feature's focus and a single
    window's sharpness cannot tell them apart; the features of one rigid
    object, though, lie on the same side (up to a tilt's spread). Each frame
    the common side S is the one whose median depth S * median|d| is nearest
    the constant-velocity prediction of the previous frames' median depth,
    and every fresh feature is put on it. Features clipped at their peak
    (depth exactly 0) carry no side; a stay with most of them at the peak,
    entered while approaching focus, counts as a passage through it (the side
    flips on leaving), entered otherwise as a turn-around.

    Parameters
    ----------
    d0 : float
        Initial common depth (um, relative to the features' focus), e.g. from
        the stage position at the start.
    hint_min_depth : float
        A measured side (``hint`` of :meth:`apply`) is taken only where the
        features' median ``|d|`` is at least this (um, >= 0).
    """

    def __init__(self, d0: float = 0.0, hint_min_depth: float = 0.0):
        self.D = float(d0)
        self.v = 0.0
        if not (np.isfinite(hint_min_depth) and hint_min_depth >= 0):
            raise ConfigError("hint_min_depth", hint_min_depth, "must be a finite depth >= 0 um")
        self.hint_min_depth = float(hint_min_depth)
        self.peak = None      # (side at entry, entered approaching focus, frames, depth at entry)
        self.hint_used = False  # whether the last apply() took its side from the hint

    def apply(self, d: np.ndarray, tracker: "LocalDepthTracker", hint: int | None = None):
        """Put the fresh depths ``d`` (F,) on the common side; returns (d, side).

        ``d`` holds each feature's depth relative to its focus (NaN where not
        fresh, 0 where clipped at the peak). The per-feature ``tracker``'s
        state (``z``, ``branch``) is moved to the chosen side so that its
        next frame starts there; ``side`` is +1, -1 or None (at the peak);
        ``hint_used`` says whether the side came from ``hint``.
        ``hint`` (+1 / -1), a measured side such as the window means'
        (:meth:`estimators.depth.WindowSideCue.side_hint`), overrides the
        rule where the features' median ``|d|`` is at least
        ``hint_min_depth`` (nearer the peak a measured side may be unreliable:
        the two solutions look alike there).
        """
        d = np.array(d, dtype=float, copy=True)
        self.hint_used = False
        b = tracker.calibration.b
        fin = np.isfinite(d)
        fresh = fin & (d != 0.0)
        at_peak = fin.any() and (fin & (d == 0.0)).sum() >= 0.5 * fin.sum()
        side = None
        if fresh.any() and not at_peak:
            mag = np.abs(d[fresh])
            m = float(np.median(mag))
            pred = self.D + self.v
            if hint is not None and m >= self.hint_min_depth:
                S = 1.0 if hint > 0 else -1.0
                self.hint_used = True
                D = S * m
                n_in = self.peak[2] + 1 if self.peak is not None else 1
                D_prev = self.peak[3] if self.peak is not None else self.D
                self.peak = None
                # the motion of |d| on the chosen side (a side flip is not a velocity)
                self.v = 0.5 * self.v + 0.5 * (D - S * abs(D_prev)) / n_in
            elif self.peak is not None:
                sgn, approach, n, D_in = self.peak
                S = -sgn if approach else sgn
                self.peak = None
                D = S * m
                self.v = (D - D_in) / (n + 1)
            else:
                S = 1.0 if abs(m - pred) <= abs(-m - pred) else -1.0
                D = S * m
                self.v = 0.5 * self.v + 0.5 * (D - self.D)
            d[fresh] = S * mag
            tracker.z[fresh] = b[fresh] + d[fresh]
            tracker.branch[fresh] = int(S)
            self.D = D
            side = int(S)
        elif at_peak:
            d[fresh] = 0.0
            if self.peak is None:
                sgn = 1.0 if self.D >= 0 else -1.0
                self.peak = (sgn, self.v * self.D < 0, 0, self.D)
            else:
                sgn, approach, n, D_in = self.peak
                self.peak = (sgn, approach, n + 1, D_in)
        return d, side
