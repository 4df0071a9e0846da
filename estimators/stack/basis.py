"""A uniform cubic B-spline basis in z: the reference stack's interpolation model.

The stack's image at stage z is ``M(z) = b(z) @ C``: ``C`` holds one coefficient
image per basis function, ``b(z)`` the K basis values at z. A cubic B-spline
is twice continuously differentiable, so the matching cost is smooth in z and
its curvature (for the standard error) is defined everywhere, not only at the
scan's entries. Knots are uniform: ``z0 + h * j``; on ``[z0, z0 + n h]`` the
``K = n + 3`` functions sum to one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space

__all__ = ["UniformCubicBasis", "natural_fit"]


@dataclass(frozen=True)
class UniformCubicBasis:
    """Cubic B-splines on the knots ``z0 + h j``, covering ``[z0, z0 + n h]``.

    Attributes
    ----------
    z0 : float
        Start of the domain (um).
    h : float
        Knot spacing (um), > 0.
    n : int
        Number of knot intervals, >= 1; the basis has ``n + 3`` functions.
    """

    z0: float
    h: float
    n: int

    def __post_init__(self):
        if not (np.isfinite(self.h) and self.h > 0):
            raise ValueError(f"h must be finite and > 0, got {self.h!r}")
        if int(self.n) != self.n or self.n < 1:
            raise ValueError(f"n must be an integer >= 1, got {self.n!r}")

    @property
    def size(self) -> int:
        """Number of basis functions, K = n + 3."""
        return int(self.n) + 3

    @property
    def domain(self) -> tuple[float, float]:
        return float(self.z0), float(self.z0 + self.h * self.n)

    def local(self, z: float, derivative: int = 0) -> tuple[int, np.ndarray]:
        """(j, w): at one z only functions j..j+3 are non-zero, with weights w (4,).

        ``values(z)[0, j:j + 4] == w``: what a per-frame evaluation needs, four
        coefficient rows instead of K.
        """
        B = self.values(float(z), derivative)[0]
        s = (float(z) - self.z0) / self.h
        j = int(np.clip(np.floor(s), 0, self.n - 1))
        return j, B[j:j + 4]

    def values(self, z, derivative: int = 0) -> np.ndarray:
        """The (len(z), K) matrix of the basis (or its 1st/2nd derivative) at z.

        z outside the domain is clamped to its ends' polynomial pieces
        (extrapolated), so a caller decides itself what is out of range.
        """
        if derivative not in (0, 1, 2):
            raise ValueError(f"derivative must be 0, 1 or 2, got {derivative!r}")
        z = np.atleast_1d(np.asarray(z, dtype=float))
        s = (z - self.z0) / self.h
        j = np.clip(np.floor(s), 0, self.n - 1).astype(int)
        u = s - j
        if derivative == 0:
            w = np.stack([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4,
                          -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], axis=1) / 6.0
        elif derivative == 1:
            w = np.stack([-3 * (1 - u) ** 2, 9 * u ** 2 - 12 * u,
                          -9 * u ** 2 + 6 * u + 3, 3 * u ** 2], axis=1) / (6.0 * self.h)
        else:
            w = np.stack([6 * (1 - u), 18 * u - 12, -18 * u + 6, 6 * u], axis=1) / (6.0 * self.h ** 2)
        B = np.zeros((z.size, self.size))
        rows = np.arange(z.size)[:, None]
        B[rows, j[:, None] + np.arange(4)] = w
        return B


def natural_fit(basis: UniformCubicBasis, z, Y) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares coefficients of ``Y`` (N, P) against z under natural end conditions.

    With knots at the scan's positions the K = n + 3 functions meet n + 1
    distinct positions; requiring no curvature at the domain's two ends makes
    the fit well posed (the natural spline through the scan). Returns
    ``(coef (K, P), G (K, K))``, G the coefficients' covariance per unit
    noise of an entry of Y, so that a fitted value's variance at z is
    ``noise * b(z) G b(z)^T``. Raises ValueError where the positions cannot
    determine the coefficients.
    """
    Z = null_space(basis.values(list(basis.domain), 2))
    Be = basis.values(z) @ Z
    if np.linalg.matrix_rank(Be) < Be.shape[1]:
        raise ValueError(f"the scan's {np.unique(np.round(np.asarray(z, float), 6)).size} distinct "
                         f"positions cannot determine a z model with knots {basis.h:.3g} um apart: "
                         "a coarser knot_step")
    Ginv = np.linalg.inv(Be.T @ Be)
    return Z @ (Ginv @ (Be.T @ Y)), Z @ Ginv @ Z.T
