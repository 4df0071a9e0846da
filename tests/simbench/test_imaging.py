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


def test_psf_is_the_airy_pattern_out_to_its_fourth_dark_ring():
    """Point by point along the centre row (0.01 um pixels, where pixel integration
    moves the pattern by < 0.3 % of its peak): [2 J1(v) / v]^2 up to the 4th dark ring,
    where the kernel ends (its half size is that ring's radius rounded up to pixels)."""
    um = 0.01
    k = airy_psf(NA, LAM, um)
    r4 = special.jn_zeros(1, 4)[-1] * LAM / (2 * np.pi * NA)
    assert k.shape == (2 * int(np.ceil(r4 / um)) + 1,) * 2
    c = k.shape[0] // 2
    x = (np.arange(k.shape[0]) - c) * um
    v = 2 * np.pi * NA * np.abs(x) / LAM
    with np.errstate(invalid="ignore", divide="ignore"):
        airy = np.where(v > 0, (2 * special.j1(v) / v) ** 2, 1.0)
    inside = np.abs(x) < r4 - um
    np.testing.assert_allclose((k[c] / k[c, c])[inside], airy[inside], atol=3e-3)


@pytest.mark.parametrize("bad", [{"na": 0.0}, {"wavelength_um": 0.0}, {"um_per_px": 0.0},
                                 {"na": -1.0}])
def test_psf_refuses_non_positive_optics(bad):
    kw = {"na": NA, "wavelength_um": LAM, "um_per_px": 0.074, **bad}
    (name,) = bad
    with pytest.raises(ValueError, match=rf"{name}=.*must all be > 0"):
        airy_psf(**kw)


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


BG = 0.37          # the background radiance: the camera sees radiance relative to it


def _frames(fraction, camera=CAM, seed=0, noise=True):
    rad = np.full(camera.shape, float(fraction) * BG)
    return camera_model(rad, BG, camera, np.random.default_rng(seed), noise=noise).astype(float)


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
    for f in (0.0, 0.123, 1.0, 2.0, 3.0):          # 3.0: 13500 e- beyond the 10000 e- well
        y = _frames(f, noise=False)
        mu = min(f * CAM.background_electrons, CAM.full_well_e)
        assert np.all(y == np.rint(mu / CAM.gain_e_per_adu)), f
    hot = Camera(width=8, height=8, gain_e_per_adu=0.5, full_well_e=60000.0, bit_depth=12,
                 background_e_per_ms=450.0, exposure_ms=10.0)
    assert np.all(_frames(2.0, camera=hot, noise=False) == 4095)     # 18000 DN > 4095
    assert np.all(_frames(0.0, camera=hot, noise=False) == 0)        # no charge, no count
    # negative radiance (a renderer's undershoot) is no light, not negative charge
    neg = camera_model(np.full((4, 4), -0.5), BG, hot, np.random.default_rng(0), noise=False)
    assert np.all(neg == 0)
    y = camera_model(np.full((4, 4), 0.5), BG, CAM, np.random.default_rng(0))
    assert y.dtype == np.uint16


def test_camera_noise_is_on_unless_switched_off():
    y = camera_model(np.full((64, 64), BG), BG, CAM, np.random.default_rng(0)).astype(float)
    assert y.var() > 0.5 * CAM.background_electrons / CAM.gain_e_per_adu ** 2


def test_camera_refuses_a_non_positive_background():
    with pytest.raises(ValueError, match="background"):
        camera_model(np.ones((2, 2)), 0.0, CAM, np.random.default_rng(0))


