"""The linearised match at a depth, and the noise covariance it gives (a sandwich estimate).

At stage z the model image is ``m = M(z)`` and the Jacobian of the residual
(frame minus model) with respect to (z, du, dv) is ``[-dM/dz, dM/du, dM/dv]``
(inverse-compositional: the shift's derivative is the model's own gradient,
so it does not depend on the frame), and with spin ``dM/dphi``, the
gradient's component along the rotation about the reference's centre. The
shift here is in the reference's own axes; the matcher turns it into the
frame's by the spin (:func:`estimators.stack.match.refine`). The weighted normal matrix
``A = J^T W J`` and the scan's residual images ``r_i`` give the covariance of
(z, du, dv) that the frame noise causes::

    cov(z) = A^-1 (sum_i g_i g_i^T / dof) A^-1 (rho(z) + q(z)) / rho_mean,
    g_i = J^T W r_i

The residuals carry the noise's spatial correlation, which a white-noise
``A^-1`` would miss, at the scan's mean level ``rho_mean``; ``rho(z)`` is
the noise's level at z, ``q(z)`` the model's own noise there
(:meth:`ReferenceStack.noise_level`, :meth:`ReferenceStack.model_noise`). Nothing here depends on the frame: the
weights are fixed (the noise at each pixel's mean intensity over the scan),
so the reference stores the residuals' projections on the coefficient images
once and the covariance at any z costs a few small products.
"""
from __future__ import annotations

import numpy as np

__all__ = ["linearisation", "information", "noise_covariance"]


def linearisation(ref, z: float, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, J, w) at z (clamped to the domain): model image (P,), Jacobian (P, n_params),
    weights (P,), zero where ``mask`` (P,) bool is False (box pixels off the frame)."""
    zc = ref.clamp(z)
    m = ref.image(zc)
    J = np.stack([-ref.image(zc, 1)] + [ref.image(zc, of=c) for c in ref.spatial], axis=1)
    return m, J, ref.weights if mask is None else ref.weights * mask


def information(ref, z: float, J: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The normal matrix ``J^T W J`` less the model noise's expected part.

    The model's derivatives carry its noise: the interpolating spline's
    z-derivative and the central differences along u and v amplify it, and
    over a box that is mostly background that noise outweighs the object's
    own gradients in ``J^T W J``. Left in, it overstates the information (the
    steps come out short, the standard errors small). Its expectation is
    ``P`` times :meth:`ReferenceStack.jacobian_noise`, P the pixels weighted
    (those of the box on the frame).
    """
    keep = w > 0
    P = int(np.count_nonzero(keep))
    return J.T @ (J * w[:, None]) - P * ref.jacobian_noise(
        z, None if P == w.size else keep)


def noise_covariance(ref, z: float, A: np.ndarray | None = None,
                     w: np.ndarray | None = None, model: bool = True) -> np.ndarray:
    """The (n, n) covariance of (z, du, dv[, phi]) from frame and model noise at z
    (``model=False``: the frame's noise alone).

    ``g_i = J^T W r_i`` comes from the reference's projections (four basis
    functions' columns at z), so no pass over the pixels is needed; ``A``
    (:func:`information`) is computed if not given. Weights ``w`` with zeros
    (box pixels off the frame) take the residual images through the masked
    Jacobian directly: one pass over the scan's residuals.
    """
    zc = ref.clamp(z)
    masked = w is not None and np.count_nonzero(w) < w.size
    if A is None or masked:
        _, J, w0 = linearisation(ref, zc)
        w = w0 if w is None else w
        if A is None:
            A = information(ref, zc, J, w)
    if masked:
        G = (ref.residuals * w.astype(np.float32)) @ J.astype(np.float32)
        G = G.astype(float)
    else:
        j, b = ref.basis.local(zc)
        _, b1 = ref.basis.local(zc, 1)
        P = ref.projections[:, :, j:j + 4]
        G = np.concatenate([-(P[:, :1] @ b1), P[:, 1:] @ b], axis=1)            # (N, n)
    Ainv = np.linalg.pinv(A)
    # the residuals hold the scan's mean level: brought to the frame's level at z plus the
    # model's own noise there
    level = (ref.noise_level(zc) + (ref.model_noise(zc) if model else 0.0)) / ref.noise_ratio
    return Ainv @ (G.T @ G / ref.dof) @ Ainv * level
