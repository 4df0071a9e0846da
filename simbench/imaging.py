"""Image formation after the ray tracer: diffraction PSF and the camera.

The ray model has no diffraction. :func:`airy_psf` is the incoherent Airy
PSF of the objective, I(r) = [2 J1(v) / v]^2 with v = 2 pi NA r / lambda,
sampled on the pixel grid (each pixel integrated by supersampling) and
normalised to unit sum; :func:`apply_psf` convolves the radiance with it.
This treats the brightfield image as incoherent, an approximation of the
partially coherent imaging of a real microscope (coherence parameter
NA_c / NA_obj ~ 0.3 here): it sets the resolution limit, not the fringes.

:func:`camera_model` turns radiance into digital numbers: radiance relative to
the unobstructed background times the background's photo-electrons, Poisson
shot noise, Gaussian read noise, full-well clipping, gain, quantisation to
the bit depth; and where a scenario's camera faults ask, hot pixels' dark
signal, row noise and a drifting gain. Randomness comes from an explicit ``numpy.random.Generator``.
"""
from __future__ import annotations

import numpy as np
from scipy import signal, special

__all__ = ["airy_psf", "apply_psf", "camera_model", "background_radiance",
           "fresnel_transmittance"]


def airy_psf(na: float, wavelength_um: float, um_per_px: float, rings: int = 4,
             supersample: int = 5) -> np.ndarray:
    """Pixel-integrated incoherent Airy PSF, (2r+1, 2r+1), unit sum.

    The kernel extends to the ``rings``-th dark ring (first zero at
    0.61 lambda / NA).
    """
    if na <= 0 or wavelength_um <= 0 or um_per_px <= 0:
        raise ValueError(f"airy_psf: na={na}, wavelength_um={wavelength_um}, um_per_px={um_per_px} "
                         "must all be > 0")
    zeros = special.jn_zeros(1, rings)
    r_max_um = zeros[-1] * wavelength_um / (2 * np.pi * na)
    r = int(np.ceil(r_max_um / um_per_px))
    n = 2 * r + 1
    s = supersample
    g = (np.arange(n * s) - (n * s - 1) / 2.0) / s * um_per_px
    X, Y = np.meshgrid(g, g)
    v = 2 * np.pi * na * np.hypot(X, Y) / wavelength_um
    with np.errstate(invalid="ignore", divide="ignore"):
        I = np.where(v > 1e-9, (2 * special.j1(v) / v) ** 2, 1.0)
    I[np.hypot(X, Y) > r_max_um] = 0.0
    k = I.reshape(n, s, n, s).sum(axis=(1, 3))
    return k / k.sum()


def apply_psf(image: np.ndarray, psf: np.ndarray) -> np.ndarray:
    """Convolve with ``psf``; borders are extended by reflection."""
    r = psf.shape[0] // 2
    padded = np.pad(np.asarray(image, dtype=np.float64), r, mode="reflect")
    out = signal.fftconvolve(padded, psf, mode="same")[r:-r, r:-r]
    return out.astype(np.float32)


def fresnel_transmittance(cos_i: np.ndarray, n1: float, n2: float) -> np.ndarray:
    """Unpolarised Fresnel power transmittance from index n1 into n2."""
    cos_i = np.clip(np.asarray(cos_i, dtype=float), 0.0, 1.0)
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i ** 2)
    tir = sin_t2 >= 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin_t2, 0.0, 1.0))
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n2 * cos_i - n1 * cos_t) / (n2 * cos_i + n1 * cos_t)
    T = 1.0 - 0.5 * (rs ** 2 + rp ** 2)
    return np.where(tir, 0.0, T)


