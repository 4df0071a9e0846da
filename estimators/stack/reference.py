"""The reference stack: a calibration scan as a model of the object's image in z.

A calibration run records frames at logged stage positions, up and down. The
reference fits every pixel's intensity against stage z with one cubic B-spline
(:class:`UniformCubicBasis`, knots at the scan's step), by least squares over
all frames of both directions, with natural end conditions. That gives:

- the image at any z and its z-derivative (the matching model, continuous in z);
- the residuals of the fit: with two frames per stage position they are the
  scan's own noise (camera and, for a rendered scan, Monte Carlo), with its
  spatial correlation, measured and never assumed;
- a noise model ``var = a + b * intensity`` (EMVA 1288's photon transfer:
  read noise plus shot noise) fitted to those residuals, for the weights, and
  the noise's level along z over that model (a transparent object's Monte
  Carlo noise and its intensities change through focus: the level does too);
- the object's support: where the image changes with z beyond that noise; the
  reference keeps a box around it with a margin, and nothing else of the frame;
- optionally, the image's derivative with respect to a rotation about a
  centre (the spin about the optical axis): under telecentric projection and
  Koehler illumination, symmetric about the axis, a spin of the object rotates
  its image about the spin axis's image point, so the one scan serves every
  spin.

It needs only what a rig records (frames and the stage log): no CAD, no truth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .basis import UniformCubicBasis, natural_fit
from .model_error import interpolation_error

__all__ = ["ReferenceStack", "build_reference"]


@dataclass
class ReferenceStack:
    """A calibration scan fitted in z, restricted to the object's box.

    Attributes
    ----------
    basis : UniformCubicBasis
        The z basis; the model image at z is ``basis.values(z) @ coef``.
    box : (r0, r1, c0, c1)
        Rows and columns of the calibration frame the reference covers.
    coef, coef_du, coef_dv : (K, P) ndarray
        Coefficient images (P = box pixels, row-major) of the image and of its
        derivatives along u (columns) and v (rows), DN and DN / px.
    centre : (u, v) or None
        With spin, the frame point the reference rotates about (px); None:
        no spin parameter.
    coef_dphi : (K, P) ndarray or None
        With spin, the coefficient images of the derivative with respect to a
        rotation about ``centre`` (DN / rad): ``-(v - cv) d/du + (u - cu) d/dv``.
    noise : (a, b)
        Noise variance ``a + b * I`` (DN^2) at mean intensity I (DN).
    residuals : (N, P) float32 ndarray
        The fit's residuals on the box: samples of the scan's noise.
    dof : int
        N - (K - 2), the residuals' degrees of freedom (two end conditions).
    z_range : (lo, hi)
        The stage positions the scan covers (um).
    frame_shape : (H, W)
    noise_ratio : float
        The residuals' weighted mean square over its expectation under the
        noise model (1 for a model that describes the scan's noise), over the
        whole scan.
    level_basis, level_coef : UniformCubicBasis, (K_l,) ndarray
        The same ratio along z (:meth:`noise_level`): each residual image's
        over its expected share, fitted with knots four times the model's apart.
    noise_gram : (K, K) ndarray
        Q: the coefficients' noise covariance in units of the noise model's
        variance, ``S diag(rho(z_i)) S^T`` with S the fit's smoother
        (coefficients = S frames): each scan frame's noise at its own level.
    noise_spread : float
        Relative standard deviation of one residual image's weighted mean
        square about the noise's level at its z (:meth:`noise_level`, its
        degrees of freedom allowed for): the spread a frame's matching cost has
        from noise alone.
    gradient_noise : (cu, cv)
        The noise's variance after the central differences along u and v over
        its variance (1/2 for white noise; less where the noise is spatially
        correlated), measured on the residuals.
    weights : (P,) ndarray
        The matching cost's weights: one over the noise variance at each
        pixel's mean intensity over the scan (fixed, so that the covariance
        below is exact at every z).
    projections : (N, n_params, K) ndarray
        The weighted residual images projected on the coefficient images of
        d/dz's, d/du's, d/dv's (and, with spin, d/dphi's) model: ``residuals @ (weights * coef_*)^T``;
        the sandwich at any z is a combination of four of their columns.
    model_error : dict
        The z model's error between the scan's positions, measured on the
        scan (:func:`estimators.stack.model_error.interpolation_error`).
    grid_z, grid : (n + 1,), (n + 1, P) ndarray
        The model at the knots (the searches' candidates).
    support : (P,) ndarray
        Each box pixel's share of the object: its image's spread over the scan
        over a fitted value's noise, squared (the z information it holds, up to
        a constant). A match needs enough of it on the frame.
    spin_arms : (2, P) ndarray or None
        With spin, each box pixel's (u - cu, v - cv) from ``centre`` (px) where
        the spin's column is kept, the support (``support > support_sigmas**2``)
        dilated by 3 px, and 0 elsewhere: ``coef_dphi`` is
        ``-arm_v coef_du + arm_u coef_dv``.
    """

    basis: UniformCubicBasis
    box: tuple
    coef: np.ndarray
    coef_du: np.ndarray
    coef_dv: np.ndarray
    noise: tuple
    residuals: np.ndarray
    dof: int
    z_range: tuple
    frame_shape: tuple
    noise_ratio: float
    noise_spread: float
    gradient_noise: tuple = (0.5, 0.5)
    centre: tuple | None = None
    coef_dphi: np.ndarray | None = None
    weights: np.ndarray | None = None
    projections: np.ndarray | None = None
    model_error: dict | None = None
    grid_z: np.ndarray | None = None
    grid: np.ndarray | None = None
    support: np.ndarray | None = None
    spin_arms: np.ndarray | None = None
    level_basis: UniformCubicBasis | None = None
    level_coef: np.ndarray | None = None
    noise_gram: np.ndarray | None = None

    @property
    def box_shape(self) -> tuple:
        r0, r1, c0, c1 = self.box
        return r1 - r0, c1 - c0

    @property
    def pivot(self) -> np.ndarray:
        """(u, v) px: the frame point the sampler turns about, the spin ``centre`` or,
        without spin, the box's centre (where a turn is always 0)."""
        if self.centre is not None:
            return np.asarray(self.centre, dtype=float)
        r0, r1, c0, c1 = self.box
        return np.array([0.5 * (c0 + c1 - 1), 0.5 * (r0 + r1 - 1)])

    @property
    def n_params(self) -> int:
        """The matched parameters: (z, du, dv), and phi where the reference has spin."""
        return 3 if self.coef_dphi is None else 4

    @property
    def spatial(self) -> tuple:
        """Names of the coefficient arrays of the non-z Jacobian columns."""
        return ("coef_du", "coef_dv") + (() if self.coef_dphi is None else ("coef_dphi",))

    def image(self, z: float, derivative: int = 0, of: str = "coef") -> np.ndarray:
        """The model image (P,) at z: ``of`` = "coef" (intensity), "coef_du", "coef_dv"
        or "coef_dphi" (its spatial derivatives); ``derivative`` along z (0 or 1)."""
        j, w = self.basis.local(z, derivative)
        return w @ getattr(self, of)[j:j + 4]

    def clamp(self, z: float) -> float:
        """z held inside the model's domain (the basis extrapolates beyond it)."""
        lo, hi = self.basis.domain
        return min(max(float(z), lo), hi)

    def jacobian_noise(self, z: float, keep: np.ndarray | None = None) -> np.ndarray:
        """(n, n): the model noise's expected share in the Jacobian columns' products, per
        pixel, in units of the noise model's variance (the level along z included):
        ``b'(z) Q b'(z)^T`` for d/dz (Q, :attr:`noise_gram`), and the model's noise
        q(z) (:meth:`model_noise`) times the noise's gradient-to-value variance ratios
        (cu, cv) for d/du and d/dv. The spin column's noise is
        ``-(v - cv) n_u + (u - cu) n_v`` on its pixels (``spin_arms``): its share is q
        times the pixels' mean of ``cu (v - cv)^2 + cv (u - cu)^2`` there (zero elsewhere),
        and it shares ``-cu mean(v - cv)`` with d/du's, ``cv mean(u - cu)`` with d/dv's
        (z's noise is uncorrelated with the central differences', which are odd). ``keep``
        (P,) bool: the means over those pixels only (the box's part on the frame)."""
        zc = self.clamp(z)
        b1 = self.basis.values(zc, 1)[0]
        h = self.model_noise(zc)
        cu, cv = self.gradient_noise
        N = np.diag([float(b1 @ self.noise_gram @ b1), h * cu, h * cv, 0.0][:self.n_params])
        if self.coef_dphi is not None:
            du, dv = self.spin_arms if keep is None else self.spin_arms[:, keep]
            N[3, 3] = h * float(np.mean(cu * dv ** 2 + cv * du ** 2))
            N[1, 3] = N[3, 1] = -h * cu * float(np.mean(dv))
            N[2, 3] = N[3, 2] = h * cv * float(np.mean(du))
        return N

    def noise_level(self, z: float, derivative: int = 0) -> float:
        """rho(z): a frame's noise variance at z over the noise model's (or d rho / dz), from
        the scan's residuals.

        A transparent object's Monte Carlo noise, and its intensities, change through
        focus, and so does this level (on the tilted gear's rendered scan by 1.5x end to
        end over the box): taken at the scan's mean it would misstate every standard error
        by up to that factor."""
        return float(self.level_basis.values(self.clamp(z), derivative)[0] @ self.level_coef)

    def model_noise(self, z: float, derivative: int = 0) -> float:
        """q(z) = b(z) Q b(z)^T: the model image's noise variance at z over the noise model's
        (or dq/dz). The cost subtracts its expected share ``P q(z)``: an interpolating model
        is less noisy between the scan's positions than at them, and a raw squared
        difference would pull every estimate towards the midpoints by the slope of that
        share, which over a box of 10^5 pixels is ten times the estimates' noise; a share
        taken as ``h(z)`` times one level would leave that slope wrong where the level
        changes."""
        zc = self.clamp(z)
        b = self.basis.values(zc)[0]
        if derivative == 0:
            return float(b @ self.noise_gram @ b)
        return float(2 * self.basis.values(zc, 1)[0] @ self.noise_gram @ b)


