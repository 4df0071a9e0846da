"""The image's rotation about the optical axis from the N-th angular harmonic (the teeth)."""
import math

import numpy as np
import pytest

from scenes import GearSpec, Microscope, build_gear
from scenes.geometry import rot_z, rot_x
from estimators.pose import render_silhouette
from estimators.pose.spin import (angular_harmonic, annulus_of, image_rotation_sign, measure_spin,
                                  symmetry_order)
from estimators.synthetic import dog_frame, tie_frame

MIC = Microscope()
GEAR = build_gear(GearSpec(height=5.0))
R0 = rot_x(math.radians(3.0)) @ rot_z(math.radians(7.0))      # tilted 3 deg


def sil(R, xy=(0.0, 0.0)):
    return render_silhouette(GEAR, R, np.r_[xy, 0.0], MIC, fill_holes=True).astype(float)


def centre(img):
    v, u = np.nonzero(img > 0.5)
    return u.mean(), v.mean()


def test_symmetry_order_and_sign():
    assert symmetry_order(GEAR.symmetries) == GearSpec().teeth == 8
    assert symmetry_order(np.eye(4)[None]) == 1 and symmetry_order(None) == 1
    assert image_rotation_sign(MIC) == 1          # u along x, v along y


@pytest.mark.parametrize("c", [3.0, -3.0])
@pytest.mark.parametrize("delta", [-9.0, -2.5, 0.0, 1.0, 6.0, 10.0])
def test_recovers_the_rotation_about_the_optical_axis(c, delta):
    """A TIE frame of the gear turned by delta about the optical axis (and shifted:
    the template's position does not matter), against the template at R0: delta
    comes back on either side of focus (the contrast sign c), to 0.2 deg; on the
    block-mean grid (step 2) as on the full one."""
    cov = sil(rot_z(math.radians(delta)) @ R0, xy=(1.5, -0.8))
    frame = tie_frame(cov, c=c, seed=3)
    for step in (1, 2):
        m = measure_spin(frame, sil(R0), centre(cov), MIC, 8, step=step)
        assert m.valid, m.reason
        assert m.delta_deg == pytest.approx(delta, abs=0.2)
        assert 0.3 <= m.sigma_deg < 3.0 and m.amplitude > 0.05 and m.order == 8


def test_absorbing_rim_is_weak():
    """A DoG rim integrates to about zero across the edge: its tooth harmonic is a
    fifth of the TIE frame's and falls under the gate at this noise."""
    cov = sil(rot_z(math.radians(2.0)) @ R0)
    weak = measure_spin(dog_frame(cov, seed=3), sil(R0), centre(cov), MIC, 8)
    strong = measure_spin(tie_frame(cov, seed=3), sil(R0), centre(cov), MIC, 8)
    assert not weak.valid and weak.amplitude < 0.3 * strong.amplitude


def test_aliasing_and_bad_input():
    # the squared comparison measures modulo 180/N = 22.5 deg
    cov = sil(rot_z(math.radians(15.0)) @ R0)
    m = measure_spin(tie_frame(cov, seed=1), sil(R0), centre(cov), MIC, 8)
    assert m.delta_deg == pytest.approx(15.0 - 22.5, abs=0.3)
    # noise alone: no tooth harmonic
    rng = np.random.default_rng(0)
    noise = 1000.0 + rng.normal(0, 10.0, MIC.camera.shape)
    m = measure_spin(noise, sil(R0), (320.0, 240.0), MIC, 8)
    assert not m.valid and "harmonic" in m.reason and math.isnan(m.delta_deg)
    assert not measure_spin(noise, sil(R0), (320.0, 240.0), MIC, 1).valid
    assert not measure_spin(noise, np.zeros((50, 50)), (320.0, 240.0), MIC, 8).valid
    assert not measure_spin(noise, sil(R0), (math.nan, 240.0), MIC, 8).valid
    assert not measure_spin(noise, sil(R0), (5000.0, 240.0), MIC, 8).valid
    # an annulus whose crop is a sliver of the frame's edge (a few columns)
    sliver = measure_spin(noise, sil(R0), (785.0, 240.0), MIC, 8, step=4)
    assert not sliver.valid and "outside the frame" in sliver.reason


def test_harmonic_helpers():
    # a pure cos(N theta) ring has |c| = 1/2 of its mean |w| share, and the step keeps it
    h = w = 201
    v, u = np.mgrid[:h, :w]
    th = np.arctan2(v - 100.0, u - 100.0)
    ring = np.cos(8 * (th - 0.1))
    c1 = angular_harmonic(ring, (100.0, 100.0), 8, 40, 90)
    c2 = angular_harmonic(ring, (100.0, 100.0), 8, 40, 90, step=2)
    assert np.angle(c1) == pytest.approx(-0.8, abs=0.02)
    assert abs(c1 - c2) < 0.02
    assert angular_harmonic(np.zeros((10, 10)), (5, 5), 8, 1, 4) == 0
    # a ring centred off the grid: no first harmonic on the block-mean grid either
    # (the blocks' centres placed right), and none from a sample at the centre
    ring2 = (np.abs(np.hypot(u - 100.3, v - 99.6) - 60.0) < 4.0).astype(float)
    for step in (1, 2, 3):
        assert abs(angular_harmonic(ring2, (100.3, 99.6), 1, 0.0, 90, step)) < 0.01
    dot = np.zeros((9, 9))
    dot[4, 4] = 1.0
    assert angular_harmonic(dot, (4.0, 4.0), 8, 0.0, 3.0) == 0
    (cu, cv), r_in, r_out = annulus_of(sil(np.eye(3)))
    k = MIC.K[0, 0]
    assert r_in == pytest.approx(GearSpec().root_radius * k, rel=0.03)
    assert r_out == pytest.approx(GearSpec().tip_radius * k, rel=0.03)
    with pytest.raises(ValueError, match="empty"):
        annulus_of(np.zeros((5, 5)))
