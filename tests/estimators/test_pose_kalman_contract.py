"""The Kalman filter's contract beyond tracking: the control input, the smoother against the
joint Gaussian it must equal, the models' matrices written out, the defaults, and every
bad argument named in its error (tests written against mutmut's survivors,
results/mutation/kalman.md)."""
import numpy as np
import pytest

from scenes import build_gear
from scenes.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from estimators.pose.kalman import (KalmanFilter, constant_velocity_model, pose_constant_velocity_model,
                                    pose_to_measurement, predict, recentre, rts_smoother,
                                    state_to_pose, update)

RNG = np.random.default_rng(42)
X, P = np.array([1.0, -2.0]), np.array([[2.0, 0.3], [0.3, 1.0]])
F, Q = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.01, 0.0], [0.0, 0.02]])


def test_prediction_with_a_control_input():
    """x = F x + B u; the control moves the mean, not the covariance; both or neither."""
    B, u = np.array([[0.5], [1.0]]), np.array([3.0])
    r = predict(X, P, F, Q, B, u)
    np.testing.assert_allclose(r.x, F @ X + B @ u, rtol=1e-14)
    np.testing.assert_allclose(r.P, F @ P @ F.T + Q, rtol=1e-14)
    kf = KalmanFilter(2, 1, F=F, Q=Q, x=X, P=P)
    np.testing.assert_allclose(kf.predict(B, u), F @ X + B @ u, rtol=1e-14)
    with pytest.raises(ValueError, match=r"^B, u: give both"):
        predict(X, P, F, Q, u=u)
    with pytest.raises(ValueError, match=r"^B: expected shape \(2, 1\)"):
        predict(X, P, F, Q, np.ones((2, 2)), u)
    with pytest.raises(ValueError, match=r"^u: "):
        predict(X, P, F, Q, B, np.array([np.nan]))


@pytest.mark.parametrize("name,call", [
    ("x", lambda: predict([np.nan, 0.0], P, F, Q)),
    ("P", lambda: predict(X, np.ones((3, 3)), F, Q)),
    ("F", lambda: predict(X, P, np.full((2, 2), np.inf), Q)),
    ("Q", lambda: predict(X, P, F, np.ones((1, 1)))),
    ("x", lambda: update(np.zeros((2, 2)), P, [0.0], [[1.0]], [[1.0, 0.0]])),
    ("P", lambda: update(X, np.ones((2, 3)), [0.0], [[1.0]], [[1.0, 0.0]])),
    ("z", lambda: update(X, P, [np.inf], [[1.0]], [[1.0, 0.0]])),
    ("R", lambda: update(X, P, [0.0], [[np.nan]], [[1.0, 0.0]])),
    ("H", lambda: update(X, P, [0.0], [[1.0]], [[1.0, 0.0, 0.0]])),
    ("F", lambda: rts_smoother(np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), np.eye(3), Q)),
    ("Q", lambda: rts_smoother(np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), F, np.eye(3))),
    ("xs, Ps", lambda: rts_smoother(np.zeros((3, 2)), np.zeros((3, 3, 3)), F, Q)),
    ("t", lambda: pose_to_measurement(np.eye(3), [0.0, 0.0], np.eye(3))),
    ("R", lambda: pose_to_measurement(np.eye(2), [0.0, 0.0, 0.0], np.eye(3))),
    ("x", lambda: recentre(np.zeros(5), np.eye(3))),
    ("x", lambda: state_to_pose(np.zeros(4), np.eye(3))),
])
def test_every_bad_argument_is_named_first_in_its_error(name, call):
    with pytest.raises(ValueError, match=rf"^{name}: "):
        call()


def test_shape_errors_say_what_was_expected_and_what_came():
    with pytest.raises(ValueError, match=r"^x: expected a vector of shape \(n,\), got shape \(2, 2\)$"):
        predict(np.zeros((2, 2)), P, F, Q)
    with pytest.raises(ValueError, match=r"^x: expected a vector of shape \(3,\), got shape \(2,\)$"):
        KalmanFilter(3, 1, x=np.zeros(2))
    with pytest.raises(ValueError, match=r"^P: expected shape \(2, 2\), got \(3, 3\)$"):
        predict(X, np.eye(3), F, Q)
    with pytest.raises(ValueError, match=r"^Q: contains NaN or inf$"):
        predict(X, P, F, np.full((2, 2), np.nan))