def test_fresnel_transmittance_at_normal_incidence_grazing_and_beyond_the_critical_angle():
    """T = 1 - ((n1 - n2) / (n1 + n2))^2 at normal incidence (both polarisations alike),
    the same either way through the interface (Stokes), 0 at grazing incidence and
    beyond the critical angle (total internal reflection), and between s and p at an
    oblique angle by the Fresnel equations written out here."""
    from simbench.imaging import fresnel_transmittance
    n1, n2 = 1.515, 1.333
    r0 = ((n1 - n2) / (n1 + n2)) ** 2
    assert fresnel_transmittance(1.0, n1, n2) == pytest.approx(1 - r0, abs=1e-12)
    assert fresnel_transmittance(1.0, n2, n1) == pytest.approx(1 - r0, abs=1e-12)
    assert fresnel_transmittance(0.0, n2, n1) == pytest.approx(0.0, abs=1e-12)
    crit = np.sqrt(1 - (n2 / n1) ** 2)                  # cos of the critical angle
    assert fresnel_transmittance(crit * 0.99, n1, n2) == 0.0
    assert fresnel_transmittance(crit * 1.01, n1, n2) > 0.0
    ci = np.cos(np.radians(30.0))
    st = n1 / n2 * np.sin(np.radians(30.0))
    ct = np.sqrt(1 - st ** 2)
    rs = ((n1 * ci - n2 * ct) / (n1 * ci + n2 * ct)) ** 2
    rp = ((n2 * ci - n1 * ct) / (n2 * ci + n1 * ct)) ** 2
    assert fresnel_transmittance(ci, n1, n2) == pytest.approx(1 - 0.5 * (rs + rp), abs=1e-12)
    assert fresnel_transmittance(np.array([1.0, ci]), n1, n2).shape == (2,)
    # cosines outside [0, 1] are clipped: behind the surface is grazing, beyond 1 is normal
    assert fresnel_transmittance(-0.3, n2, n1) == pytest.approx(0.0, abs=1e-12)
    assert fresnel_transmittance(1.4, n1, n2) == pytest.approx(1 - r0, abs=1e-12)


def test_background_radiance_without_and_with_the_slide():
    """Without the slide the lit fraction of the pupil, (NA_c / NA)^2; with it the same
    fraction times (n_glass / n_medium)^2 (radiance / n^2 is invariant) and the glass-water
    transmittance, which at these angles (rho / n_glass <= 0.23) stays within 0.1 % of its
    normal-incidence value."""
    from scenes.camera import Optics
    from simbench.imaging import background_radiance
    o = Optics()
    frac = (o.na_condenser / o.na_objective) ** 2
    assert background_radiance(o, False) == pytest.approx(frac, rel=1e-12)
    assert background_radiance(o, False, emitter_radiance=3.0) == pytest.approx(3 * frac, rel=1e-12)
    t0 = 1 - ((o.n_substrate - o.n_medium) / (o.n_substrate + o.n_medium)) ** 2
    expect = frac * (o.n_substrate / o.n_medium) ** 2 * t0
    assert background_radiance(o, True) == pytest.approx(expect, rel=1e-3)
    # the integral itself, by adaptive quadrature, at a wide condenser where the glass-water
    # transmittance falls off (the midpoint rule's 4000 nodes: error ~1e-8)
    from scipy.integrate import quad
    from simbench.imaging import fresnel_transmittance
    w = Optics(na_condenser=1.2)
    ng, nm = w.n_substrate, w.n_medium

    def integrand(rho):
        return fresnel_transmittance(np.sqrt(1 - (rho / ng) ** 2), ng, nm) * 2 * rho
    ref = (ng / nm) ** 2 * quad(integrand, 0.0, 1.2, limit=200)[0] / w.na_objective ** 2
    assert background_radiance(w, True) == pytest.approx(ref, rel=1e-6)


def test_apply_psf_convolves_and_keeps_the_mean():
    """A point becomes the kernel (centred, the reflecting border away from it); a flat
    field stays flat (the reflected border holds no edge); the total is kept."""
    from simbench.imaging import apply_psf
    k = airy_psf(NA, LAM, 0.074)
    r = k.shape[0] // 2
    img = np.zeros((61, 71))
    img[30, 35] = 1.0
    out = apply_psf(img, k)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[30 - r:31 + r, 35 - r:36 + r], k, atol=1e-7)
    assert out.sum() == pytest.approx(1.0, abs=1e-6)
    flat = apply_psf(np.full((40, 50), 2.5), k)
    np.testing.assert_allclose(flat, 2.5, rtol=1e-6)
