"""The linearised match at a depth, and the noise covariance it gives (a sandwich estimate).

At stage z the model image is ``m = M(z)`` and the Jacobian of the residual
(frame minus model) with respect to (z, du, dv) is ``[-dM/dz, dM/du, dM/dv]``
(inverse-compositional: the shift's derivative is the model's own gradient,
so it does not depend on the frame). The weighted normal matrix
``A = J^T W J`` and the scan's residual images ``r_i`` give the covariance of
(z, du, dv) that the frame noise causes::

    cov(z) = A^-1 (sum_i g_i g_i^T / dof) A^-1 (1 + h(z)),   g_i = J^T W r_i

The residuals carry the noise's spatial correlation, which a white-noise
``A^-1`` would miss; ``1 + h(z)`` adds the model's own noise (h, the
leverage of a fitted value). Nothing here depends on the frame: the
weights are fixed (the noise at each pixel's mean intensity over the scan),
so the reference stores the residuals' projections on the coefficient images
once and the covariance at any z costs a few small products.
"""
from __future__ import annotations

import numpy as np

__all__ = ["linearisation", "information", "noise_covariance"]


def linearisation(ref, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, J, w) at z (clamped to the domain): model image (P,), Jacobian (P, 3), weights (P,)."""
    zc = ref.clamp(z)
    m = ref.image(zc)
    J = np.stack([-ref.image(zc, 1), ref.image(zc, of="coef_du"), ref.image(zc, of="coef_dv")], axis=1)
    return m, J, ref.weights


def information(ref, z: float, J: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The normal matrix ``J^T W J`` less the model noise's expected part.

    The model's derivatives carry its noise: the interpolating spline's
    z-derivative and the central differences along u and v amplify it, and
    over a box that is mostly background that noise outweighs the object's
    own gradients in ``J^T W J``. Left in, it overstates the information (the
    steps come out short, the standard errors small). Its expectation is
    ``P rho`` times :meth:`ReferenceStack.jacobian_noise` on the diagonal
    (the columns' noises are uncorrelated: central differences are odd).
    """
    A = J.T @ (J * w[:, None])
    A[np.diag_indices(3)] -= w.size * ref.noise_ratio * ref.jacobian_noise(z)
    return A


def noise_covariance(ref, z: float, A: np.ndarray | None = None) -> np.ndarray:
    """The (3, 3) covariance of (z, du, dv) from frame and model noise at z.

    ``g_i = J^T W r_i`` comes from the reference's projections (four basis
    functions' columns at z), so no pass over the pixels is needed; ``A``
    (:func:`information`) is computed if not given.
    """
    zc = ref.clamp(z)
    if A is None:
        _, J, w = linearisation(ref, zc)
        A = information(ref, zc, J, w)
    j, b = ref.basis.local(zc)
    _, b1 = ref.basis.local(zc, 1)
    P = ref.projections[:, :, j:j + 4]
    G = np.stack([-(P[:, 0] @ b1), P[:, 1] @ b, P[:, 2] @ b], axis=1)        # (N, 3)
    Ainv = np.linalg.pinv(A)
    return Ainv @ (G.T @ G / ref.dof) @ Ainv * (1.0 + ref.leverage(zc))
