"""metrics.spin_error_deg: the rotation error's twist about the optical axis, apart from tilt."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from simbench.metrics import rotation_error_deg, spin_error_deg


def _rz(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_a_turn_about_the_optical_axis_is_all_spin_and_a_tilt_none():
    """On a tilted truth: a 7 deg turn about world z is a 7 deg spin error; a 5 deg tilt
    about world x is 5 deg of rotation error and no spin (both to 1e-9 deg: exact
    formulas)."""
    R_gt = Rotation.from_euler("xyz", [12.0, -8.0, 30.0], degrees=True).as_matrix()
    assert spin_error_deg(_rz(7.0) @ R_gt, R_gt) == pytest.approx(7.0, abs=1e-9)
    tilt = Rotation.from_euler("x", 5.0, degrees=True).as_matrix() @ R_gt
    assert spin_error_deg(tilt, R_gt) == pytest.approx(0.0, abs=1e-9)
    assert rotation_error_deg(tilt, R_gt) == pytest.approx(5.0, abs=1e-9)


@pytest.mark.parametrize("theta, alpha", [(7.0, 4.0), (-25.0, 9.0), (170.0, 30.0)])
def test_the_twist_of_a_turn_after_a_tilt_is_the_turn(theta, alpha):
    """Q = Rz(theta) Rx(alpha): its quaternion's twist about z, 2 atan2(q_z, q_w), is theta
    exactly, at any tilt (1e-9 deg)."""
    Q = _rz(theta) @ Rotation.from_euler("x", alpha, degrees=True).as_matrix()
    assert spin_error_deg(Q, np.eye(3)) == pytest.approx(abs(theta), abs=1e-9)


def test_a_spin_by_a_symmetry_of_the_object_scores_zero():
    """A 9-fold gear turned by 40 deg (one tooth) about its axis, the world z, is not in
    error modulo its symmetry; 43 deg is 3 deg off. NaN estimates stay NaN."""
    S = np.stack([np.eye(4)] * 9)
    for k in range(9):
        S[k, :3, :3] = _rz(40.0 * k)
    R_gt = np.eye(3)
    est = np.stack([_rz(40.0), _rz(43.0), np.full((3, 3), np.nan)])
    e = spin_error_deg(est, np.stack([R_gt] * 3), S)
    np.testing.assert_allclose(e[:2], [0.0, 3.0], atol=1e-9)
    assert np.isnan(e[2])
    assert spin_error_deg(_rz(40.0), R_gt) == pytest.approx(40.0, abs=1e-9)