def _knots(z: np.ndarray, knot_step: float | None) -> UniformCubicBasis:
    lo, hi = float(z.min()), float(z.max())
    if not hi > lo:
        raise ValueError(f"stage_z spans no range (all {lo!r}): a reference stack needs a scan")
    if knot_step is None:
        u = np.unique(np.round(z, 6))
        knot_step = float(np.median(np.diff(u)))
    if not (np.isfinite(knot_step) and knot_step > 0):
        raise ValueError(f"knot_step must be finite and > 0, got {knot_step!r}")
    n = max(1, int(round((hi - lo) / knot_step)))
    return UniformCubicBasis(z0=lo, h=(hi - lo) / n, n=n)


def _variance(noise: tuple, intensity: np.ndarray) -> np.ndarray:
    """The noise variance (DN^2) ``a + b * I`` of a pixel at mean intensity I (DN)."""
    a, b = noise
    return np.maximum(a + b * np.maximum(intensity, 0.0), 1e-12)


def _noise_model(fitted: np.ndarray, resid: np.ndarray, shrink: float,
                 max_samples: int = 2_000_000) -> tuple:
    """(a, b) of ``var = a + b * I`` from the fit's residuals at their fitted intensities.

    Every (frame, pixel) sample counts at its own fitted intensity I (an object's
    rim flips contrast through focus: a pixel's mean over the scan says little
    of its intensity in one frame). ``resid**2 / shrink`` estimates the variance
    (``shrink`` = dof / N, the residuals' share of the noise). The fitted
    intensities are noisy themselves (variance ``(1 - shrink) var``), which
    would flatten an ordinary regression's slope (errors in variables): the
    slope is ``cov(I, r^2) / (var(I) - mean noise variance of I)``. Samples
    above 25 times the median squared residual (a misfit edge, not noise) are
    left out.
    """
    x, y = fitted.ravel(), resid.ravel() ** 2 / shrink
    if x.size > max_samples:                       # a deterministic, even subsample
        step = int(np.ceil(x.size / max_samples))
        x, y = x[::step], y[::step]
    keep = y < 25 * np.median(y) / 0.45494
    x, y = x[keep], y[keep]
    vx = x.var() - (1 - shrink) * y.mean()
    if vx <= 0.05 * x.var():                       # no intensity range beyond the noise
        return float(y.mean()), 0.0
    b = float(np.mean((x - x.mean()) * (y - y.mean())) / vx)
    a = float(y.mean() - b * x.mean())
    if b < 0 or a + b * x.min() <= 0:              # no shot-noise slope in these data
        return float(y.mean()), 0.0
    return a, b


