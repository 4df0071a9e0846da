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

__all__ = ["condenser_carriers"]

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
