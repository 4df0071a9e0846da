"""The wave-optical reference against the laws it must obey (simbench.wave).

Each test is an analytic case of scalar wave optics: a weak phase grating's
Talbot self-imaging, a weak phase object against the transport-of-intensity
equation, a thin lens focusing at its focal length, energy conservation, the
carrier of a tilted wave, Koehler's cone, the index volume's area.
"""
import numpy as np
import pytest

from scenes.errors import ConfigError
from simbench.wave.condenser import condenser_carriers
from simbench.wave.multislice import coherent_images, exit_spectrum, pixel_integrate, screens
from simbench.wave.propagate import frequencies, propagate, propagator
from simbench.wave.voxelise import Grid, coverage, slice_centres

LAM, N_W = 0.55, 1.33          # vacuum wavelength (um), water


def _talbot_exact(p, n=N_W, lam=LAM):
    """The distance after which orders 0 and +-1 of a grating of period p are back in phase."""
    return 1.0 / (n / lam - np.sqrt((n / lam) ** 2 - 1.0 / p ** 2))


@pytest.mark.parametrize("n_after", [N_W, 1.52])
def test_a_weak_phase_grating_images_itself_at_the_exact_talbot_distance(n_after):
    """phi = a cos(2 pi x / p), a = 0.05: the intensity's cos(2 pi x / p) amplitude is
    2 a sin(2 pi z / z_T) to first order in a, so it vanishes at z_T and z_T/2 and peaks at
    z_T/4. With p = 1 um (lambda / n / p = 0.41 in water) the exact z_T (4.60 um in water,
    5.34 um in glass) and the paraxial 2 p^2 n / lambda differ by 5 % (3.5 % in glass): the
    zeros are checked at the exact one to 0.5 % of z_T, a margin a paraxial propagator misses
    sevenfold or more, and in
    the medium below the exit plane (water, or the slide's glass). Through the multislice
    path: one screen in a slice 0.5 um thick, so the exit plane lies dz / 2 below the screen
    (the zeros come dz / 2 early: a last step of a whole slice would put them 5 % off),
    imaged by coherent_images with the NA passing the +-1 orders."""
    dx, nx, p, a, dz = 1.0 / 16, 64, 1.0, 0.05, 0.5         # 4 periods of 16 samples
    x = np.arange(nx) * dx
    dn = (a * np.cos(2 * np.pi * x / p) / (2 * np.pi * dz / LAM))[None, None, :] * np.ones((1, 4, 1))
    spec = exit_spectrum(screens(dn, dz, LAM), dx, dz, N_W, LAM)
    zt, zw = _talbot_exact(p, n_after), _talbot_exact(p)
    z = np.linspace(dz / 2, 1.2 * zt, 241)                   # from the screen, below the exit plane
    imgs = coherent_images(spec, dx, z - dz / 2, n_after, N_W, 1.25, LAM).astype(np.float64)
    amp = 2 * (imgs[:, 0, :] * np.cos(2 * np.pi * x / p)).mean(axis=1)   # cos coefficient
    # the orders' phase difference: dz / 2 of water, then the medium below
    phase = 2 * np.pi * (dz / 2 / zw + (z - dz / 2) / zt)
    np.testing.assert_allclose(amp, 2 * a * np.sin(phase), atol=0.05 * 2 * a)
    # the first zero after the peak and the one after the trough: phase pi and 2 pi
    zz, aa = z[z > 0.3 * zt], amp[z > 0.3 * zt]
    k1 = np.flatnonzero(np.diff(np.sign(aa)))
    zero = zz[k1] - aa[k1] * (zz[k1 + 1] - zz[k1]) / (aa[k1 + 1] - aa[k1])     # linear crossing
    want = dz / 2 + (np.array([0.5, 1.0]) - dz / 2 / zw) * zt
    assert np.all(np.abs(zero[:2] - want) < 0.005 * zt)
    assert abs(2 * 1.0 ** 2 * n_after / LAM - zt) > 0.03 * zt            # paraxial would be off


