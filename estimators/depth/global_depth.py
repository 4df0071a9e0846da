"""Global depth from the sharpness of the whole frame (paper section II-C).

Calibration (II-C.1): a calibration run scans the object up and down across
its height (Fig. 1); each frame gives one sharpness value phi (GDER, eq. 3,
by default) and one stage z. Eq. (4), a sum of N Gaussians, is fitted to
phi(z) with N chosen by an information criterion. The split depth z_s is the
fitted function's dominant maximum, where it changes slope. The samples with
z <= z_s (data set 1) and z > z_s (data set 2) are fitted separately by
sums of Gaussians, and each one-sided curve is inverted numerically on a
dense lookup table (Fig. 2). A one-sided curve is only invertible up to its
first dip: a secondary peak beyond it (the other face of a transparent
object) would give two depths for one sharpness. The tables stop there and
the calibration reports that *monotone range*; sharpness below a table's
range is flagged invalid by the tracker.

Depth coordinates: whatever the caller's calibration z is. With the stage log
as z (the paper's choice) the estimates are stage positions; to get the
object's depth relative to the focal plane in water, pass
``Microscope.focal_plane_z``-converted depths instead (the oil-to-water focal
shift scales stage travel by ``Optics.axial_scale``, about 0.88).

Reconstruction (II-C.2): :class:`GlobalDepthTracker` applies the switching
rules of eqs. (5)-(6) frame by frame; see its docstring for the reading of
the printed (overlapping) conditions that is implemented.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize

from scenes.errors import ConfigError
from estimators.focus import measure as _focus_measure, get as _focus_get

from .gaussians import GaussianSumFit, fit_gaussian_sum

__all__ = ["global_sharpness", "GlobalDepthCalibration", "calibrate_global",
           "GlobalDepthEstimate", "GlobalDepthTracker", "GlobalTrack", "track_global",
           "split_for_start"]


def global_sharpness(frames, code: str = "GDER", region=None, **params) -> np.ndarray:
    """Sharpness of every frame by a registered focus measure.

    Parameters
    ----------
    frames : (T, H, W) array_like or iterable of (H, W) arrays
        The frames (any real dtype).
    code : str
        Focus-measure code (``estimators.focus``), GDER (paper eq. 3) by default.
    region : (row0, row1, col0, col1), optional
        Evaluate inside this box only.
    **params
        Operator parameters (e.g. ``sigma`` for GDER).

    Returns
    -------
    phi : (T,) ndarray
    """
    _focus_get(code)  # clear KeyError for an unknown code before any work
    return np.array([_focus_measure(code, f, region=region, **params) for f in frames],
                    dtype=float)


# ---------------------------------------------------------------- calibration

def _monotone_lut(z_grid: np.ndarray, f: np.ndarray, tol: float):
    """Monotone lookup (phi increasing -> z) of one side of the peak.

    ``z_grid`` runs from the far end of the side towards z_s and ``f`` is the
    side model there, expected to rise towards z_s. Walking outward from the
    side model's maximum, the table follows the curve down until it rises
    again by more than ``tol`` (a secondary peak beyond a dip, e.g. the other
    face of a transparent object): there the inverse would be ambiguous, so
    the table, and the calibrated *monotone range*, end at the dip. Rises
    smaller than ``tol`` are flattened (running minimum), and a tiny strictly
    increasing ramp makes the table invertible. Between the side's maximum and
    z_s (if they differ) the table holds the maximum's value, so sharpness at
    or above it maps to z_s.

    Returns (phi_table increasing, z_table, fraction of the side cut off).
    """
    # the side's maximum nearest z_s (the grid's end): walk outward while the curve
    # stays within tol of the highest value so far (for a side of the dominant
    # peak that is its argmax; beside a secondary peak, a higher peak beyond a
    # dip belongs to another segment)
    j = len(f) - 1
    i = j
    while i > 0 and f[i - 1] >= f[j] - tol:
        i -= 1
        if f[i] > f[j]:
            j = i
    seg = f[:j + 1][::-1]                      # from the maximum outward
    rmin = np.minimum.accumulate(seg)
    rise = np.flatnonzero(seg - rmin > tol)
    kmax = len(seg) - 1 if len(rise) == 0 else int(np.argmin(seg[:rise[0]]))
    env = rmin[:kmax + 1][::-1]
    zt = z_grid[j - kmax:j + 1]
    if j < len(f) - 1:                         # the flat top up to z_s
        env = np.append(env, env[-1])
        zt = np.append(zt, z_grid[-1])
    scale = max(float(np.ptp(f)), abs(float(f[j])), 1e-300)
    env = env + 1e-9 * scale * np.linspace(0.0, 1.0, len(env))
    cut = float(abs(zt[0] - z_grid[0]) / max(abs(z_grid[-1] - z_grid[0]), 1e-300))
    return env, zt, cut


@dataclass
class GlobalDepthCalibration:
    """The global sharpness model of a calibration run (paper Fig. 2).

    Attributes
    ----------
    global_fit : GaussianSumFit
        Eq. (4) fitted to all samples (N chosen by ``global_fit.criterion``).
    z_s : float
        Split depth: the fitted model's dominant maximum (same units as the
        calibration z).
    phi_s : float
        Model sharpness at z_s.
    side1, side2 : GaussianSumFit
        Fits of data set 1 (z <= z_s, phi rising with z) and data set 2
        (z > z_s, phi falling with z).
    z_range : (float, float)
        Calibrated depth range (lowest and highest calibration z).
    focus_code : str
        Focus measure the sharpness values came from.
    focus_params : dict
        Its parameters.
    n_frames, n_dropped : int
        Calibration samples used, and non-finite ones left out.
    lut_size : int
        Points of each inverse lookup table.
    cut_fraction : (float, float)
        Fraction of each side's depth span beyond its monotone range (0 for
        a clean one-sided curve; > 0 where a secondary peak makes the side
        non-invertible, see :attr:`monotone_range`).
    peak_noise : float
        Rms residual of the global fit over the samples near the peak (model
        within the top 25 % of the peak's height; all samples if fewer than
        8 there): the sharpness noise where the tracker decides on switching.
    samples : (z, phi) of (n_frames,) ndarrays, or None
        The finite calibration samples the fits were made from (a sequence's
        split at another peak, :func:`split_for_start`, refits them).

    Notes
    -----
    ``to_dict``/``from_dict`` (and ``save``/``load`` as JSON) keep the fitted
    parameters and the samples; the lookup tables are rebuilt on loading.
    """

    global_fit: GaussianSumFit
    z_s: float
    phi_s: float
    side1: GaussianSumFit
    side2: GaussianSumFit
    z_range: tuple
    focus_code: str = "GDER"
    focus_params: dict = field(default_factory=dict)
    n_frames: int = 0
    n_dropped: int = 0
    lut_size: int = 4096
    cut_fraction: tuple = (0.0, 0.0)
    peak_noise: float = math.nan
    samples: tuple | None = None

    def __post_init__(self):
        if self.samples is not None:
            zs, ps = (np.asarray(a, float).ravel() for a in self.samples)
            if zs.shape != ps.shape:
                raise ConfigError("calibration.samples", (zs.shape, ps.shape),
                                  "z and phi must be the same length")
            self.samples = (zs, ps)
        z_lo, z_hi = (float(v) for v in self.z_range)
        self.z_range = (z_lo, z_hi)
        if not (z_lo <= self.z_s <= z_hi):
            raise ConfigError("calibration.z_s", self.z_s, f"must lie in z_range {self.z_range}")
        m = int(self.lut_size)
        g1 = np.linspace(z_lo, self.z_s, m)
        g2 = np.linspace(z_hi, self.z_s, m)         # far end -> z_s
        luts, cuts = [], []
        for side, g in ((self.side1, g1), (self.side2, g2)):
            f = side(g)
            rms = side.rmse if math.isfinite(side.rmse) else 0.0
            tol = max(2.0 * rms, 1e-3 * float(np.ptp(f)))
            p, zz, cut = _monotone_lut(g, f, tol)
            luts.append((p, zz))
            cuts.append(cut)
        self._lut = tuple(luts)
        self.cut_fraction = tuple(cuts)

    # -- model and inverse ---------------------------------------------------
    def model(self, z) -> np.ndarray:
        """Global sharpness model phi(z) (eq. 4), shape of ``z``."""
        return self.global_fit(z)

    @property
    def monotone_range(self) -> tuple[float, float]:
        """(lowest, highest) depth the two inverses cover: the usable range."""
        return float(self._lut[0][1][0]), float(self._lut[1][1][0])

    def phi_range(self, branch: int) -> tuple[float, float]:
        """(lowest, highest) sharpness the inverse of ``branch`` (1 or 2) covers."""
        p, _ = self._lut[self._branch_index(branch)]
        return float(p[0]), float(p[-1])

    @staticmethod
    def _branch_index(branch) -> int:
        if branch not in (1, 2):
            raise ConfigError("branch", branch, "must be 1 (z <= z_s) or 2 (z > z_s)")
        return int(branch) - 1

    def invert(self, phi, branch: int) -> np.ndarray:
        """Depth z_branch = f_branch^{-1}(phi) by the lookup table (Fig. 2 bottom).

        Parameters
        ----------
        phi : array_like, any shape
            Sharpness values; outside the branch's range they are clamped to
            its ends (the peak z_s, or the end of the monotone range).
        branch : {1, 2}

        Returns
        -------
        z : ndarray, shape of ``phi`` (NaN where phi is NaN)
        """
        p, zz = self._lut[self._branch_index(branch)]
        return np.interp(np.asarray(phi, dtype=float), p, zz)

    # -- persistence ------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "kind": "global_depth_calibration", "version": 1,
            "focus_code": self.focus_code, "focus_params": dict(self.focus_params),
            "z_s": float(self.z_s), "phi_s": float(self.phi_s),
            "z_range": list(self.z_range), "n_frames": int(self.n_frames),
            "n_dropped": int(self.n_dropped), "lut_size": int(self.lut_size),
            "peak_noise": float(self.peak_noise),
            "global_fit": self.global_fit.to_dict(), "side1": self.side1.to_dict(),
            "side2": self.side2.to_dict(),
            "samples": None if self.samples is None else {"z": self.samples[0].tolist(),
                                                          "phi": self.samples[1].tolist()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> "GlobalDepthCalibration":
        if d.get("kind") != "global_depth_calibration":
            raise ConfigError("calibration.kind", d.get("kind"),
                              "not a global depth calibration")
        return cls(global_fit=GaussianSumFit.from_dict(d["global_fit"]), z_s=float(d["z_s"]),
                   phi_s=float(d["phi_s"]), side1=GaussianSumFit.from_dict(d["side1"]),
                   side2=GaussianSumFit.from_dict(d["side2"]), z_range=tuple(d["z_range"]),
                   focus_code=d.get("focus_code", "GDER"),
                   focus_params=dict(d.get("focus_params", {})),
                   n_frames=int(d.get("n_frames", 0)), n_dropped=int(d.get("n_dropped", 0)),
                   lut_size=int(d.get("lut_size", 4096)),
                   peak_noise=float(d.get("peak_noise", math.nan)),
                   samples=(None if not d.get("samples") else
                            (d["samples"]["z"], d["samples"]["phi"])))

    def save(self, path) -> None:
        """Write the calibration as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path) -> "GlobalDepthCalibration":
        p = Path(path)
        if not p.is_file():
            raise ConfigError("calibration.path", str(p), "file not found")
        return cls.from_dict(json.loads(p.read_text()))


