"""The z model's own error between the scan's positions, measured on the scan itself.

An interpolating spline through the scan is exact at the scan's positions and
off in between by an amount that grows with the step and with how fast the
image changes with z (near a face's focus). No noise model sees that error,
and where the image carries little depth information (between the faces'
foci) a small misfit moves the estimate by many standard errors. The scan
measures it: a spline through every second position predicts the skipped
ones (the error at twice the step, at its midpoints), one through every
fourth the error at four times the step. Their ratio is the error's growth
with the step, measured rather than assumed (a smooth image gives 16, the
h^4 of cubic interpolation; an under-resolved one less), and brings the
twice-the-step error down to the scan's own step. Each prediction error,
an image, becomes an error of (z, du, dv) through the matcher's
linearisation; the part the frames' noise explains is removed.

:func:`interpolation_error` returns that error's variance at the scan's
midpoints; :func:`model_error_variance` spreads it over z (zero at the
scan's positions, full at the midpoints between them).
"""
from __future__ import annotations

import numpy as np

from .basis import UniformCubicBasis, natural_fit
from .covariance import information, linearisation, noise_covariance

__all__ = ["interpolation_error", "model_error_variance"]


def _skip_errors(ref, u, Y, counts, step):
    """(z, delta (M, n), noise variance (M, n)) of a natural spline through every
    ``step``-th position predicting the others, as errors of (z, du, dv)."""
    n = (len(u) - 1) // step
    if n < 2:
        return np.zeros(0), np.zeros((0, ref.n_params)), np.zeros((0, ref.n_params))
    keep = np.arange(0, n * step + 1, step)
    basis = UniformCubicBasis(z0=float(u[0]), h=float(u[keep[1]] - u[0]), n=n)
    coef, G = natural_fit(basis, u[keep], Y[keep])       # G: per unit noise of a kept mean
    skip = np.setdiff1d(np.arange(keep[-1] + 1), keep)
    zs, ds, vs = [], [], []
    for j in skip:
        b = basis.values(u[j])[0]
        E = Y[j] - b @ coef
        _, J, w = linearisation(ref, u[j])
        A = information(ref, u[j], J, w)
        d = np.linalg.solve(A, J.T @ (w * E))
        # the noise in E: the skipped mean's (1 / count) and the prediction's (b G b / count)
        f = 1.0 / counts[j] + float(b @ G @ b) / np.mean(counts[keep])
        zs.append(u[j]), ds.append(d), vs.append(np.diag(noise_covariance(ref, u[j], A, model=False)) * f)
    return np.array(zs), np.array(ds), np.array(vs)


def interpolation_error(ref, frames_box: np.ndarray, stage_z: np.ndarray) -> dict:
    """The z model's error at the scan's midpoints, as a variance of (z, du, dv[, phi]).

    Parameters
    ----------
    ref : ReferenceStack
        The fitted reference (its linearisation and noise covariance are used).
    frames_box : (N, P) ndarray
        The scan's frames on the reference's box.
    stage_z : (N,) ndarray
        Their stage positions.

    Returns
    -------
    dict
        ``z`` (M,) the midpoints between the scan's positions, ``variance``
        (M, n) the model error's variance there (um^2, px^2, px^2[, rad^2]),
        ``growth`` (n,) the measured error ratio between four and two times the step (the
        scaling used, clipped to [2, 16]).
    """
    zr = np.round(np.asarray(stage_z, dtype=float), 6)
    u = np.unique(zr)
    Y = np.stack([frames_box[zr == v].mean(0) for v in u])
    counts = np.array([(zr == v).sum() for v in u], dtype=float)
    z2, d2, v2 = _skip_errors(ref, u, Y, counts, 2)
    z4, d4, v4 = _skip_errors(ref, u, Y, counts, 4)
    s2 = np.clip(d2 ** 2 - v2, 0, None)
    s4 = np.clip(d4 ** 2 - v4, 0, None)
    growth = np.full(ref.n_params, 16.0)
    if len(s2) and len(s4):
        m2, m4 = s2.mean(0), s4.mean(0)
        ok = m2 > 0
        growth[ok] = np.sqrt(m4[ok] / m2[ok])
    growth = np.clip(growth, 2.0, 16.0)
    # a position skipped at twice the step sits at a midpoint of that step; at the scan's
    # own step its error shrinks by the growth and spreads over the neighbouring intervals
    mids = 0.5 * (u[:-1] + u[1:])
    var = np.zeros((len(mids), ref.n_params))
    if len(z2):
        for k in range(ref.n_params):
            var[:, k] = np.interp(mids, z2, s2[:, k] / growth[k] ** 2)
    return {"z": mids, "variance": var, "growth": growth}


def model_error_variance(table: dict, z: float) -> np.ndarray:
    """(n,) the model error's variance at z: the nearest midpoint's, times (4 t (1 - t))^2
    with t the fractional place between the two scan positions around z (0 at them)."""
    mids = table["z"]
    if len(mids) == 0:
        return np.zeros(np.shape(table["variance"])[-1])
    half = 0.5 * (mids[1] - mids[0]) if len(mids) > 1 else 1.0
    k = int(np.clip(np.searchsorted(mids, z), 0, len(mids) - 1))
    if k > 0 and abs(mids[k - 1] - z) < abs(mids[k] - z):
        k -= 1
    t = np.clip((z - (mids[k] - half)) / (2 * half), 0.0, 1.0)
    return table["variance"][k] * (4 * t * (1 - t)) ** 2