def test_filter_defaults_are_filterpys_and_its_matrices_are_checked():
    kf = KalmanFilter(3, 2)
    np.testing.assert_array_equal(kf.F, np.eye(3))
    np.testing.assert_array_equal(kf.H, np.zeros((2, 3)))
    np.testing.assert_array_equal(kf.Q, np.eye(3))
    np.testing.assert_array_equal(kf.R, np.eye(2))
    np.testing.assert_array_equal(kf.x, np.zeros(3))
    np.testing.assert_array_equal(kf.P, np.eye(3))
    assert kf.y.shape == (2,) and kf.S.shape == (2, 2) and kf.K.shape == (3, 2)
    assert kf.log_likelihood == 0.0
    for bad, name in (({"F": np.eye(2)}, "F"), ({"H": np.eye(3)}, "H"), ({"Q": np.eye(2)}, "Q"),
                      ({"R": np.eye(3)}, "R"), ({"P": np.eye(2)}, "P")):
        with pytest.raises(ValueError, match=rf"^{name}: "):
            KalmanFilter(3, 2, **bad)
    for d in (0, 1.5, "2"):
        with pytest.raises(ValueError, match=r"^dim_x: "):
            KalmanFilter(d, 1)
        with pytest.raises(ValueError, match=r"^dim_z: "):
            KalmanFilter(1, d)


def test_update_skips_a_missing_measurement_and_takes_a_per_call_noise():
    m = constant_velocity_model(1, dt=0.1, q=0.5, r=0.3)
    kf = KalmanFilter.from_model(m, x=np.zeros(2), P=np.eye(2))
    assert np.array_equal(kf.F, m.F) and np.array_equal(kf.H, m.H) and np.array_equal(kf.R, m.R)
    x0, P0 = kf.x.copy(), kf.P.copy()
    for z in (None, [np.nan]):
        assert np.array_equal(kf.update(z), x0) and np.array_equal(kf.P, P0)
    wide = np.array([[100.0]])
    kf.update([1.0], R=wide)
    r = update(x0, P0, [1.0], wide, m.H)
    np.testing.assert_allclose(kf.x, r.x, rtol=1e-14)
    np.testing.assert_allclose(kf.S, r.S, rtol=1e-14)
    assert kf.log_likelihood == pytest.approx(r.log_likelihood, rel=1e-14)


def test_batch_filter_records_priors_skips_nan_rows_and_sums_the_likelihood():
    m = constant_velocity_model(2, dt=0.1, q=0.5, r=0.3)
    zs = RNG.normal(size=(12, 2)).cumsum(0)
    zs[[3, 7]] = np.nan
    res = KalmanFilter.from_model(m, x=np.zeros(4), P=np.eye(4)).batch_filter(zs)
    kf = KalmanFilter.from_model(m, x=np.zeros(4), P=np.eye(4))
    ll = 0.0
    for k, z in enumerate(zs):
        kf.predict()
        np.testing.assert_allclose(res.x_prior[k], kf.x, rtol=1e-12)
        np.testing.assert_allclose(res.P_prior[k], kf.P, rtol=1e-12)
        if np.isfinite(z).all():
            kf.update(z)
            ll += kf.log_likelihood
        np.testing.assert_allclose(res.x[k], kf.x, rtol=1e-12)
    assert list(res.measured) == [k not in (3, 7) for k in range(12)]
    assert res.log_likelihood == pytest.approx(ll, rel=1e-12)