def _climb(grid: np.ndarray, f: np.ndarray, z0: float, significant) -> int | None:
    """Index of the significant local maximum of ``f`` reached by climbing from
    ``z0``: the nearest one in the uphill direction there (through bumps that are
    not significant), else the nearest the other way; None if there is none.

    ``significant(j)`` tells whether the local maximum at ``j`` counts."""
    i = int(np.clip(np.searchsorted(grid, z0), 1, len(grid) - 2))
    inner = np.flatnonzero((f[1:-1] >= f[:-2]) & (f[1:-1] > f[2:])) + 1
    peaks = [int(j) for j in inner if significant(int(j))]
    if not peaks:
        return None
    d = 1 if f[i + 1] >= f[i - 1] else -1
    ahead = [j for j in peaks if (j - i) * d >= 0]
    pool = ahead if ahead else peaks
    return min(pool, key=lambda j: abs(j - i))


def _basin(f: np.ndarray, j: int) -> tuple[int, int]:
    """Indices of the lowest points either side of the local maximum ``f[j]``
    before the curve rises above it (or the grid ends): the peak's own hill."""
    left = f[:j + 1][::-1]
    higher = np.flatnonzero(left > f[j])
    lo = j - int(np.argmin(left[:higher[0] if higher.size else len(left)]))
    right = f[j:]
    higher = np.flatnonzero(right > f[j])
    hi = j + int(np.argmin(right[:higher[0] if higher.size else len(right)]))
    return lo, hi


