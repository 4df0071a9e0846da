"""The lamp and camera faults through simbench.exposure, on a flat field (no Mitsuba).

The flat field is the unobstructed background (relative image 1), so each fault's
effect can be read off the digital numbers against the law it states. Margins
are stated per test; statistical ones span many standard errors.
"""
import numpy as np
import pytest

from scenes.scenario import scenario_from_dict
from simbench.exposure import Exposure
from simbench.imaging import camera_model


def scenario(frames=30, **faults):
    return scenario_from_dict({"name": "t", "frames": frames, "fps": 10.0,
                               "camera": {"width": 320, "height": 240},
                               "optics": {"magnification": 50.0}, "faults": faults})


def expose(sc, i=0, noise=False, image=None, seed=0):
    cam = sc.microscope.camera
    img = np.ones((cam.height, cam.width)) if image is None else image
    return Exposure(sc).digitise(i, img, 1.0, np.random.default_rng(seed), noise=noise).astype(float)


def bg_adu(sc):
    cam = sc.microscope.camera
    return cam.background_electrons / cam.gain_e_per_adu


def test_without_faults_it_is_the_camera_model_bit_for_bit():
    sc = scenario()
    img = np.random.default_rng(1).uniform(0.3, 1.5, size=(240, 320))
    a = Exposure(sc).digitise(3, img, 1.0, np.random.default_rng(7))
    b = camera_model(img, 1.0, sc.microscope.camera, np.random.default_rng(7))
    assert np.array_equal(a, b)


def test_flicker_scales_the_background_by_the_frame_s_factor():
    sc = scenario(frames=400, lamp={"flicker_pct": 5.0})
    ex = Exposure(sc)
    f = np.array([ex.lamp(i) for i in range(400)])
    # 400 frames: the SD's standard error is 3.5 % of it; 15 % is over four of them
    assert np.std(f) == pytest.approx(0.05, rel=0.15)
    for i in (0, 7, 123):          # each frame's background is its factor times the steady one
        assert expose(sc, i).mean() == pytest.approx(f[i] * bg_adu(sc), abs=0.5)
    assert ex.lamp(5) == Exposure(sc).lamp(5)        # the same frame, the same flicker


def test_drift_and_vignetting():
    sc = scenario(lamp={"drift_pct_per_s": -2.0, "vignetting_pct": 30.0})
    a = expose(sc, 20)                                # t = 2 s: 96 % of the light
    bg = 0.96 * bg_adu(sc)
    # centre pixels (within 0.3 % of the half-diagonal) and the corners; 0.5 ADU of rounding
    assert a[119:121, 159:161].mean() == pytest.approx(bg, abs=0.5)
    assert a[0, 0] == pytest.approx(0.7 * bg, abs=0.5) and a[-1, -1] == pytest.approx(0.7 * bg, abs=0.5)


def test_a_decentred_field_stop_darkens_one_side():
    """A stop of radius 10 um centred 8 um towards -x: the pixels over 2 um inside its edge
    read the background, those over 2 um outside it the camera's offset (no light), 0.5 ADU
    of rounding; a stop that ignored its centre would light the +x side."""
    sc = scenario(lamp={"field_stop_radius_um": 10.0, "field_stop_x_um": -8.0, "field_stop_edge_um": 0.5})
    a = expose(sc)
    m = sc.microscope
    cu, cv = m.camera.center
    x = (np.arange(m.camera.width) - cu) * m.um_per_px + 8.0
    y = (np.arange(m.camera.height) - cv) * m.um_per_px
    rho = np.hypot(x[None, :], y[:, None])
    dark = camera_model(np.zeros((1, 1)), 1.0, m.camera, np.random.default_rng(0), noise=False)[0, 0]
    assert (rho < 8.0).sum() > 100 and (rho > 12.0).sum() > 100
    assert np.abs(a[rho < 8.0] - bg_adu(sc)).max() <= 0.5
    assert np.abs(a[rho > 12.0] - dark).max() <= 0.5


def test_hot_pixels_stand_out_by_their_dark_signal():
    sc = scenario(camera={"hot_pixel_fraction": 0.002, "hot_pixel_e": 1500.0})
    a, b = expose(sc, 0), expose(sc, 9)
    cam = sc.microscope.camera
    hot = a > bg_adu(sc) + 100
    assert hot.sum() == round(0.002 * 320 * 240)
    assert np.array_equal(hot, b > bg_adu(sc) + 100)               # at fixed places
    assert np.allclose(a[hot], (cam.background_electrons + 1500.0) / cam.gain_e_per_adu, atol=0.5)


def test_a_hot_pixel_s_dark_signal_has_its_shot_noise():
    sc = scenario(frames=50, camera={"hot_pixel_fraction": 0.002, "hot_pixel_e": 1500.0})
    cam = sc.microscope.camera
    hot = expose(sc, 0) > bg_adu(sc) + 100
    v = np.stack([expose(sc, i, noise=True, seed=i)[hot] for i in range(50)]).var(axis=0, ddof=1)
    # 50 frames x 154 pixels: the pooled variance's standard error is 1.6 % of it; 10 % is six
    # of them, and a dark signal without its shot noise would sit 25 % low
    want = (cam.background_electrons + 1500.0 + cam.read_noise_e ** 2) / cam.gain_e_per_adu ** 2 + 1 / 12
    assert v.mean() == pytest.approx(want, rel=0.10)


def test_row_noise_adds_the_stated_variance_to_the_row_means():
    sc = scenario(camera={"row_noise_e": 20.0})
    plain = scenario()
    cam = sc.microscope.camera
    rows = np.concatenate([expose(sc, i, noise=True, seed=i).mean(axis=1) for i in range(20)])
    rows0 = np.concatenate([expose(plain, i, noise=True, seed=i).mean(axis=1) for i in range(20)])
    excess = (rows.var() - rows0.var()) * cam.gain_e_per_adu ** 2
    # 4800 row means: the variance's standard error is 2 % of it; 10 % is five of them
    assert excess == pytest.approx(20.0 ** 2, rel=0.10)


def test_gain_drift_divides_the_digital_numbers():
    sc = scenario(camera={"gain_drift_pct_per_s": 1.0})
    assert expose(sc, 25).mean() == pytest.approx(bg_adu(sc) / 1.025, abs=0.5)