def test_smoother_equals_the_joint_gaussian_posterior():
    """RTS smoothing of a filtered linear-Gaussian track is exact: its means and
    covariances are the posterior of all states given all measurements, which is
    computed here directly from the joint Gaussian (one big linear solve)."""
    m = constant_velocity_model(1, dt=0.2, q=2.0, r=0.5)
    T, n = 6, 2
    x0, P0 = np.array([0.3, -1.0]), np.diag([1.0, 4.0])
    zs = RNG.normal(size=(T, 1))
    res = KalmanFilter.from_model(m, x=x0, P=P0).batch_filter(zs)
    sm = rts_smoother(res.x, res.P, m.F, m.Q)
    # the information form of p(x_1..x_T | z_1..z_T): prior x_1 ~ N(F x0, F P0 F^T + Q)
    Fi, Qi, Ri = m.F, np.linalg.inv(m.Q), np.linalg.inv(m.R)
    Lam = np.zeros((T * n, T * n))
    eta = np.zeros(T * n)
    P1 = m.F @ P0 @ m.F.T + m.Q
    Lam[:n, :n] += np.linalg.inv(P1)
    eta[:n] += np.linalg.inv(P1) @ (m.F @ x0)
    for k in range(T):
        s = slice(k * n, (k + 1) * n)
        Lam[s, s] += m.H.T @ Ri @ m.H
        eta[s] += m.H.T @ Ri @ zs[k]
        if k + 1 < T:
            s1 = slice((k + 1) * n, (k + 2) * n)
            Lam[s, s] += Fi.T @ Qi @ Fi
            Lam[s1, s1] += Qi
            Lam[s, s1] -= Fi.T @ Qi
            Lam[s1, s] -= Qi @ Fi
    cov = np.linalg.inv(Lam)
    mean = cov @ eta
    np.testing.assert_allclose(sm.x.ravel(), mean, rtol=1e-9, atol=1e-10)
    for k in range(T):
        s = slice(k * n, (k + 1) * n)
        np.testing.assert_allclose(sm.P[k], cov[s, s], rtol=1e-9, atol=1e-12)
    # the last smoothed state is the last filtered one
    np.testing.assert_allclose(sm.x[-1], res.x[-1], rtol=1e-14)


