"""Sum-of-Gaussians sharpness models (paper eq. 4) and their least-squares fit.

The paper models the sharpness of a frame (or of a window) as a function of
depth by

    phi(z) = sum_{i=1}^{N} a_i exp(-(z - b_i)^2 / c_i^2)            (4)

with a_i the amplitude, b_i the depth of the i-th maximum and c_i its width
(note: c_i is *not* the standard deviation of a normal density; with the
paper's exponent the standard deviation of the bump is c_i / sqrt(2)). An
optional constant ``offset`` d is allowed (``phi = d + sum ...``): a real
focus measure rarely falls to zero far from focus (noise, background
texture). It is off by default, as in the paper.

:func:`fit_gaussian_sum` fits eq. (4) with :func:`scipy.optimize.least_squares`
(bounded trust-region reflective, analytic Jacobian) after rescaling z and phi
to unit ranges; initial guesses come from the peaks of the binned, smoothed
data and, for the extra components, greedily from the largest positive
residual of the fit with one component less. With ``n=None`` it fits
N = 1..n_max and keeps the one with the smallest information criterion
(BIC by default, or AICc / AIC), recording every score in the result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, signal

from scenes.errors import ConfigError

__all__ = ["gaussian_sum", "gaussian_sum_derivative", "GaussianSumFit", "fit_gaussian_sum",
           "information_criteria", "CRITERIA"]

CRITERIA = ("bic", "aicc", "aic")


# ---------------------------------------------------------------- the model

def _as_params(a, b, c):
    a = np.atleast_1d(np.asarray(a, dtype=float))
    b = np.atleast_1d(np.asarray(b, dtype=float))
    c = np.atleast_1d(np.asarray(c, dtype=float))
    if not (a.shape == b.shape == c.shape and a.ndim == 1):
        raise ConfigError("gaussian.params", (a.shape, b.shape, c.shape),
                          "a, b, c must be 1-D arrays of one length N")
    if np.any(c <= 0):
        raise ConfigError("gaussian.c", c.tolist(), "widths must be > 0")
    return a, b, c


def gaussian_sum(z, a, b, c, offset: float = 0.0) -> np.ndarray:
    """Evaluate eq. (4), ``offset + sum_i a_i exp(-(z - b_i)^2 / c_i^2)``.

    Parameters
    ----------
    z : array_like, any shape
        Depths (um).
    a, b, c : (N,) array_like
        Amplitudes (sharpness units), centres (um) and widths (um, > 0).
    offset : float
        Constant baseline d.

    Returns
    -------
    phi : ndarray, shape of ``z``
    """
    a, b, c = _as_params(a, b, c)
    z = np.asarray(z, dtype=float)
    u = (z[..., None] - b) / c
    return offset + np.sum(a * np.exp(-u * u), axis=-1)


def gaussian_sum_derivative(z, a, b, c) -> np.ndarray:
    """d phi / d z of eq. (4) (sharpness units per um), shape of ``z``."""
    a, b, c = _as_params(a, b, c)
    z = np.asarray(z, dtype=float)
    u = (z[..., None] - b) / c
    return np.sum(-2.0 * a * u / c * np.exp(-u * u), axis=-1)


def information_criteria(sse: float, n_points: int, n_params: int) -> dict[str, float]:
    """AIC, AICc and BIC of a least-squares fit with i.i.d. Gaussian residuals.

    ``AIC = n ln(SSE/n) + 2k``, ``AICc = AIC + 2k(k+1)/(n-k-1)``,
    ``BIC = n ln(SSE/n) + k ln n`` (constants common to all models dropped).
    AICc is ``inf`` when ``n <= k + 1``.
    """
    n, k = int(n_points), int(n_params)
    sse = max(float(sse), np.finfo(float).tiny * n)
    ll = n * math.log(sse / n)
    aic = ll + 2 * k
    aicc = aic + 2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else math.inf
    bic = ll + k * math.log(n)
    return {"aic": aic, "aicc": aicc, "bic": bic}


# ---------------------------------------------------------------- the result

@dataclass
class GaussianSumFit:
    """Result of fitting eq. (4): a scipy ``OptimizeResult``-like record.

    Attributes
    ----------
    a, b, c : (N,) ndarray
        Amplitudes, centres (um), widths (um), sorted by centre.
    offset : float
        Constant baseline d (0 unless fitted with ``offset=True``).
    has_offset : bool
        Whether d was a free parameter.
    n : int
        Number of Gaussian terms N.
    residuals : (M,) ndarray
        ``phi_data - phi_model`` at the fitted points, in input order.
    rmse, sse, r2 : float
        Root-mean-square residual, residual sum of squares, coefficient of
        determination.
    n_points, n_params : int
        M and k (3N, plus one with an offset).
    aic, aicc, bic : float
        Information criteria of this fit (see :func:`information_criteria`).
    success : bool
    message : str
    nfev : int
        Function evaluations of the final fit.
    criterion : str or None
        With model selection: the criterion that chose N.
    scores : dict
        With model selection: ``{N: score}`` for every candidate N.
    candidates : dict
        With model selection: ``{N: GaussianSumFit}`` (not serialised).
    z_range : (float, float)
        Range of the fitted depths.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    offset: float = 0.0
    has_offset: bool = False
    n: int = 0
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rmse: float = math.nan
    sse: float = math.nan
    r2: float = math.nan
    n_points: int = 0
    n_params: int = 0
    aic: float = math.nan
    aicc: float = math.nan
    bic: float = math.nan
    success: bool = False
    message: str = ""
    nfev: int = 0
    criterion: str | None = None
    scores: dict = field(default_factory=dict)
    candidates: dict = field(default_factory=dict, repr=False)
    z_range: tuple = (math.nan, math.nan)

    @property
    def x(self) -> np.ndarray:
        """Flat parameter vector ``[a_1..a_N, b_1..b_N, c_1..c_N(, d)]``."""
        p = [self.a, self.b, self.c] + ([np.array([self.offset])] if self.has_offset else [])
        return np.concatenate(p)

    def __call__(self, z) -> np.ndarray:
        """Model sharpness at depths ``z`` (any shape)."""
        return gaussian_sum(z, self.a, self.b, self.c, self.offset)

    def derivative(self, z) -> np.ndarray:
        """Model slope d phi / d z at depths ``z``."""
        return gaussian_sum_derivative(z, self.a, self.b, self.c)

    def to_dict(self) -> dict:
        """JSON-ready dict (residuals and candidate fits left out)."""
        return {
            "a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist(),
            "offset": float(self.offset), "has_offset": bool(self.has_offset), "n": int(self.n),
            "rmse": float(self.rmse), "sse": float(self.sse), "r2": float(self.r2),
            "n_points": int(self.n_points), "n_params": int(self.n_params),
            "aic": float(self.aic), "aicc": _json_float(self.aicc), "bic": float(self.bic),
            "success": bool(self.success), "message": str(self.message), "nfev": int(self.nfev),
            "criterion": self.criterion,
            "scores": {str(k): _json_float(v) for k, v in self.scores.items()},
            "z_range": [float(self.z_range[0]), float(self.z_range[1])],
        }

    @classmethod
    def from_dict(cls, d: dict) -> "GaussianSumFit":
        """Inverse of :meth:`to_dict` (residuals come back empty)."""
        try:
            return cls(
                a=np.asarray(d["a"], float), b=np.asarray(d["b"], float),
                c=np.asarray(d["c"], float), offset=float(d.get("offset", 0.0)),
                has_offset=bool(d.get("has_offset", False)), n=int(d["n"]),
                rmse=float(d.get("rmse", math.nan)), sse=float(d.get("sse", math.nan)),
                r2=float(d.get("r2", math.nan)), n_points=int(d.get("n_points", 0)),
                n_params=int(d.get("n_params", 0)), aic=float(d.get("aic", math.nan)),
                aicc=_from_json_float(d.get("aicc")), bic=float(d.get("bic", math.nan)),
                success=bool(d.get("success", True)), message=str(d.get("message", "")),
                nfev=int(d.get("nfev", 0)), criterion=d.get("criterion"),
                scores={int(k): _from_json_float(v) for k, v in d.get("scores", {}).items()},
                z_range=tuple(float(v) for v in d.get("z_range", (math.nan, math.nan))),
            )
        except KeyError as exc:
            raise ConfigError("gaussian_fit", sorted(d), f"missing key {exc}") from exc


