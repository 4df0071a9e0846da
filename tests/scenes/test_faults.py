"""The laws of the fault knobs (scenes.faults), each against what physics says it does.

Statistical checks draw enough samples that the margin stated is many standard
errors wide; exact laws are checked to 1e-9 (float rounding of a few operations).
"""
import numpy as np
import pytest

from scenes.errors import ConfigError
from scenes.faults import (CameraFaults, CondenserFaults, Faults, LampFaults, PartFaults,
                           SampleFaults, StageFaults, first_order_lag, play_hysteresis)


def test_every_knob_is_off_by_default():
    f = Faults()
    assert not f.active and f.to_dict() == {}
    g = Faults(stage=StageFaults(jitter_um=0.1))
    assert g.active and g.to_dict() == {"stage": {"jitter_um": 0.1}}


def test_shrinkage_scales_lengths_by_the_stated_fraction():
    assert np.allclose(PartFaults(shrink_pct=3.0).scale(), [0.97, 0.97, 0.97], rtol=0, atol=1e-12)
    assert np.allclose(PartFaults(shrink_pct=3.0, axial_shrink_pct=2.0).scale(),
                       [0.97, 0.97, 0.97 * 0.98], rtol=0, atol=1e-12)


def test_lamp_drift_is_linear_in_time():
    lamp = LampFaults(drift_pct_per_s=1.5)
    assert lamp.intensity(0.0, None) == 1.0
    assert lamp.intensity(10.0, None) == pytest.approx(1.15, abs=1e-12)


def test_flicker_has_the_stated_relative_spread():
    # 20000 frames: the SD's standard error is 0.5 % of it; 3 % is six of them
    lamp = LampFaults(flicker_pct=4.0)
    f = np.array([lamp.intensity(0.0, np.random.default_rng(i)) for i in range(20000)])
    assert np.std(f) == pytest.approx(0.04, rel=0.03)
    assert np.mean(f) == pytest.approx(1.0, abs=4 * 0.04 / np.sqrt(20000))


def _microscope(w, h, um_per_px=0.5):
    from scenes.camera import Camera, Microscope, Optics
    opt = Optics()
    return Microscope(optics=opt, camera=Camera(width=w, height=h, pixel_pitch_um=um_per_px * opt.magnification))


def test_vignetting_falls_to_the_stated_value_at_the_corners():
    fld = LampFaults(vignetting_pct=20.0).field(_microscope(41, 31))
    assert fld.shape == (31, 41)
    assert fld[15, 20] == pytest.approx(1.0, abs=1e-12)
    for r, c in ((0, 0), (0, 40), (30, 0), (30, 40)):
        assert fld[r, c] == pytest.approx(0.8, abs=1e-12)
    # along the row through the centre it falls monotonically outward
    assert np.all(np.diff(fld[15, 20:]) < 0)
    assert LampFaults().field(_microscope(41, 31)) is None


def test_the_field_stops_image_is_lit_inside_dark_outside_with_its_edge():
    """A stop of radius 12 um centred 5 um towards +x and 2 um towards -y, edge 2 um: along
    the row through its centre the field crosses 1/2 at x = 5 -+ 12 um and rises 10-90 %
    over 2 um (interpolated on 0.25 um pixels: within 0.01 um, the erf's exact points),
    1 at its centre, 0 far out (a stop towards +x lights the +x side: the pixels'
    x = (u - c_u) s); with vignetting both multiply."""
    m = _microscope(161, 121, um_per_px=0.25)
    lamp = LampFaults(field_stop_radius_um=12.0, field_stop_x_um=5.0, field_stop_y_um=-2.0,
                      field_stop_edge_um=2.0)
    f = lamp.field(m)
    cu, cv = m.camera.center
    x = (np.arange(161) - cu) * 0.25
    row = f[int(round(cv - 2.0 / 0.25))]
    right, left = x > 5.0, x < 5.0
    at = lambda level, side: np.interp(level, row[side][::-1] if side is right else row[side],  # noqa: E731
                                       x[side][::-1] if side is right else x[side])
    assert at(0.5, right) == pytest.approx(17.0, abs=0.01) and at(0.5, left) == pytest.approx(-7.0, abs=0.01)
    assert at(0.1, right) - at(0.9, right) == pytest.approx(2.0, abs=0.01)
    assert f.max() == pytest.approx(1.0, abs=1e-9) and f[:, 0].max() < 1e-6
    both = LampFaults(vignetting_pct=20.0, field_stop_radius_um=12.0).field(m)
    np.testing.assert_allclose(both, LampFaults(vignetting_pct=20.0).field(m) *
                               LampFaults(field_stop_radius_um=12.0).stop(m), rtol=1e-12)
    # its centre and edge without a stop are no fault
    assert not LampFaults(field_stop_x_um=5.0, field_stop_edge_um=3.0).active


