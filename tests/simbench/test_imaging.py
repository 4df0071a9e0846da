"""Image formation after the ray tracer, against its laws: the Airy PSF (width, energy)
and the camera (EMVA 1288's photon transfer: mean, variance, read noise, quantisation).

Each assertion's tolerance is stated with where it comes from; the planted bugs these
catch (and the older tests did not): shot noise removed, read noise removed, the PSF
made twice as wide.
"""
import numpy as np
import pytest
from scipy import special

from scenes.camera import Camera
from simbench.imaging import airy_psf, camera_model

NA, LAM = 1.25, 0.55
R1 = special.jn_zeros(1, 1)[0] / (2 * np.pi) * LAM / NA          # first dark ring, 0.61 lambda/NA


def _radius_px(k, um_per_px):
    n = k.shape[0]
    g = (np.arange(n) - (n - 1) / 2) * um_per_px
    return np.hypot(*np.meshgrid(g, g))


def test_psf_holds_unit_energy():
    for um in (0.074, 0.02, 0.3):
        k = airy_psf(NA, LAM, um)
        assert k.sum() == pytest.approx(1.0, abs=1e-12) and (k >= 0).all()
        assert k.shape[0] % 2 == 1 and np.allclose(k, k.T) and np.allclose(k, k[::-1])


def test_psf_width_is_the_airy_disk_of_the_objective():
    """Finely sampled (0.01 um/px, the ring at 27 px): the energy inside the first dark
    ring, 0.61 lambda / NA, is the Airy pattern's 83.8 % over the 95.2 % the kernel keeps
    out to its 4th ring (0.880; pixel integration moves it by < 0.005 at this sampling),
    and the full width at half maximum is 0.5145 lambda / NA (within 2 %: one pixel is
    0.5 % of it). A kernel twice as wide holds ~0.4 inside the ring."""
    um = 0.01
    k = airy_psf(NA, LAM, um)
    r = _radius_px(k, um)
    expect = (1 - special.j0(2 * np.pi * NA * R1 / LAM) ** 2) / \
        (1 - special.j0(special.jn_zeros(1, 4)[-1]) ** 2)
    assert k[r <= R1].sum() == pytest.approx(expect, abs=0.005)
    c = k.shape[0] // 2
    row = k[c] / k[c, c]
    half = np.interp(0.5, row[c:][::-1], r[c, c:][::-1])     # falling side: reversed for interp
    assert 2 * half == pytest.approx(0.5145 * LAM / NA, rel=0.02)
    # and its size follows lambda / NA: half the NA, twice the ring
    k2 = airy_psf(NA / 2, LAM, um)
    r2 = _radius_px(k2, um)
    assert k2[r2 <= 2 * R1].sum() == pytest.approx(expect, abs=0.005)


CAM = Camera(width=300, height=300, gain_e_per_adu=2.5, read_noise_e=6.0, full_well_e=10000.0,
             bit_depth=12, exposure_ms=10.0, background_e_per_ms=450.0)   # 4500 e- background


def _frames(fraction, camera=CAM, seed=0, noise=True):
    rad = np.full(camera.shape, float(fraction))
    return camera_model(rad, 1.0, camera, np.random.default_rng(seed), noise=noise).astype(float)


def test_camera_mean_is_signal_over_gain():
    """EMVA 1288: mu_y = mu_e / g (DN). 90000 pixels: the mean's standard error is
    sqrt(var / n) <= 0.1 DN; the tolerance is 5 of them."""
    for f in (0.02, 0.25, 1.0, 1.5):
        y = _frames(f, seed=1)
        mu_e = f * CAM.background_electrons
        se = np.sqrt(y.var() / y.size)
        assert abs(y.mean() - mu_e / CAM.gain_e_per_adu) < 5 * se, f


def test_camera_photon_transfer_slope_is_one_over_the_gain_and_read_noise_its_intercept():
    """EMVA 1288's photon transfer: sigma_y^2 = (mu_e + sigma_d^2) / g^2 + 1/12 (Poisson
    shot noise, Gaussian read noise, uniform quantisation), so the variance against the
    mean is a line of slope 1/g whose intercept carries the read noise. Each sample
    variance of 90000 pixels scatters by var sqrt(2/n) (0.5 %); the tolerances are about
    four such standard errors: slope within 2 %, read noise within 10 % (from the
    intercept at the low levels, where it is a third of the variance)."""
    g, sd = CAM.gain_e_per_adu, CAM.read_noise_e
    levels = np.array([0.01, 0.02, 0.05, 0.5, 1.0, 1.5])
    means, vars_ = [], []
    for k, f in enumerate(levels):
        y = _frames(f, seed=10 + k)
        means.append(y.mean())
        vars_.append(y.var(ddof=1))
        expect = (f * CAM.background_electrons + sd ** 2) / g ** 2 + 1 / 12
        assert vars_[-1] == pytest.approx(expect, rel=4 * np.sqrt(2 / y.size)), f
    slope, intercept = np.polyfit(means, vars_, 1)
    assert slope == pytest.approx(1 / g, rel=0.02)
    low = levels <= 0.05
    sd_est = np.sqrt(np.mean(np.array(vars_)[low] - np.array(means)[low] / g - 1 / 12)) * g
    assert sd_est == pytest.approx(sd, rel=0.10)


def test_camera_noise_free_is_the_quantised_expectation_and_saturates():
    """noise=False: DN = round(mu_e / g) exactly, integers; above the full well the charge
    clips there, and above 2^bits - 1 the converter clips."""
    for f in (0.0, 0.123, 1.0, 2.0):
        y = _frames(f, noise=False)
        mu = min(f * CAM.background_electrons, CAM.full_well_e)
        assert np.all(y == np.rint(mu / CAM.gain_e_per_adu)), f
    hot = Camera(width=8, height=8, gain_e_per_adu=1.0, full_well_e=60000.0, bit_depth=12,
                 background_e_per_ms=450.0, exposure_ms=10.0)
    assert np.all(_frames(2.0, camera=hot, noise=False) == 4095)     # 9000 e- > 4095 DN
    y = camera_model(np.full((4, 4), 0.5), 1.0, CAM, np.random.default_rng(0))
    assert y.dtype == np.uint16


def test_camera_refuses_a_non_positive_background():
    with pytest.raises(ValueError, match="background"):
        camera_model(np.ones((2, 2)), 0.0, CAM, np.random.default_rng(0))
