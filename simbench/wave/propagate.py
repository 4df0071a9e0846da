"""Angular-spectrum propagation in a homogeneous medium, for a field with a tilted carrier.

A field E(x, y) = A(x, y) exp(2 pi i (f0 . r)) is held as its envelope A on a
periodic grid and the carrier's transverse frequency f0 (cycles / um): any
illumination direction, on the grid's frequency lattice or not, then
propagates without a jump at the grid's edge. A plane wave of transverse
frequency f travels along the axis with kz = 2 pi sqrt((n / lambda)^2 - |f|^2);
the envelope's component at f moves with kz(f + f0). Beyond n / lambda the wave
is evanescent: it decays as exp(-|kz| d) going forward, and is dropped when a
field is propagated backwards (it never reaches an objective whose NA is
below n).
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

__all__ = ["frequencies", "kz", "propagator", "propagate"]


def frequencies(shape, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """(fy, fx), broadcastable (Ny, 1) and (1, Nx), in cycles per um, in FFT order."""
    ny, nx = (int(s) for s in shape)
    if ny < 1 or nx < 1 or not dx > 0:
        raise ConfigError("grid", (shape, dx), "needs a positive shape and sample spacing")
    return np.fft.fftfreq(ny, dx)[:, None], np.fft.fftfreq(nx, dx)[None, :]


def kz(f2: np.ndarray, n: float, wavelength_um: float) -> np.ndarray:
    """Axial wavenumber (rad / um) of plane waves with squared transverse frequency ``f2``:
    real where they propagate, imaginary (positive) where they are evanescent."""
    q = (n / wavelength_um) ** 2 - np.asarray(f2, float)
    return 2.0 * np.pi * np.sqrt(q.astype(complex))


def propagator(shape, dx: float, dz: float, n: float, wavelength_um: float,
               carrier=(0.0, 0.0), dtype=np.complex64) -> np.ndarray:
    """The transfer function exp(i kz dz) on the grid's spectrum, for the envelope of a field
    whose carrier has transverse frequency ``carrier`` = (fx0, fy0).

    Forward (dz >= 0) evanescent waves decay; backward (dz < 0) they are set to zero.
    """
    fy, fx = frequencies(shape, dx)
    f2 = (fx + carrier[0]) ** 2 + (fy + carrier[1]) ** 2
    k = kz(f2, n, wavelength_um)
    h = np.exp(1j * k * dz)
    if dz < 0:
        h = np.where(np.imag(k) > 0, 0.0, h)
    return h.astype(dtype)


def propagate(envelope: np.ndarray, dx: float, dz: float, n: float, wavelength_um: float,
              carrier=(0.0, 0.0)) -> np.ndarray:
    """The envelope after a distance ``dz`` (um) of medium ``n`` (:func:`propagator`)."""
    from scipy import fft
    a = np.asarray(envelope)
    h = propagator(a.shape, dx, dz, n, wavelength_um, carrier, dtype=np.result_type(a, np.complex64))
    return fft.ifft2(fft.fft2(a) * h)