def test_stage_without_faults_returns_the_command_bit_for_bit():
    c = np.linspace(-3.0, 7.0, 57)
    z = StageFaults().position(c, np.arange(57) / 10.0, None)
    assert np.array_equal(z, c)


def test_gain_error_scales_the_displacement():
    c = np.linspace(-3.0, 7.0, 11)
    z = StageFaults(gain_error_pct=2.0).position(c, np.arange(11) / 10.0, None)
    assert np.allclose(z, 1.02 * c, rtol=0, atol=1e-12)


def test_hysteresis_loop_width_equals_the_stated_value():
    h = 0.6
    up = np.arange(0.0, 10.0 + 1e-9, 0.1)
    c = np.concatenate([up, up[::-1][1:]])
    z = StageFaults(hysteresis_um=h).position(c, np.arange(len(c)) / 10.0, None)
    n = len(up)
    # beyond the first h of travel: up-branch lags by h/2, down-branch leads by h/2
    zu, zd = z[:n], z[n - 1:][::-1]                  # both indexed by the same command
    mid = (up > 2 * h) & (up < 10 - 2 * h)
    assert np.allclose((zd - zu)[mid], h, rtol=0, atol=1e-9)
    assert np.allclose((c[:n] - zu)[mid], h / 2, rtol=0, atol=1e-9)
    # at the top the stage stands still for the first h of the way back
    back = c[n - 1:] > 10.0 - h + 1e-9
    assert np.allclose(z[n - 1:][back], z[n - 1], rtol=0, atol=1e-12)


def test_creep_brings_the_late_share_in_with_its_time_constant():
    fps, tau, gamma, d = 10.0, 0.5, 0.05, 2.0
    c = np.where(np.arange(40) >= 5, d, 0.0)
    t = np.arange(40) / fps
    z = StageFaults(creep_pct=100 * gamma, creep_tau_s=tau).position(c, t, None)
    assert np.allclose(z[:5], 0.0, atol=1e-12)
    since = t[5:] - t[5]
    assert np.allclose(z[5:], d * (1 - gamma * np.exp(-since / tau)), rtol=0, atol=1e-9)


def test_jitter_has_the_stated_spread_and_no_bias():
    n, s = 20000, 0.05
    c = np.zeros(n)
    z = StageFaults(jitter_um=s).position(c, np.arange(n) / 10.0, np.random.default_rng(3))
    assert np.std(z) == pytest.approx(s, rel=0.03)        # six standard errors of the SD
    assert abs(np.mean(z)) < 4 * s / np.sqrt(n)


def test_the_log_records_the_command_or_the_truth():
    c, z = np.array([1.0, 2.0]), np.array([1.1, 2.2])
    assert np.array_equal(StageFaults().logged(c, z), c)
    assert np.array_equal(StageFaults(log="sensed").logged(c, z), z)


def test_focus_drift_is_linear_in_time():
    assert np.allclose(StageFaults(focus_drift_um_per_s=0.02).focus_drift(np.array([0.0, 5.0])),
                       [0.0, 0.1], rtol=0, atol=1e-12)


