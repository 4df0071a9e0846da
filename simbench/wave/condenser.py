"""Koehler illumination: the condenser's cone as an incoherent sum of plane waves.

Each point of the condenser's aperture sends a plane wave through the sample;
points of the aperture are mutually incoherent, so the image is the sum of
the intensities of those waves' images. A ray camera's projected-solid-angle
measure is uniform in the transverse frequency f = n sin(theta) / lambda, so
the waves fill the disk |f| <= NA_c / lambda with equal weights.
"""
from __future__ import annotations

import math

import numpy as np

from scenes.errors import ConfigError

__all__ = ["condenser_carriers", "tilted_carriers"]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def condenser_carriers(na_condenser: float, wavelength_um: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` transverse frequencies (M, 2) = (fx, fy) in cycles / um filling the condenser
    disk, and their weights (M,), summing to 1.

    A sunflower (Vogel) lattice: point k at radius R sqrt((k + 1/2) / M) and angle k times
    the golden angle, each the centre of an equal share of the disk's area. It has no
    preferred direction and no lattice period, so the spurious mutual coherence that a
    finite set of directions leaves is spread rather than piled at one distance.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ConfigError("illumination.count", count, "must be an integer >= 1")
    if not 0 < na_condenser:
        raise ConfigError("optics.na_condenser", na_condenser, "must be > 0")
    R = na_condenser / wavelength_um
    k = np.arange(int(count))
    r = R * np.sqrt((k + 0.5) / count)
    a = k * _GOLDEN
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1), np.full(int(count), 1.0 / count)


def tilted_carriers(carriers: np.ndarray, weights: np.ndarray, axis, n_medium: float,
                    wavelength_um: float) -> tuple[np.ndarray, np.ndarray]:
    """The plane waves of the cone of :func:`condenser_carriers` turned as a whole towards
    ``axis`` (a unit vector from the sample towards the condenser,
    :meth:`scenes.faults.CondenserFaults.axis`): a tilted condenser.

    Each wave's direction towards the condenser, u = (-lambda f / n, sqrt(1 - ...)) (the
    light travels the other way), turns by the rotation about z x axis that takes z to
    ``axis``; the new carrier is -n u'_xy / lambda. A turn keeps solid angle, not the
    projected solid angle the pupil's measure counts, so each weight scales by
    u'_z / u_z; they are normalised to 1 again (the exposure is set on the true background).
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    s = -np.asarray(carriers, dtype=float) * wavelength_um / n_medium
    u = np.c_[s, np.sqrt(1.0 - (s ** 2).sum(1))]
    k = np.cross([0.0, 0.0, 1.0], a)
    sin_t, cos_t = float(np.linalg.norm(k)), float(a[2])
    if sin_t < 1e-15:
        return np.asarray(carriers, dtype=float), np.asarray(weights, dtype=float)
    k = k / sin_t
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = np.eye(3) + sin_t * K + (1.0 - cos_t) * K @ K
    v = u @ R.T
    if np.any(v[:, 2] <= 0.0):
        raise ConfigError("faults.condenser.tilt_deg", float(np.degrees(np.arccos(cos_t))),
                          "turns part of the condenser's cone beyond 90 deg")
    w = np.asarray(weights, dtype=float) * v[:, 2] / u[:, 2]
    return -n_medium * v[:, :2] / wavelength_um, w / w.sum()