def _noise_level(basis: UniformCubicBasis, z: np.ndarray, share: np.ndarray,
                 ok: np.ndarray) -> tuple[UniformCubicBasis, np.ndarray]:
    """(basis, coef) of the noise level along z: a least-squares cubic spline through the
    residual images' levels ``share[ok]`` at ``z[ok]``, knots four times ``basis``'s apart
    (the level changes slowly; each position's two residuals give one sample of it),
    held above a tenth of its mean."""
    lo, hi = basis.domain
    n = max(1, basis.n // 4)
    level = UniformCubicBasis(z0=lo, h=(hi - lo) / n, n=n)
    try:
        coef, _ = natural_fit(level, z[ok], share[ok][:, None])
        coef = coef[:, 0]
    except ValueError:                               # too few positions: one level
        coef = np.full(level.size, float(np.mean(share[ok])))
    return level, np.maximum(coef, 0.1 * float(np.mean(share[ok])))


def build_reference(frames, stage_z, *, knot_step: float | None = None, margin_px: int = 16,
                    support_sigmas: float = 5.0, spin: bool = False,
                    centre=None) -> ReferenceStack:
    """Fit a calibration scan into a :class:`ReferenceStack`.

    Parameters
    ----------
    frames : (N, H, W) array_like
        The scan's frames (camera DN), both directions.
    stage_z : (N,) array_like
        Their logged stage positions (um).
    knot_step : float, optional
        Knot spacing of the z model (um); default the scan's step (the median
        spacing of its distinct positions), the finest the data can support.
    margin_px : int
        Pixels kept around the object's support on every side (>= 0): room for
        the defocused halo and for the shifts the matcher resamples.
    support_sigmas : float
        A pixel belongs to the support where its image's standard deviation
        over z exceeds this many standard errors of a fitted value (> 0).
    spin : bool
        Also model a rotation of the image about ``centre`` (the object's spin
        about the optical axis): a fourth matched parameter.
    centre : (u, v), optional
        The spin axis's image point in the scan (px, frame coordinates), for
        example the registered model origin; default the box's centre. Any
        point will do (a shift absorbs the difference); the axis's own point
        leaves the spin's estimate uncorrelated with the shift's.
    """
    F = np.asarray(frames, dtype=float)
    z = np.asarray(stage_z, dtype=float).ravel()
    if F.ndim != 3:
        raise ValueError(f"frames must be (N, H, W), got shape {F.shape}")
    if z.size != F.shape[0]:
        raise ValueError(f"stage_z has {z.size} entries for {F.shape[0]} frames")
    if not (np.isfinite(z).all() and np.isfinite(F).all()):
        raise ValueError("frames and stage_z must be finite")
    if int(margin_px) != margin_px or margin_px < 0:
        raise ValueError(f"margin_px must be an integer >= 0, got {margin_px!r}")
    if not (np.isfinite(support_sigmas) and support_sigmas > 0):
        raise ValueError(f"support_sigmas must be > 0, got {support_sigmas!r}")
    if centre is not None:
        centre = np.asarray(centre, dtype=float).ravel()
        if not spin:
            raise ValueError("centre is the spin's centre: give it with spin=True")
        if centre.shape != (2,) or not np.isfinite(centre).all():
            raise ValueError(f"centre must be a finite (u, v), got {centre.tolist()!r}")
    basis = _knots(z, knot_step)
    N, H, W = F.shape
    K = basis.size
    if N <= K:
        raise ValueError(f"{N} frames cannot fit {K - 2} basis functions and leave residuals: "
                         f"scan with two directions, or a coarser knot_step (now {basis.h:.3g} um)")
    B = basis.values(z)
    flat = F.reshape(N, -1)
    coef, gram_inv = natural_fit(basis, z, flat)
    resid = flat - B @ coef
    dof = N - (K - 2)
    noise = _noise_model(flat - resid, resid, dof / N)

    # support: the fitted image's spread over the scan against a fitted value's noise
    zg = np.linspace(*basis.domain, 2 * basis.n + 1)
    Bg = basis.values(zg)
    lev = np.einsum("ik,kl,il->i", Bg, gram_inv, Bg).mean()
    spread = (Bg @ coef).std(0)
    noise_sd = np.sqrt(_variance(noise, flat.mean(0)) * lev)
    mask = ndimage.binary_opening((spread > support_sigmas * noise_sd).reshape(H, W), iterations=1)
    if not mask.any():
        raise ValueError("no pixel of the scan changes with z beyond its noise: no object to match "
                         f"(support_sigmas={support_sigmas})")
    rows, cols = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    m = int(margin_px)
    box = (max(0, rows[0] - m), min(H, rows[-1] + 1 + m), max(0, cols[0] - m), min(W, cols[-1] + 1 + m))
    r0, r1, c0, c1 = box
    fbox = flat.reshape(N, H, W)[:, r0:r1, c0:c1].reshape(N, -1)
    v = _variance(noise, fbox.mean(0))
    cimg = coef.reshape(K, H, W)[:, r0:r1, c0:c1]
    du = np.gradient(cimg, axis=2)
    dv = np.gradient(cimg, axis=1)
    rbox = resid.reshape(N, H, W)[:, r0:r1, c0:c1].reshape(N, -1)
    q = (rbox ** 2 / v).mean(1)                          # per residual image, mean over pixels
    ratio = float(q.sum() / dof)
    # residual i's expected share: (1 - h_ii) of the noise; its level along z, and the
    # spread about that level
    hii = np.einsum("ik,kl,il->i", B, gram_inv, B)
    ok = (1 - hii) > 0.05                                # a position's single frame: no residual
    if not ok.any():
        raise ValueError("the scan's frames leave no residuals to measure its noise: "
                         "scan with two directions")
    level_basis, level_coef = _noise_level(basis, z, q / np.where(ok, 1 - hii, 1.0), ok)
    rho = level_basis.values(np.clip(z, *basis.domain)) @ level_coef
    smoother = gram_inv @ B.T                            # coefficients = smoother @ frames
    noise_gram = (smoother * rho) @ smoother.T
    share = q[ok] / (rho[ok] * (1 - hii[ok]))            # (a lone frame, h_ii = 1, left out)
    # the level's spline took k of the m positions' samples: their spread about it is short
    m_pos, k_lev = np.unique(np.round(z[ok], 6)).size, level_basis.size - 2
    spread_share = float(np.std(share)) * np.sqrt(m_pos / max(m_pos - k_lev, 1))
    w = 1.0 / v
    cflat = cimg.reshape(K, -1)
    du, dv = du.reshape(K, -1), dv.reshape(K, -1)
    dphi = arms = None
    support = ((spread / noise_sd) ** 2).reshape(H, W)[r0:r1, c0:c1]
    if spin:
        if centre is None:
            centre = np.array([0.5 * (c0 + c1 - 1), 0.5 * (r0 + r1 - 1)])
        vv, uu = np.mgrid[r0:r1, c0:c1].astype(float)
        # the spin's column only where the object is: elsewhere the model's gradient is its
        # noise, times an arm of up to the box's half-diagonal, and would outweigh the
        # object's own turn (any fixed column keeps the match unbiased; this one is the
        # object's)
        on = ndimage.binary_dilation(support > support_sigmas ** 2, iterations=3).ravel()
        arms = np.stack([(uu - centre[0]).ravel(), (vv - centre[1]).ravel()]) * on
        dphi = -arms[1] * du + arms[0] * dv
    cols = [cflat, du, dv] + ([] if dphi is None else [dphi])
    proj = np.stack([rbox @ (w * c).T for c in cols], axis=1)             # (N, n_params, K)
    rimg = rbox.reshape(N, r1 - r0, c1 - c0)
    r2 = float((rimg ** 2).mean())
    gnoise = (float((np.gradient(rimg, axis=2) ** 2).mean() / r2),
              float((np.gradient(rimg, axis=1) ** 2).mean() / r2))
    ref = ReferenceStack(basis=basis, box=tuple(int(x) for x in box), coef=cimg.reshape(K, -1),
                          coef_du=du, coef_dv=dv, noise=noise,
                          centre=None if centre is None else (float(centre[0]), float(centre[1])),
                          coef_dphi=dphi,
                          residuals=rbox.astype(np.float32), dof=int(dof),
                          z_range=(float(z.min()), float(z.max())), frame_shape=(H, W),
                          noise_ratio=ratio, noise_spread=spread_share,
                          gradient_noise=gnoise, weights=w, projections=proj,
                          grid_z=np.linspace(*basis.domain, basis.n + 1),
                          support=support.ravel(), spin_arms=arms,
                          level_basis=level_basis, level_coef=level_coef, noise_gram=noise_gram)
    ref.grid = basis.values(ref.grid_z) @ ref.coef
    ref.model_error = interpolation_error(ref, fbox, z)
    return ref