def test_play_and_lag_operators_in_their_limits():
    x = np.sin(np.linspace(0, 6, 50))
    assert np.array_equal(play_hysteresis(x, 0.0), x)
    # a lag far shorter than a frame has followed the previous frame's command
    y = first_order_lag(x, np.arange(50) / 10.0, 1e-6)
    assert np.allclose(y[1:], x[:-1], rtol=0, atol=1e-12) and y[0] == x[0]


def test_hot_pixels_are_the_stated_share_at_fixed_places():
    cam = CameraFaults(hot_pixel_fraction=0.001, hot_pixel_e=800.0)
    d1 = cam.dark_electrons(200, 100, np.random.default_rng(5))
    d2 = cam.dark_electrons(200, 100, np.random.default_rng(5))
    assert np.count_nonzero(d1) == 20 and set(np.unique(d1)) == {0.0, 800.0}
    assert np.array_equal(d1, d2)
    assert CameraFaults().dark_electrons(200, 100, np.random.default_rng(5)) is None


def test_camera_gain_drift_is_linear_in_time():
    assert CameraFaults(gain_drift_pct_per_s=-0.5).gain_factor(20.0) == pytest.approx(0.9, abs=1e-12)


@pytest.mark.parametrize("cls,knob,value", [
    (PartFaults, "shrink_pct", 25.0), (PartFaults, "axial_shrink_pct", -1.0),
    (LampFaults, "flicker_pct", 60.0), (LampFaults, "vignetting_pct", 95.0),
    (StageFaults, "hysteresis_um", -0.1), (StageFaults, "creep_tau_s", 0.0),
    (StageFaults, "jitter_um", float("nan")), (StageFaults, "log", "measured"),
    (StageFaults, "gain_error_pct", True), (CameraFaults, "hot_pixel_fraction", 0.5),
    (CameraFaults, "row_noise_e", -2.0), (CondenserFaults, "tilt_deg", 31.0),
    (CondenserFaults, "aperture_error_pct", -60.0), (SampleFaults, "slide_tilt_deg", -1.0),
    (SampleFaults, "slide_azimuth_deg", "north")])
def test_a_bad_knob_names_its_field_and_value(cls, knob, value):
    with pytest.raises(ConfigError) as e:
        cls(**{knob: value})
    assert e.value.field == f"faults.{cls.GROUP}.{knob}"
    assert knob in str(e.value)


def test_a_lamp_that_goes_dark_is_refused_over_the_sequence():
    f = Faults(lamp=LampFaults(drift_pct_per_s=-10.0))
    f.check_sequence(np.arange(50) / 10.0)               # 5 s: 50 % left
    with pytest.raises(ConfigError, match="faults.lamp.drift_pct_per_s"):
        f.check_sequence(np.arange(200) / 10.0)           # 20 s: dark at 10 s


def test_the_condenser_axis_leans_towards_its_azimuth_by_its_tilt():
    a = CondenserFaults(tilt_deg=12.0, azimuth_deg=120.0).axis()
    assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-12)
    assert np.degrees(np.arccos(a[2])) == pytest.approx(12.0, abs=1e-9)
    assert np.degrees(np.arctan2(a[1], a[0])) == pytest.approx(120.0, abs=1e-9)
    assert CondenserFaults(aperture_error_pct=-20.0).na(0.35) == pytest.approx(0.28, abs=1e-12)


def test_the_slide_tilt_is_a_rotation_taking_z_to_the_tilted_normal():
    T = SampleFaults(slide_tilt_deg=7.0, slide_azimuth_deg=-45.0).rotation()
    assert np.allclose(T @ T.T, np.eye(3), atol=1e-12) and np.linalg.det(T) == pytest.approx(1.0, abs=1e-12)
    t, a = np.radians(7.0), np.radians(-45.0)
    assert np.allclose(T[:, 2], [np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)], atol=1e-12)
    R, tr = np.eye(3)[None], np.zeros((1, 3))
    assert SampleFaults().tilt_poses(R, tr, -1.0)[0] is R         # off: the poses themselves