def background_radiance(optics, substrate: bool, emitter_radiance: float = 1.0,
                        n_quad: int = 4000, cone_tilt_deg: float = 0.0) -> float:
    """Analytic mean radiance of an unobstructed pixel, as the renderer sees it.

    A pupil sample rho (uniform over the NA disk, rho = n_medium sin of the
    ray's angle in the medium) is lit when its direction lies in the
    condenser's cone: half-angle asin(NA_c / n_medium) about an axis tilted
    by ``cone_tilt_deg`` from the optical axis (0: the aligned condenser,
    lit exactly for rho < NA_c). With a substrate the ray crosses the
    glass/medium interface: it is transmitted with the Fresnel
    transmittance T(rho), and the transported radiance is scaled by
    (n_glass / n_medium)^2 (radiance / n^2 is invariant; Mitsuba's
    dielectric applies that factor). So

        L_bg = L_e (n_g/n_m)^2 int T(rho) s(rho) 2 rho drho / NA^2

    with s(rho) the lit share of the pupil's circle of radius rho: on axis 1
    below NA_c and 0 above; tilted by t, the directions (rho / n cos phi,
    rho / n sin phi, c) with c = sqrt(1 - rho^2 / n^2) are lit where
    cos(phi) >= (cos(theta_c) - c cos t) / (rho / n sin t), so s =
    arccos of that (clipped to [-1, 1]) / pi. Without a substrate T = 1 and
    (n_g / n_m)^2 goes: L_e (NA_c / NA)^2 on axis. The cone must lie inside
    the pupil: n sin(t + theta_c) <= NA.
    """
    na, nac = optics.na_objective, optics.na_condenser
    nm = optics.n_medium
    tilt = np.radians(float(cone_tilt_deg))
    theta_c = np.arcsin(nac / nm)
    if nm * np.sin(min(tilt + theta_c, np.pi / 2)) > na * (1 + 1e-12):
        raise ValueError(f"cone_tilt_deg = {cone_tilt_deg}: the condenser's cone (NA {nac}) "
                         f"leaves the objective's pupil (NA {na})")
    if tilt == 0.0:
        if not substrate:
            return emitter_radiance * (nac / na) ** 2
        rho = (np.arange(n_quad) + 0.5) / n_quad * nac
        share, width = 1.0, nac
    else:
        lo, hi = nm * np.sin(max(0.0, tilt - theta_c)), nm * np.sin(tilt + theta_c)
        width = hi - lo
        rho = lo + (np.arange(n_quad) + 0.5) / n_quad * width
        s = rho / nm
        q = (np.cos(theta_c) - np.sqrt(1.0 - s * s) * np.cos(tilt)) / (s * np.sin(tilt))
        share = np.arccos(np.clip(q, -1.0, 1.0)) / np.pi
        if not substrate:
            return emitter_radiance * float(np.sum(share * 2 * rho) * (width / n_quad) / na ** 2)
    ng = optics.n_substrate
    cos_g = np.sqrt(1.0 - (rho / ng) ** 2)
    T = fresnel_transmittance(cos_g, ng, nm)
    integral = np.sum(T * share * 2 * rho) * (width / n_quad) / na ** 2
    return emitter_radiance * (ng / nm) ** 2 * integral


def camera_model(radiance: np.ndarray, background: float, camera, rng: np.random.Generator,
                 noise: bool = True, dark_e: np.ndarray | None = None, row_noise_e: float = 0.0,
                 gain_factor: float = 1.0) -> np.ndarray:
    """Digital numbers (uint16) of a frame from its radiance.

    Parameters
    ----------
    radiance : (H, W) ndarray
        Radiance (after the PSF), same units as ``background``.
    background : float
        Radiance of the unobstructed background (:func:`background_radiance`).
    camera : scenes.camera.Camera
    rng : numpy.random.Generator
    noise : bool
        Shot and read noise; ``False`` gives the noise-free expectation.
    dark_e : (H, W) ndarray, optional
        Mean dark signal (electrons) added to the photo-electrons before the
        shot noise (hot pixels: scenes.faults.CameraFaults).
    row_noise_e : float
        Standard deviation (electrons) of an offset shared by each row, drawn
        per frame after the read noise (with ``noise`` only).
    gain_factor : float
        The conversion gain (electrons per ADU) relative to the camera's.
    """
    if background <= 0:
        raise ValueError(f"camera_model: background = {background} must be > 0")
    if not gain_factor > 0:
        raise ValueError(f"camera_model: gain_factor = {gain_factor} must be > 0")
    electrons = np.clip(np.asarray(radiance, dtype=np.float64), 0.0, None) / background \
        * camera.background_electrons
    if dark_e is not None:
        electrons = electrons + dark_e
    if noise:
        electrons = rng.poisson(electrons).astype(np.float64)
        electrons += rng.normal(0.0, camera.read_noise_e, size=electrons.shape)
        if row_noise_e:
            electrons += rng.normal(0.0, row_noise_e, size=(electrons.shape[0], 1))
    electrons = np.clip(electrons, 0.0, camera.full_well_e)
    gain = camera.gain_e_per_adu if gain_factor == 1.0 else camera.gain_e_per_adu * gain_factor
    adu = np.rint(electrons / gain)
    return np.clip(adu, 0, camera.max_adu).astype(np.uint16)
