"""The field through the object (split-step beam propagation) and its image (the objective).

Light travels from the condenser towards the objective. The object is a stack
of slices of thickness dz, each a phase screen exp(i k0 dn dz), dn = n - n_medium
averaged over the slice, between exact angular-spectrum propagations in the
medium: half a slice, screen, a slice, screen, ..., half a slice (the
symmetric split, second order in dz). The field that leaves the last slice
(the exit plane: the slide's top face, or below a floating object) is imaged
by an ideal telecentric objective: its pupil passes the transverse
frequencies up to NA / lambda, and the plane in focus is reached by
propagating the exit field by the distance from the exit plane to it (in the
glass below it; backwards, in the medium, for a focal plane inside the
object: the objective images the virtual field that the medium would carry).
Each illumination direction gives a coherent image; Koehler illumination is
their weighted incoherent sum (:mod:`.condenser`), integrated over each pixel.
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

from .propagate import frequencies, propagator

__all__ = ["screens", "exit_spectrum", "coherent_images", "pixel_integrate"]


def screens(dn: np.ndarray, dz: float, wavelength_um: float) -> np.ndarray:
    """Transmission of each slice, exp(i 2 pi dn dz / lambda), (S, Ny, Nx) complex64."""
    return np.exp(1j * (2.0 * np.pi * float(dz) / wavelength_um) * np.asarray(dn, np.float32)).astype(np.complex64)


def exit_spectrum(trans: np.ndarray, dx: float, dz: float, n_medium: float, wavelength_um: float,
                  carrier=(0.0, 0.0)) -> np.ndarray:
    """The spectrum (``fft2``) of the exit field's envelope for a unit plane wave of
    transverse frequency ``carrier`` entering the top of the first slice of ``trans``
    (:func:`screens`, ordered along the light's travel).

    Its inverse FFT is the envelope itself (numpy's normalisation): an empty slice stack
    gives 1 everywhere, up to a phase.
    """
    from scipy import fft
    trans = np.asarray(trans)
    if trans.ndim != 3 or len(trans) < 1:
        raise ConfigError("slices", trans.shape, "must be a non-empty (S, Ny, Nx) stack")
    shape = trans.shape[1:]
    full = propagator(shape, dx, dz, n_medium, wavelength_um, carrier)
    half = propagator(shape, dx, 0.5 * dz, n_medium, wavelength_um, carrier)
    a = np.ones(shape, np.complex64)          # the first half slice: a phase only, dropped
    spec = None
    for j in range(len(trans)):
        if spec is not None:
            a = fft.ifft2(spec, workers=-1)
        spec = fft.fft2(a * trans[j], workers=-1)
        spec *= half if j == len(trans) - 1 else full
    return spec


def coherent_images(spec: np.ndarray, dx: float, deltas, n_after, n_medium: float, na: float,
                    wavelength_um: float, carrier=(0.0, 0.0), crop=None, out=None,
                    weight: float = 1.0) -> np.ndarray:
    """Intensity images (len(deltas), ...) of one illumination direction.

    Parameters
    ----------
    spec : (Ny, Nx) complex
        The exit field's envelope spectrum (:func:`exit_spectrum`).
    deltas : sequence of float
        Distance of each focal plane below the exit plane, along the light's travel (um):
        > 0 in the medium below it (``n_after``: the slide's glass, or the medium), < 0
        inside the object's region (propagated backwards in ``n_medium``).
    na : float
        The objective's numerical aperture: the pupil passes |f| <= na / lambda.
    crop : tuple of slices, optional
        The part of the grid to return (the camera's field).
    out : (len(deltas), ...) float array, optional
        Add ``weight`` times the images to it, in place, and return it (an incoherent sum
        over directions without a stack per direction).
    """
    from scipy import fft
    from .propagate import kz
    shape = spec.shape
    fy, fx = frequencies(shape, dx)
    f2 = (fx + carrier[0]) ** 2 + (fy + carrier[1]) ** 2
    pupil = np.flatnonzero((f2 <= (na / wavelength_um) ** 2).ravel())
    band = np.asarray(spec).ravel()[pupil].astype(np.complex64)
    f2p = np.broadcast_to(f2, shape).ravel()[pupil]
    # only the pupil's frequencies propagate to the camera: the transfer function is needed there
    # alone (about a tenth of the grid at NA 1.25 and 0.074 um samples)
    k_in, k_out = kz(f2p, n_medium, wavelength_um), kz(f2p, n_after, wavelength_um)
    full = np.zeros(shape[0] * shape[1], np.complex64)
    stack = []
    for i, d in enumerate(np.asarray(deltas, float)):
        k = k_out if d >= 0 else k_in
        h = np.exp(1j * k * d)
        if d < 0:
            h = np.where(np.imag(k) > 0, 0.0, h)     # backwards: evanescent waves dropped
        full[pupil] = band * h.astype(np.complex64)
        a = fft.ifft2(full.reshape(shape), workers=-1, overwrite_x=False)
        img = a.real ** 2 + a.imag ** 2
        img = img if crop is None else img[crop]
        if out is not None:
            out[i] += weight * img
        else:
            stack.append(img.astype(np.float32))
    return out if out is not None else np.stack(stack)


def pixel_integrate(images: np.ndarray, dx: float) -> np.ndarray:
    """Each image's intensity integrated over its pixels (square, of side ``dx``): the
    sampled intensity convolved with the pixel's box, exactly, as a product of its spectrum
    with sinc(fx dx) sinc(fy dx). (..., Ny, Nx), periodic."""
    from scipy import fft
    a = np.asarray(images, np.float64)
    fy, fx = frequencies(a.shape[-2:], dx)
    h = np.sinc(fx * dx) * np.sinc(fy * dx)
    return fft.ifft2(fft.fft2(a, axes=(-2, -1), workers=-1) * h, axes=(-2, -1), workers=-1).real