def test_constant_velocity_matrices_are_the_white_noise_acceleration_model():
    dt, q, r = 0.25, np.array([2.0, 0.5]), np.array([0.1, 0.3])
    m = constant_velocity_model(2, dt, q, r, names=["u", "v"])
    np.testing.assert_array_equal(m.F, [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]])
    for i in range(2):
        block = m.Q[np.ix_([i, i + 2], [i, i + 2])]
        np.testing.assert_allclose(block, q[i] * np.array([[dt ** 3 / 3, dt ** 2 / 2],
                                                           [dt ** 2 / 2, dt]]), rtol=1e-14)
    assert m.Q[0, 1] == m.Q[0, 3] == m.Q[1, 2] == 0.0
    np.testing.assert_array_equal(m.H, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_allclose(m.R, np.diag(r ** 2), rtol=1e-14)
    assert m.dt == dt and m.state_names == ["u", "v", "du", "dv"] and m.measurement_names == ["u", "v"]
    d = constant_velocity_model(3, 1.0, 1.0, 1.0)
    assert d.state_names[:3] == ["p0", "p1", "p2"]
    for kw, name in (({"dim": 0}, "dim"), ({"dim": 1.0}, "dim"), ({"dt": -1.0}, "dt"),
                     ({"dt": np.nan}, "dt"), ({"q": -1.0}, "q"), ({"q": np.inf}, "q"),
                     ({"r": -0.1}, "r"), ({"r": np.nan}, "r"), ({"names": ["a"]}, "names")):
        args = {"dim": 2, "dt": 0.1, "q": 1.0, "r": 1.0, **kw}
        with pytest.raises(ValueError, match=rf"^{name}: "):
            constant_velocity_model(**args)
    assert constant_velocity_model(1, 0.1, 0.0, 1.0).Q.sum() == 0.0     # q = 0 is allowed


def test_pose_model_measures_the_chosen_coordinates():
    m = pose_constant_velocity_model(0.1, 2.0, 3.0, [0.1, 0.2, 0.3], 0.05, measured=("z", "rx"))
    assert m.H.shape == (2, 12) and m.measurement_names == ["z", "rx"]
    np.testing.assert_array_equal(np.flatnonzero(m.H[0]), [2])
    np.testing.assert_array_equal(np.flatnonzero(m.H[1]), [3])
    np.testing.assert_allclose(np.diag(m.R), [0.3 ** 2, 0.05 ** 2])
    np.testing.assert_allclose(m.Q[2, 2], 2.0 * 0.1 ** 3 / 3)
    np.testing.assert_allclose(m.Q[3, 3], 3.0 * 0.1 ** 3 / 3)
    assert m.state_names[:6] == ["x", "y", "z", "rx", "ry", "rz"] and m.dt == 0.1
    for bad in (("x", "x"), (), ("w",)):
        with pytest.raises(ValueError, match=r"^measured: "):
            pose_constant_velocity_model(0.1, 1, 1, 1, 1, measured=bad)


def test_pose_measurement_takes_the_symmetric_equivalent_nearest_the_prediction():
    gear = build_gear()
    S = gear.symmetries
    R_ref = axis_angle_to_matrix([0.0, 0.02, 0.3])
    R_true = axis_angle_to_matrix([0.01, -0.03, 0.35])
    t = np.array([1.0, 2.0, 3.0])
    z = pose_to_measurement(R_true @ S[3, :3, :3], t, R_ref, symmetries=S, R_pred=R_true)
    np.testing.assert_allclose(z[:3], t)
    np.testing.assert_allclose(axis_angle_to_matrix(z[3:]) @ R_ref, R_true, atol=1e-12)
    # without a prediction, the equivalent nearest the chart's reference; (3, 3) symmetries too
    z2 = pose_to_measurement(R_true @ S[5, :3, :3], t, R_ref, symmetries=S[:, :3, :3])
    np.testing.assert_allclose(axis_angle_to_matrix(z2[3:]) @ R_ref, R_true, atol=1e-12)
    # without symmetries, the rotation as given
    z3 = pose_to_measurement(R_true, t, R_ref)
    np.testing.assert_allclose(z3[3:], matrix_to_axis_angle(R_true @ R_ref.T), atol=1e-14)


def test_recentring_moves_the_chart_and_keeps_the_pose_and_the_rates():
    R_ref = axis_angle_to_matrix([0.1, 0.0, -0.2])
    x = np.r_[1.0, 2.0, 3.0, 0.05, -0.02, 0.03, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    before = state_to_pose(x, R_ref)
    xc, R_new = recentre(x, R_ref)
    assert np.array_equal(xc[3:6], np.zeros(3)) and np.array_equal(xc[6:], x[6:])
    assert np.array_equal(xc[:3], x[:3]) and x[3] == 0.05          # the input is not touched
    np.testing.assert_allclose(R_new, before.R, atol=1e-12)
    np.testing.assert_allclose(R_new @ R_new.T, np.eye(3), atol=1e-12)
    after = state_to_pose(xc, R_new)
    np.testing.assert_allclose(after.R, before.R, atol=1e-12)
    np.testing.assert_array_equal(after.t, x[:3])
    assert after.t is not xc                                        # a copy


def test_a_pose_state_without_rates_is_a_pose_and_the_prediction_picks_the_equivalent():
    """Six entries (t, r) are enough for a pose; the symmetric equivalent is the one nearest
    the prediction where one is given, not the chart's reference (here 40 deg apart, the
    gear's 45 deg symmetry between)."""
    x6 = np.r_[1.0, 2.0, 3.0, 0.0, 0.0, 0.1]
    assert np.allclose(state_to_pose(x6, np.eye(3)).R, axis_angle_to_matrix([0, 0, 0.1]))
    assert recentre(x6, np.eye(3)).x.shape == (6,)
    S = build_gear().symmetries
    R_pred = axis_angle_to_matrix([0.0, 0.0, np.radians(40.0)])
    z = pose_to_measurement(R_pred @ S[2, :3, :3], np.zeros(3), np.eye(3), symmetries=S,
                            R_pred=R_pred)
    np.testing.assert_allclose(axis_angle_to_matrix(z[3:]), R_pred, atol=1e-12)
    z0 = pose_to_measurement(R_pred @ S[2, :3, :3], np.zeros(3), np.eye(3), symmetries=S)
    assert abs(np.degrees(z0[5])) < 22.5                 # nearest the reference instead