def _prominence(f: np.ndarray, j: int) -> float:
    """Topographic prominence of the local maximum ``f[j]`` within the grid."""
    lo, hi = _basin(f, j)
    return float(f[j] - max(f[lo], f[hi]))


def calibrate_global(z, phi, *, focus_code: str = "GDER", focus_params: dict | None = None,
                     n_max: int = 4, n_side_max: int = 3, criterion: str = "bic",
                     offset: bool = False, lut_size: int = 4096, min_prominence: float = 5.0,
                     min_relative_prominence: float = 0.02,
                     min_side_points: int = 5,
                     split_near: float | None = None) -> GlobalDepthCalibration:
    """Calibrate the global sharpness model from a calibration run (II-C.1).

    Parameters
    ----------
    z : (T,) array_like
        Depth of each calibration frame (stage z from the stage log, um).
    phi : (T,) array_like
        Sharpness of each frame (e.g. :func:`global_sharpness`); non-finite
        values are left out (counted in ``n_dropped``).
    focus_code, focus_params :
        The focus measure that produced ``phi`` (recorded for the tracker's
        user; the calibration itself only sees numbers).
    n_max : int
        Largest N of the global fit (N picked by ``criterion``).
    n_side_max : int
        Largest N of each one-sided fit.
    criterion : {"bic", "aicc", "aic"}
    offset : bool
        Fit a constant baseline in every model.
    lut_size : int
        Points per inverse lookup table (>= 16).
    min_prominence : float
        The fitted peak must rise above the model at both scan ends by at
        least this many residual rms.
    min_relative_prominence : float
        ... and by at least this fraction of the peak value.
    min_side_points : int
        Samples needed on each side of z_s.
    split_near : float, optional
        Split at the fitted model's maximum that climbing the curve from this
        depth reaches, instead of the dominant one (ours, not the paper's:
        the sharpness of a tilted or thick transparent gear peaks once per
        face, and a sequence far from the dominant peak lies on the flanks of
        another; e.g. the stage position at the start of a sequence). That
        peak's topographic prominence must pass the same two tests.

    Returns
    -------
    GlobalDepthCalibration

    Raises
    ------
    ConfigError
        Shapes differ, too few finite samples, the sharpness is flat, or it
        never peaks inside the scanned range (monotone), so z_s is undefined.
    """
    z = np.asarray(z, dtype=float).ravel()
    phi = np.asarray(phi, dtype=float).ravel()
    if z.shape != phi.shape:
        raise ConfigError("calibration.z", z.shape, f"must match calibration.phi {phi.shape}")
    if int(lut_size) < 16:
        raise ConfigError("lut_size", lut_size, "must be >= 16")
    ok = np.isfinite(z) & np.isfinite(phi)
    n_dropped = int((~ok).sum())
    z, phi = z[ok], phi[ok]
    need = max(2 * int(min_side_points), 4)
    if len(z) < need:
        raise ConfigError("calibration.phi", f"{len(z)} finite samples",
                          f"need at least {need} finite (z, phi) samples")
    if np.ptp(phi) <= 1e-12 * max(np.max(np.abs(phi)), 1e-300):
        raise ConfigError("calibration.phi", f"constant {phi[0]:.6g}",
                          "sharpness is flat over the scan: the focal plane never crossed "
                          "the object (or the focus measure sees nothing)")
    z_lo, z_hi = float(z.min()), float(z.max())

    gfit = fit_gaussian_sum(z, phi, n_max=n_max, criterion=criterion, offset=offset)
    grid = np.linspace(z_lo, z_hi, 4001)
    fg = gfit(grid)
    j = int(np.argmax(fg))
    noise = max(gfit.rmse, 0.0)
    if split_near is not None:
        if not np.isfinite(split_near):
            raise ConfigError("split_near", split_near, "must be a finite depth or None")

        def significant(jj):
            p_ = _prominence(fg, jj)
            return p_ > min_prominence * noise and p_ > min_relative_prominence * abs(float(fg[jj]))

        jc = _climb(grid, fg, float(split_near), significant)
        if jc is None:
            raise ConfigError(
                "split_near", split_near,
                f"the sharpness model has no peak inside the scan that rises above its "
                f"surroundings by {min_prominence:g} residual rms ({noise:.3g}) and "
                f"{100 * min_relative_prominence:g} % of its height")
        j = jc
        prom = _prominence(fg, j)
    if 0 < j < len(grid) - 1:
        r = optimize.minimize_scalar(lambda s: -float(gfit(s)), bounds=(grid[j - 1], grid[j + 1]),
                                     method="bounded", options={"xatol": 1e-9 * (z_hi - z_lo)})
        z_s = float(r.x)
    else:
        z_s = float(grid[j])
    phi_s = float(gfit(z_s))
    ends = (float(fg[0]), float(fg[-1]))
    drop = min(phi_s - ends[0], phi_s - ends[1])
    if split_near is None and (j == 0 or j == len(grid) - 1 or drop <= min_prominence * noise
                               or drop <= min_relative_prominence * abs(phi_s)):
        where = "at the scan end" if j in (0, len(grid) - 1) else "barely above the scan ends"
        raise ConfigError(
            "calibration.phi", f"max {phi_s:.6g} at z = {z_s:.4g} in [{z_lo:.4g}, {z_hi:.4g}]",
            f"sharpness never peaks inside the scanned range (fitted maximum {where}; drop to "
            f"the ends {drop:.3g} vs residual rms {noise:.3g}): z_s is undefined; scan so that "
            "the focal plane passes through the object")
    s1 = z <= z_s
    for name, m in (("data set 1 (z <= z_s)", s1), ("data set 2 (z > z_s)", ~s1)):
        if m.sum() < min_side_points:
            raise ConfigError("calibration.z", f"{int(m.sum())} samples in {name}",
                              f"need at least {min_side_points} on each side of z_s = {z_s:.4g}")
    fz = gfit(z)
    if split_near is None:
        near = fz >= phi_s - 0.25 * (phi_s - min(ends))
    else:   # the split peak's own top, on its own hill (not a higher peak's flanks)
        lo_i, hi_i = _basin(fg, j)
        near = (fz >= phi_s - 0.25 * prom) & (z >= grid[lo_i]) & (z <= grid[hi_i])
    res = phi - fz
    peak_noise = float(np.sqrt(np.mean(res[near] ** 2))) if near.sum() >= 8 else gfit.rmse
    f1 = fit_gaussian_sum(z[s1], phi[s1], n_max=n_side_max, criterion=criterion, offset=offset)
    f2 = fit_gaussian_sum(z[~s1], phi[~s1], n_max=n_side_max, criterion=criterion, offset=offset)
    return GlobalDepthCalibration(global_fit=gfit, z_s=z_s, phi_s=phi_s, side1=f1, side2=f2,
                                  z_range=(z_lo, z_hi), focus_code=str(focus_code).upper(),
                                  focus_params=dict(focus_params or {}), n_frames=int(len(z)),
                                  n_dropped=n_dropped, lut_size=int(lut_size),
                                  peak_noise=peak_noise, samples=(z.copy(), phi.copy()))