def test_a_weak_phase_bump_follows_the_transport_of_intensity_equation():
    """TIE for a pure phase object under a unit plane wave: dI/dz = -(lambda / (2 pi n)) lap(phi).
    A Gaussian bump (a = 0.1 rad, sigma = 1 um) after z = 0.1 um: the change of intensity
    matches -z lambda / (2 pi n) lap(phi) to 3 % of its peak (the next order is z^2 / (k
    sigma^2)^2 ~ 1e-3 and a^2 ~ 1e-2 of it). A flipped propagation sign flips the pattern."""
    dx, n = 0.05, 256
    c = (np.arange(n) - n / 2) * dx
    X, Y = np.meshgrid(c, c)
    s, a = 1.0, 0.1
    phi = a * np.exp(-(X ** 2 + Y ** 2) / (2 * s ** 2))
    lap = phi * ((X ** 2 + Y ** 2) / s ** 4 - 2 / s ** 2)
    z = 0.1
    I = np.abs(propagate(np.exp(1j * phi), dx, z, N_W, LAM)) ** 2
    tie = -z * LAM / (2 * np.pi * N_W) * lap
    err = np.abs((I - 1) - tie).max()
    assert err < 0.03 * np.abs(tie).max()


def test_a_thin_lens_focuses_at_its_focal_length():
    """The exact phase of a converging spherical wave, -k (sqrt(r^2 + f^2) - f), over a pupil of
    radius 12 um, f = 20 um: Fresnel number N = a^2 / (lambda_n f) = 17, whose on-axis peak
    lies f / (1 + pi^2 N^2 / 12) = 0.08 um short of f (Li and Wolf's focal shift; a 6 um pupil,
    N = 4.4, measured 0.95 um short, as that law says). The peak is checked at f within
    0.2 um (z steps of 0.05 um)."""
    dx, n, f, rad = 0.074, 512, 20.0, 12.0
    c = (np.arange(n) - n / 2) * dx
    X, Y = np.meshgrid(c, c)
    r2 = X ** 2 + Y ** 2
    k = 2 * np.pi * N_W / LAM
    field = np.where(r2 <= rad ** 2, np.exp(-1j * k * (np.sqrt(r2 + f ** 2) - f)), 0).astype(np.complex64)
    spec = np.fft.fft2(field)
    z = np.arange(17.0, 23.0, 0.05)
    on_axis = coherent_images(spec, dx, z, N_W, N_W, 1.25, LAM, crop=(slice(n // 2, n // 2 + 1),
                                                                   slice(n // 2, n // 2 + 1)))[:, 0, 0]
    assert abs(z[np.argmax(on_axis)] - f) < 0.2
    # the spot at focus: first zero of the Airy pattern at 0.61 lambda / (n sin theta)
    na = N_W * rad / np.hypot(rad, f)
    img = coherent_images(spec, dx, [f], N_W, N_W, 1.25, LAM)[0]
    row = img[n // 2, n // 2:]
    first_min = np.argmax(np.diff(row) > 0) * dx
    assert first_min == pytest.approx(0.61 * LAM / na, abs=1.5 * dx)


def test_propagation_and_phase_screens_conserve_energy():
    """Both steps are unitary on propagating waves: a band-limited random phase volume keeps
    the field's power to float32 rounding (1e-5 relative over 40 slices); sharp edges scatter
    some power into evanescent waves, which decay: the power then only falls."""
    rng = np.random.default_rng(0)
    shape, dx = (128, 128), 0.074
    fy, fx = frequencies(shape, dx)
    smooth = np.exp(-(fx ** 2 + fy ** 2) / (2 * 0.25 ** 2))
    dn = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(0, 1, (40,) + shape)) * smooth))
    dn *= 0.05 / dn.std()
    spec = exit_spectrum(screens(dn, 0.2, LAM), dx, 0.2, N_W, LAM)
    power = np.sum(np.abs(spec) ** 2) / np.prod(shape) ** 2         # Parseval: mean |a|^2
    assert power == pytest.approx(1.0, rel=1e-5)
    sharp = np.zeros((10,) + shape)
    sharp[:, 40:90, 40:90] = 0.19
    spec = exit_spectrum(screens(sharp, 0.2, LAM), dx, 0.2, N_W, LAM)
    p2 = np.sum(np.abs(spec) ** 2) / np.prod(shape) ** 2
    assert 0.9 < p2 <= 1.0 + 1e-6


def test_a_tilted_wave_as_envelope_and_carrier_is_the_tilted_wave():
    """A plane wave on the grid's lattice, propagated whole, equals its envelope propagated
    with the carrier, times the carrier; and an empty medium leaves the envelope's intensity
    1 for any carrier, on the lattice or not."""
    shape, dx = (64, 64), 0.1
    fy, fx = frequencies(shape, dx)
    f0 = (3 / (64 * dx), -2 / (64 * dx))
    x = np.arange(64) * dx
    carrier = np.exp(2j * np.pi * (f0[0] * x[None, :] + f0[1] * x[:, None]))
    rng = np.random.default_rng(1)
    env = np.exp(1j * 0.3 * rng.normal(size=shape))
    whole = propagate(env * carrier, dx, 1.7, N_W, LAM)
    split = propagate(env, dx, 1.7, N_W, LAM, carrier=f0) * carrier
    np.testing.assert_allclose(whole, split, atol=1e-4)
    spec = exit_spectrum(np.ones((3,) + shape, np.complex64), dx, 0.2, N_W, LAM, carrier=(0.123, 0.456))
    img = coherent_images(spec, dx, [-2.0, 0.0, 3.0], 1.52, N_W, 1.25, LAM, carrier=(0.123, 0.456))
    np.testing.assert_allclose(img, 1.0, atol=1e-4)


def test_backward_propagation_drops_evanescent_waves_and_forward_decays_them():
    h_f = propagator((32, 32), 0.05, 1.0, N_W, LAM)
    h_b = propagator((32, 32), 0.05, -1.0, N_W, LAM)
    fy, fx = frequencies((32, 32), 0.05)
    ev = (fx ** 2 + fy ** 2) > (N_W / LAM) ** 2
    assert ev.any() and np.all(np.abs(h_b[ev]) == 0) and np.all(np.abs(h_f[ev]) < 1)
    np.testing.assert_allclose(np.abs(h_f[~ev]), 1.0, rtol=1e-6)


def test_the_condenser_directions_fill_its_disk_uniformly():
    """Uniform over the disk of radius R = NA_c / lambda: every point inside, mean 0 and mean
    |f|^2 = R^2 / 2 (to 1 % with 256 points: the sunflower lattice's error falls as 1 / M)."""
    f, w = condenser_carriers(0.35, LAM, 256)
    R = 0.35 / LAM
    r2 = (f ** 2).sum(axis=1)
    assert w.sum() == pytest.approx(1.0) and np.all(r2 <= R ** 2 * (1 + 1e-12))
    assert np.abs(f.mean(axis=0)).max() < 0.01 * R
    assert r2.mean() == pytest.approx(R ** 2 / 2, rel=0.01)
    with pytest.raises(ConfigError, match="illumination.count"):
        condenser_carriers(0.35, LAM, 0)


def test_the_slices_cover_the_mesh_cross_section():
    """An annulus (r 2.5 to 9 um, 11.2 um tall) on a 0.074 um grid, 4x4 sub-samples: each slice
    inside holds the 64-gon's area to 0.2 % (OpenCV's fill counts the sub-samples on an edge
    as inside: +0.14 % measured at 4x4, +0.06 % at 8x8, +0.5 % without sub-samples);
    slices above are empty."""
    import trimesh
    mesh = trimesh.creation.annulus(r_min=2.5, r_max=9.0, height=11.2, sections=64)
    mesh.apply_translation([0.3, -0.2, 5.6])                  # base at z = 0
    grid = Grid(nx=300, ny=300, dx=0.074, x0=-11.0, y0=-11.0)
    zc, dz = slice_centres(0.0, 12.0, 0.5)
    cov = coverage(mesh, zc, grid)
    area = cov.sum(axis=(1, 2)) * grid.dx ** 2
    ngon = 0.5 * 64 * np.sin(2 * np.pi / 64) * (9.0 ** 2 - 2.5 ** 2)
    inside = zc < 11.2
    np.testing.assert_allclose(area[inside], ngon, rtol=2e-3)
    assert np.all(area[~inside] == 0) and dz == pytest.approx(0.5)
    assert cov.max() <= 1.0 and cov.min() >= 0.0
    # the hole is empty, the ring full: centre pixel and a pixel at r = 6 um
    i = lambda x, y: (int(round((y - grid.y0) / grid.dx)), int(round((x - grid.x0) / grid.dx)))  # noqa: E731
    assert cov[3][i(0.3, -0.2)] == 0.0 and cov[3][i(6.3, -0.2)] == 1.0


def test_pixel_integration_keeps_the_mean_and_blurs_by_one_pixel():
    img = np.zeros((1, 32, 32))
    img[0, 16, 16] = 1.0
    out = pixel_integrate(img, 0.1)
    assert out.sum() == pytest.approx(1.0)
    assert out[0, 16, 16] < 1.0 and out[0, 16, 17] > 0


def test_bad_grids_and_slices_are_named():
    with pytest.raises(ConfigError, match="grid"):
        frequencies((0, 4), 0.1)
    with pytest.raises(ConfigError, match="slices"):
        slice_centres(1.0, 0.0, 0.2)
    with pytest.raises(ConfigError, match="slices"):
        exit_spectrum(np.ones((4, 4), np.complex64), 0.1, 0.2, N_W, LAM)


def _koehler_images(dn_slices, dx, dz, deltas, directions=16, na_c=0.35, na=1.25, n_after=N_W):
    acc = 0.0
    for c, w in zip(*condenser_carriers(na_c, LAM, directions)):
        spec = exit_spectrum(screens(dn_slices, dz, LAM), dx, dz, N_W, LAM, tuple(c))
        acc = acc + w * coherent_images(spec, dx, deltas, n_after, N_W, na, LAM, tuple(c)).astype(np.float64)
    return pixel_integrate(acc, dx)


def test_the_becke_line_moves_into_the_denser_medium_when_focusing_downstream():
    """Becke's rule, as the ray renderer's physics test states it: a disk of IP-L (r 4 um,
    6 um thick) in water under Koehler illumination (NA_c 0.35, 16 directions), focused
    1.5 um beyond its exit face along the light's travel shows its bright line inside the
    disk; focused 1.5 um before its entrance face, outside. Both lines stand 3 % above the
    background at least."""
    from simbench.wave.compare import bright_side, radial_profile
    dx, n = 0.074, 256
    c = (np.arange(n) - n / 2) * dx
    X, Y = np.meshgrid(c, c)
    disk = (np.hypot(X, Y) <= 4.0).astype(float) * (1.52 - N_W)
    dz = 0.2
    imgs = _koehler_images(np.repeat(disk[None], 30, axis=0), dx, dz, [1.5, -(6.0 + 1.5)])
    radii = np.linspace(2.8, 5.2, 49) / dx
    for img, want in zip(imgs, ("inside", "outside")):
        prof = radial_profile(img, (n / 2, n / 2), radii)
        assert bright_side(radii * dx, prof, 4.0) == want
        assert prof.max() > 1.03 * np.median(img[:20, :20])


def test_the_empty_field_under_koehler_illumination_is_the_background():
    """No object: every direction's plane wave reaches the camera whole (NA_c < NA), so the
    image is 1 everywhere, at any focus, in water or glass below."""
    imgs = _koehler_images(np.zeros((3, 64, 64)), 0.074, 0.2, [-3.0, 0.0, 5.0], directions=8,
                           n_after=1.52)
    np.testing.assert_allclose(imgs, 1.0, atol=1e-4)