def _from_json_float(v):
    return math.nan if v is None else float(v)


def _json_float(v):
    v = float(v)
    return v if math.isfinite(v) else None if math.isnan(v) else ("inf" if v > 0 else "-inf")


# ---------------------------------------------------------------- fitting

def _check_data(z, phi, name="data"):
    z = np.asarray(z, dtype=float).ravel()
    phi = np.asarray(phi, dtype=float).ravel()
    if z.shape != phi.shape:
        raise ConfigError(f"{name}.z", z.shape, f"must have the shape of {name}.phi {phi.shape}")
    if not np.all(np.isfinite(z)):
        raise ConfigError(f"{name}.z", "non-finite values", "depths must be finite")
    if not np.all(np.isfinite(phi)):
        k = int(np.flatnonzero(~np.isfinite(phi))[0])
        raise ConfigError(f"{name}.phi[{k}]", float(phi[k]), "sharpness must be finite")
    return z, phi


def _smoothed_profile(zs, ps):
    """Binned means of (z, phi) on a uniform grid, lightly smoothed."""
    m = int(np.clip(len(zs) // 3, 8, 200))
    edges = np.linspace(zs[0], zs[-1], m + 1)
    idx = np.clip(np.searchsorted(edges, zs, side="right") - 1, 0, m - 1)
    cnt = np.bincount(idx, minlength=m)
    sm = np.bincount(idx, weights=ps, minlength=m)
    keep = cnt > 0
    zc = 0.5 * (edges[:-1] + edges[1:])[keep]
    pc = sm[keep] / cnt[keep]
    if len(pc) >= 5:
        pc = np.convolve(np.pad(pc, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    return zc, pc


def _peak_guesses(zc, pc, n):
    """Up to n (a, b, c) guesses from the most prominent peaks of a profile."""
    rng = np.ptp(pc)
    if rng <= 0 or len(pc) < 3:
        return []
    padded = np.concatenate([[pc.min() - rng], pc, [pc.min() - rng]])  # edge peaks count
    pk, prop = signal.find_peaks(padded, prominence=0.02 * rng)
    if len(pk) == 0:
        return []
    order = np.argsort(prop["prominences"])[::-1][:n]
    pk = pk[order]
    widths = signal.peak_widths(padded, pk, rel_height=0.5)[0]
    dz = np.median(np.diff(zc)) if len(zc) > 1 else 1.0
    out = []
    for p, w in zip(pk, widths):
        fwhm = max(w * dz, 2 * dz)
        out.append((max(padded[p], 1e-3), zc[p - 1], fwhm / (2 * math.sqrt(math.log(2)))))
    return out


def _residual_fn(zn, pn, n, has_offset):
    def model_jac(x):
        a, b, c = x[:n], x[n:2 * n], x[2 * n:3 * n]
        u = (zn[:, None] - b) / c
        e = np.exp(-u * u)
        f = e @ a + (x[3 * n] if has_offset else 0.0)
        J = np.empty((len(zn), len(x)))
        J[:, :n] = e
        J[:, n:2 * n] = a * e * 2 * u / c
        J[:, 2 * n:3 * n] = a * e * 2 * u * u / c
        if has_offset:
            J[:, 3 * n] = 1.0
        return f, J

    def fun(x):
        return model_jac(x)[0] - pn

    def jac(x):
        return model_jac(x)[1]

    return fun, jac


def _fit_fixed(zn, pn, n, has_offset, inits, bounds_n, max_nfev):
    """Best least-squares fit over several initial guesses (normalised units)."""
    fun, jac = _residual_fn(zn, pn, n, has_offset)
    lo, hi = bounds_n
    best = None
    for x0 in inits:
        x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        try:
            r = optimize.least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf",
                                       x_scale="jac", max_nfev=max_nfev)
        except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - defensive
            r = optimize.OptimizeResult(x=x0, cost=np.inf, success=False, message=str(exc),
                                        nfev=0, fun=fun(x0))
        if best is None or r.cost < best.cost:
            best = r
    return best


def fit_gaussian_sum(z, phi, n: int | None = None, *, n_max: int = 4, criterion: str = "bic",
                     offset: bool = False, c_min: float | None = None,
                     max_nfev: int = 2000) -> GaussianSumFit:
    """Least-squares fit of eq. (4) to sharpness samples, optionally choosing N.

    Parameters
    ----------
    z : (M,) array_like
        Depths of the samples (um), any order, repeats allowed (an up-and-down
        scan visits each depth twice).
    phi : (M,) array_like
        Sharpness of each sample (finite).
    n : int, optional
        Number of Gaussian terms. ``None`` (default) fits N = 1..``n_max`` and
        keeps the N with the smallest ``criterion``.
    n_max : int
        Largest N tried when ``n`` is None.
    criterion : {"bic", "aicc", "aic"}
        Information criterion for the choice of N. BIC (default) penalises
        k ln M and is consistent: with enough clean data it picks the true N.
    offset : bool
        Also fit a constant baseline d.
    c_min : float, optional
        Smallest allowed width (um); default twice the median spacing of the
        distinct depths: a narrower bump spans fewer than about four samples
        at half height, cannot be told from an outlier, and would let the
        criterion buy a term for one noisy sample.
    max_nfev : int
        Function-evaluation budget of each least-squares run.

    Returns
    -------
    GaussianSumFit
        Amplitudes bounded to a >= 0, centres to the data range widened by
        one span each side, widths to [c_min, 10 spans]; terms sorted by b.

    Raises
    ------
    ConfigError
        Shapes differ, values are non-finite, too few samples for the number
        of parameters, or ``criterion`` / ``n`` out of range.
    """
    z, phi = _check_data(z, phi)
    crit = str(criterion).lower()
    if crit not in CRITERIA:
        raise ConfigError("criterion", criterion, f"must be one of {CRITERIA}")
    if n is not None:
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ConfigError("n", n, "must be an integer >= 1")
        ns = [int(n)]
    else:
        if not (isinstance(n_max, (int, np.integer)) and n_max >= 1):
            raise ConfigError("n_max", n_max, "must be an integer >= 1")
        ns = list(range(1, int(n_max) + 1))
    M = len(z)
    k_min = 3 * ns[0] + int(offset)
    if M < k_min + 1:
        raise ConfigError("data.z", f"{M} samples", f"need at least {k_min + 1} samples to fit "
                          f"{ns[0]} Gaussian term(s)")
    ns = [k for k in ns if 3 * k + int(offset) < M]

    # normalise: z to [-1, 1]-ish, phi to unit scale
    order = np.argsort(z, kind="stable")
    zs, ps = z[order], phi[order]
    z0 = 0.5 * (zs[0] + zs[-1])
    zspan = 0.5 * (zs[-1] - zs[0])
    if zspan <= 0:
        raise ConfigError("data.z", float(zs[0]), "all samples are at one depth: nothing to fit")
    pscale = float(np.max(np.abs(ps)))
    if pscale == 0:
        pscale = 1.0
    zn = (z - z0) / zspan
    pn = phi / pscale
    zu = np.unique(zs)
    if c_min is None:
        c_min = 2.0 * float(np.median(np.diff(zu))) if len(zu) > 1 else 1e-3 * zspan
    cmin_n = max(c_min / zspan, 1e-6)
    zc, pc = _smoothed_profile((zs - z0) / zspan, ps / pscale)
    base = float(np.min(pc)) if offset else 0.0

    fits: dict[int, GaussianSumFit] = {}
    prev = None
    for k in ns:
        lo = np.concatenate([np.zeros(k), np.full(k, -3.0), np.full(k, cmin_n)])
        hi = np.concatenate([np.full(k, 10.0), np.full(k, 3.0), np.full(k, 20.0)])
        if offset:
            lo = np.append(lo, -2.0)
            hi = np.append(hi, 2.0)
        inits = []
        pk = _peak_guesses(zc, pc - base, k)
        if len(pk) == k:
            x0 = np.array([p[0] for p in pk] + [p[1] for p in pk] + [p[2] for p in pk])
            inits.append(np.append(x0, base) if offset else x0)
        if prev is not None:
            # greedy: the previous fit plus one term at the largest positive residual
            pa, pb, pcw = prev[:k - 1], prev[k - 1:2 * (k - 1)], prev[2 * (k - 1):3 * (k - 1)]
            d0 = prev[-1] if offset else 0.0
            res = pc - (gaussian_sum(zc, pa, pb, pcw) + d0)
            g = _peak_guesses(zc, res, 1)
            if g:
                na, nb, ncw = g[0]
            else:
                j = int(np.argmax(res))
                na, nb, ncw = max(res[j], 1e-3), zc[j], 0.2
            x0 = np.concatenate([np.append(pa, na), np.append(pb, nb), np.append(pcw, ncw)])
            inits.append(np.append(x0, d0) if offset else x0)
        if not inits:
            # no peak found at all (e.g. monotone data): spread terms evenly
            bb = np.linspace(-1, 1, k + 2)[1:-1] if k > 1 else np.array([zc[np.argmax(pc)]])
            x0 = np.concatenate([np.full(k, max(np.ptp(pc), 1e-3)), bb, np.full(k, 1.0 / k)])
            inits.append(np.append(x0, base) if offset else x0)
        r = _fit_fixed(zn, pn, k, offset, inits, (lo, hi), max_nfev)
        prev = r.x
        fits[k] = _make_result(r, k, offset, z, phi, z0, zspan, pscale)

    if len(fits) == 0:  # pragma: no cover - guarded by the sample check above
        raise ConfigError("data.z", f"{M} samples", "too few samples")
    scores = {k: getattr(f, crit) for k, f in fits.items()}
    best_n = min(scores, key=lambda k: (scores[k], k))
    best = fits[best_n]
    if n is None:
        best.criterion = crit
        best.scores = scores
        best.candidates = fits
    return best


def _make_result(r, k, has_offset, z, phi, z0, zspan, pscale) -> GaussianSumFit:
    x = r.x
    a = x[:k] * pscale
    b = x[k:2 * k] * zspan + z0
    c = x[2 * k:3 * k] * zspan
    d = float(x[3 * k] * pscale) if has_offset else 0.0
    srt = np.argsort(b)
    a, b, c = a[srt], b[srt], c[srt]
    resid = phi - gaussian_sum(z, a, b, c, d)
    sse = float(resid @ resid)
    M = len(z)
    kp = 3 * k + int(has_offset)
    sst = float(np.sum((phi - phi.mean()) ** 2))
    ic = information_criteria(sse, M, kp)
    return GaussianSumFit(
        a=a, b=b, c=c, offset=d, has_offset=has_offset, n=k, residuals=resid,
        rmse=math.sqrt(sse / M), sse=sse, r2=1.0 - sse / sst if sst > 0 else math.nan,
        n_points=M, n_params=kp, aic=ic["aic"], aicc=ic["aicc"], bic=ic["bic"],
        success=bool(r.success), message=str(r.message), nfev=int(r.nfev),
        z_range=(float(z.min()), float(z.max())),
    )