def split_for_start(calibration: GlobalDepthCalibration, start, **calibrate_kw):
    """The calibration to track a sequence starting at depth ``start`` with.

    ``calibration`` is the dominant split of its samples
    (``calibration.samples``); the result is the split at the peak climbed
    from ``start`` (``calibrate_global(z, phi, split_near=start,
    **calibrate_kw)``), or ``calibration`` itself when that is the dominant
    peak, the start is unknown (None or not finite) or no significant peak
    is reached. Returns (calibration, note): the note says which, for a
    report.

    Raises
    ------
    ConfigError
        A known start with a calibration that holds no samples (one loaded
        from a file written before they were kept).
    """
    if start is None or not np.isfinite(start):
        return calibration, "dominant peak (no start depth)"
    if calibration.samples is None:
        raise ConfigError("calibration.samples", None,
                          "a split for the start needs the calibration's samples; recalibrate")
    z, phi = calibration.samples
    kw = {"focus_code": calibration.focus_code, "focus_params": calibration.focus_params,
          "lut_size": calibration.lut_size, **calibrate_kw}
    try:
        cs = calibrate_global(z, phi, split_near=float(start), **kw)
    except ConfigError as exc:
        return calibration, f"dominant peak (the start's: {exc})"
    if abs(cs.z_s - calibration.z_s) <= 1e-3 * max(np.ptp(calibration.z_range), 1e-9):
        return calibration, "dominant peak (climbed from the start)"
    return cs, f"the peak at {cs.z_s:.2f} climbed from the start (dominant {calibration.z_s:.2f})"


# ---------------------------------------------------------------- tracking

@dataclass(frozen=True)
class GlobalDepthEstimate:
    """One frame's global depth estimate.

    Attributes
    ----------
    value : float
        Estimated depth (calibration units); on an invalid frame, the held
        previous estimate (NaN if there is none).
    branch : int
        Inverse curve used: 1 (z <= z_s) or 2 (z > z_s).
    valid : bool
        False for a non-finite sharpness, or one below the branch's table
        (beyond the monotone range; ``value`` is then the range end).
    reason : str
        "ok", "switched to branch k", "clipped at the peak", or why invalid.
    phi, dphi, dz : float
        Measured sharpness, its change since the last valid frame
        (eq. 6, Delta phi_m) and the depth update (eq. 6, Delta z).
    switched : bool
        Whether this frame switched branch.
    """

    value: float
    branch: int
    valid: bool
    reason: str
    phi: float
    dphi: float
    dz: float
    switched: bool = False


class GlobalDepthTracker:
    """Frame-by-frame global depth with the switching rules of eqs. (5)-(6).

    Reading of eq. (5). As printed, the two cases overlap (a previous
    estimate z_prev <= z_s with Delta z < 0 satisfies both), "or ... and" is
    unbracketed, and Delta z (eq. 6) depends on the very estimate being
    chosen. The text beside it says what the rules are for: the switch is
    decided by the sign of Delta phi, the sign of Delta z and the range the
    previous estimate is in, and "continuous switching can be ensured since
    a continuous z-trajectory is assumed". We implement that as hysteresis:

    1. Range rule: stay on the branch of the range z_prev is in (z1 if
       z_prev <= z_s, z2 if z_prev > z_s).
    2. Peak passage: switch when the object was moving towards z_s and the
       sharpness then falls, i.e. it has passed its peak (Delta z towards
       z_s, then Delta phi < 0). Near the flat top single-frame signs are
       pure noise (a 1 % noise on phi moves the inverse by tenths of a um
       there), so both signs are taken with dead bands (levels below phi_s
       in units of the sharpness ``noise``): moving towards z_s on a branch
       means phi *rising* into the peak zone, ``phi >= phi_s - zone_enter *
       noise``; having passed the peak means phi then *falling* out of it,
       ``phi < phi_s - zone_exit * noise``. Leaving the zone after an
       approach switches to the other branch.
    3. Re-arming: after leaving the zone, a new entry counts as an approach
       only once phi has dropped below ``phi_s - zone_rearm * noise`` (the
       object went away and came back); a noise flicker back into the zone
       right after a passage is a "retreat" and switches nothing.
    4. Fast crossing: a trajectory may jump over the zone between two frames.
       Outside the zone, if the velocity v points towards z_s, the
       constant-velocity prediction z_prev + v lies beyond z_s and the other
       branch's depth is closer to that prediction, switch.
    5. Range exclusion (ours), only while the branch is a guess (no start
       depth, or a start inside the peak zone, where the sharpness cannot
       tell which way the object leaves it; peak passages from a guessed
       branch stay guesses; a measured branch or this rule end it): a
       sharpness below the current branch's calibrated range but inside the
       other's comes from the other side, or from beyond this branch's range
       (past the dip where its monotone range ends, or past the scan). One
       such frame is flagged out of range (the depth clamped to the range
       end); after ``range_switch_frames`` of them in a row the tracker
       switches to the branch that reaches them and mirrors its velocity
       (measured on the mirror image). With a known start the rule is off:
       an object leaving the calibrated range is flagged, not mirrored. Like
       a measured branch, the jump does not enter the velocity; nor does a
       step to a clamped range end.

    The velocity is an exponential average of the updates of eq. (6),
    ``v <- (1 - beta) v + beta Delta z``. Inside the zone (after an
    approach) it is frozen at its entry value and the reported depth is the
    inverse on the side where the entry depth plus |v| per frame towards
    (then past) z_s puts the object; the branch state itself only changes
    on leaving the zone. A turn-around inside the zone cannot be told from a
    crossing by the sharpness alone: the tracker assumes the motion
    continued (``reason`` says so). If the sequence starts inside the zone
    the entry is "unknown" and the exit switches if v then points to z_s.

    Parameters
    ----------
    calibration : GlobalDepthCalibration
    z0 : float, optional
        Initial depth (e.g. the stage position at start); sets the branch.
    initial_branch : {1, 2}
        Branch used when no z0 is given.
    noise : float, optional
        Sharpness noise (rms, phi units) near the peak; default the
        calibration's ``peak_noise`` (its overall residual rms if unknown),
        floored at 0.1 % of the peak height.
    zone_enter, zone_exit, zone_rearm : float
        The peak zone's entry, exit and re-arming levels below phi_s, in
        ``noise`` units (0 <= zone_enter < zone_exit <= zone_rearm); the
        re-arming level is kept above both branches' lowest sharpness.
    velocity_smoothing : float
        beta in (0, 1] of the velocity average.
    range_switch_frames : int or None
        Rule 5's count of consecutive frames (2); None: never switch by it.
    """

    def __init__(self, calibration: GlobalDepthCalibration, z0: float | None = None,
                 initial_branch: int = 1, noise: float | None = None,
                 zone_enter: float = 2.0, zone_exit: float = 5.0, zone_rearm: float = 8.0,
                 velocity_smoothing: float = 0.3, range_switch_frames: int | None = 2):
        if not isinstance(calibration, GlobalDepthCalibration):
            raise ConfigError("calibration", type(calibration).__name__,
                              "must be a GlobalDepthCalibration")
        if initial_branch not in (1, 2):
            raise ConfigError("initial_branch", initial_branch, "must be 1 or 2")
        if not (0 <= zone_enter < zone_exit):
            raise ConfigError("zone_exit", zone_exit,
                              f"must exceed zone_enter = {zone_enter} >= 0")
        if not (zone_rearm >= zone_exit):
            raise ConfigError("zone_rearm", zone_rearm, f"must be >= zone_exit = {zone_exit}")
        if not (0 < velocity_smoothing <= 1):
            raise ConfigError("velocity_smoothing", velocity_smoothing, "must be in (0, 1]")
        if not (range_switch_frames is None or (isinstance(range_switch_frames, (int, np.integer))
                                                and range_switch_frames >= 1)):
            raise ConfigError("range_switch_frames", range_switch_frames,
                              "must be an integer >= 1 or None")
        self.range_switch_frames = range_switch_frames
        c = calibration
        (p1, z1), (p2, z2) = c._lut
        self.calibration = c
        self.initial_branch = int(initial_branch)
        self.beta = float(velocity_smoothing)
        self._tables = ((p1, z1), (p2, z2))
        self._pmin = (float(p1[0]), float(p2[0]))
        self._pmax = (float(p1[-1]), float(p2[-1]))
        self._z_s = float(c.z_s)
        height = c.phi_s - max(self._pmin)
        if noise is None:
            noise = c.peak_noise if math.isfinite(c.peak_noise) else c.global_fit.rmse
        if not (math.isfinite(noise) and noise >= 0):
            raise ConfigError("noise", noise, "must be a finite sharpness rms >= 0")
        self.noise = max(float(noise), 1e-3 * height)
        self.zone_hi = c.phi_s - zone_enter * self.noise
        self.zone_lo = c.phi_s - zone_exit * self.noise
        floor = max(self._pmin)
        self.zone_rearm = max(c.phi_s - zone_rearm * self.noise,
                              0.5 * (floor + min(self.zone_lo, c.phi_s)))
        self.reset(z0)

    def reset(self, z0: float | None = None) -> None:
        """Start a new sequence at depth ``z0`` (or unknown depth if None)."""
        if z0 is not None and not math.isfinite(float(z0)):
            raise ConfigError("z0", z0, "must be finite")
        self.z = None if z0 is None else float(z0)
        self.branch = self.initial_branch if z0 is None else (1 if z0 <= self._z_s else 2)
        self.phi = None
        self.v = 0.0
        self.in_zone = False
        self._entry = "unknown"   # how the peak zone was entered: approach/retreat/unknown
        self._armed = True        # a new entry into the zone counts as an approach
        self._z_entry, self._v_entry, self._n_zone = 0.0, 0.0, 0
        self._n_below = 0         # consecutive frames below this branch's range (rule 5)
        self._guess = z0 is None  # the branch is a guess (no start depth, or a start in the zone)

    @property
    def branch_is_guess(self) -> bool:
        """Whether the current branch is a guess (no start depth, or a start inside
        the peak zone, and no measured branch or rule-5 switch since)."""
        return bool(self._guess)

    def _inv(self, phi: float, k: int) -> float:
        p, zz = self._tables[k - 1]
        return float(np.interp(phi, p, zz))

    def candidates(self, phi: float) -> tuple[float, float]:
        """The depths of sharpness ``phi`` on branch 1 (z <= z_s) and branch 2."""
        return self._inv(float(phi), 1), self._inv(float(phi), 2)

    def update(self, phi: float, branch: int | None = None) -> GlobalDepthEstimate:
        """Estimate the depth of the next frame from its sharpness ``phi``.

        ``branch`` (1 or 2), a branch measured by other means (e.g. the
        phase sign, :meth:`estimators.depth.PhaseSideCalibration.branch_hint`),
        overrides the switching rules for this frame. Inside the peak zone it
        also retires the zone's own guess for the rest of the stay (no
        entry-motion prediction, no passage assumed on leaving); a switch it
        causes does not enter the velocity.
        """
        if branch is not None and branch not in (1, 2):
            raise ConfigError("branch", branch, "must be 1, 2 or None")
        phi = float(phi)
        if not math.isfinite(phi):
            held = math.nan if self.z is None else self.z
            return GlobalDepthEstimate(held, self.branch, False,
                                       f"sharpness is not finite ({phi}): depth held",
                                       phi, math.nan, 0.0)
        dphi = 0.0 if self.phi is None else phi - self.phi
        k = self.branch
        switched = False
        note = ""
        towards = (self.v > 0) if k == 1 else (self.v < 0)
        if self.in_zone:
            if phi < self.zone_lo:
                self.in_zone = False
                if self._entry == "approach" or (self._entry == "unknown" and towards):
                    k, switched = 3 - k, True
                    note = "passed the peak (assumed no turn-around at the peak)"
                self._armed = False
        elif phi >= self.zone_hi:
            self.in_zone = True
            if self.z is None or self.phi is None:
                self._entry = "unknown"
                self._guess = True    # which way it leaves the zone is not known
            else:
                self._entry = "approach" if self._armed else "retreat"
            self._z_entry = self.z if self.z is not None else self._z_s
            self._v_entry = self.v
            self._n_zone = 0
        elif self.z is not None:
            towards = (self.v > 0) if k == 1 else (self.v < 0)
            z_pred = self.z + self.v
            beyond = (z_pred > self._z_s) if k == 1 else (z_pred <= self._z_s)
            if towards and beyond:
                z_same, z_other = self._inv(phi, k), self._inv(phi, 3 - k)
                if abs(z_other - z_pred) < abs(z_same - z_pred):
                    k, switched = 3 - k, True
                    note = "jumped over the peak"
        if not self.in_zone and phi < self.zone_rearm:
            self._armed = True
        below = (branch is None and self._guess and phi < self._pmin[k - 1]
                 and phi >= self._pmin[2 - k])
        self._n_below = self._n_below + 1 if below else 0
        range_switch = (self.range_switch_frames is not None
                        and self._n_below >= self.range_switch_frames)
        if range_switch:
            # rule 5: while the branch is a guess, a sharpness only the other branch
            # reaches decides it; the velocity was measured on the mirror image
            self._n_below = 0
            self._guess = False
            self.v = -self.v
            k, switched = 3 - k, True
            note = f"only branch {k} reaches this sharpness"
        if branch is not None:
            self._guess = False
        measured_switch = branch is not None and branch != k    # (rule 5 needs branch None)
        if measured_switch:
            k, switched = branch, True
            note = "measured branch"
        if branch is not None and self.in_zone:
            # a measured side inside the peak zone: the zone's own guess (entry
            # motion, passage on leaving) no longer applies to this stay
            self._entry = "measured"
        k_report = k
        approaching = self.in_zone and self._entry == "approach" and branch is None
        if approaching:
            # inside the zone: report on the side the entry motion predicts
            self._n_zone += 1
            toward = 1.0 if k == 1 else -1.0
            z_pred = self._z_entry + toward * abs(self._v_entry) * self._n_zone
            k_report = 1 if z_pred <= self._z_s else 2
        z = self._inv(phi, k_report)
        ki = k_report - 1
        if phi < self._pmin[ki]:
            valid, reason = False, (f"sharpness {phi:.6g} below the calibrated range of branch {k_report} "
                                    f"(>= {self._pmin[ki]:.6g}): depth clamped to the range end")
        elif phi > self._pmax[ki]:
            valid, reason = True, "clipped at the peak z_s"
        elif switched:
            valid, reason = True, f"switched to branch {k}: {note}"
        else:
            valid, reason = True, ("in the peak zone" if self.in_zone else "ok")
        dz = 0.0 if self.z is None else z - self.z
        if not approaching and not measured_switch and not range_switch and valid:
            # (a jump across z_s by a measured branch is no motion, nor is a step to a
            # clamped range end: the velocity is kept)
            self.v = (1.0 - self.beta) * self.v + self.beta * dz
        self.z, self.phi, self.branch = z, phi, k
        return GlobalDepthEstimate(z, k_report, valid, reason, phi, dphi, dz, switched)


@dataclass
class GlobalTrack:
    """A tracked sequence: per-frame arrays of :class:`GlobalDepthEstimate` fields.

    Attributes
    ----------
    z : (T,) ndarray
        Depth estimates.
    branch : (T,) int ndarray
    valid, switched : (T,) bool ndarray
    reasons : list of str
    """

    z: np.ndarray
    branch: np.ndarray
    valid: np.ndarray
    switched: np.ndarray
    reasons: list


def track_global(calibration: GlobalDepthCalibration, phi, z0: float | None = None,
                 **tracker_kw) -> GlobalTrack:
    """Run a :class:`GlobalDepthTracker` over a sharpness sequence ``phi`` (T,)."""
    tr = GlobalDepthTracker(calibration, z0=z0, **tracker_kw)
    est = [tr.update(p) for p in np.asarray(phi, dtype=float).ravel()]
    return GlobalTrack(z=np.array([e.value for e in est]),
                       branch=np.array([e.branch for e in est], dtype=int),
                       valid=np.array([e.valid for e in est], dtype=bool),
                       switched=np.array([e.switched for e in est], dtype=bool),
                       reasons=[e.reason for e in est])
