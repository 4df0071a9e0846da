import numpy as np
import pytest
from scipy.stats import multivariate_normal

from scenes import build_gear
from scenes.geometry import axis_angle_to_matrix
from estimators.pose.kalman import (predict, update, KalmanFilter, rts_smoother,
                                    constant_velocity_model, pose_constant_velocity_model,
                                    pose_to_measurement, state_to_pose, recentre)
from estimators.pose.orientation import symmetric_geodesic_deg


def test_class_and_pure_functions_agree():
    m = constant_velocity_model(2, dt=0.1, q=0.5, r=0.3)
    rng = np.random.default_rng(0)
    zs = rng.normal(size=(20, 2)).cumsum(0)
    kf = KalmanFilter.from_model(m, x=np.zeros(4), P=10 * np.eye(4))
    x, P = np.zeros(4), 10 * np.eye(4)
    for z in zs:
        x, P = predict(x, P, m.F, m.Q)
        kf.predict()
        x, P, y, S, K, ll = update(x, P, z, m.R, m.H)
        kf.update(z)
        assert np.allclose(kf.x, x) and np.allclose(kf.P, P)
        assert np.allclose(kf.y, y) and np.allclose(kf.S, S) and np.allclose(kf.K, K)
        assert np.isclose(kf.log_likelihood, ll)
    res = KalmanFilter.from_model(m, x=np.zeros(4), P=10 * np.eye(4)).batch_filter(zs)
    assert np.allclose(res.x[-1], x) and np.allclose(res.P[-1], P)


def test_static_state_is_the_running_mean():
    # Q = 0, a vague prior: the posterior mean is the mean of the measurements
    zs = np.array([1.0, 3.0, 2.0, 6.0, -1.0])
    x, P = np.zeros(1), np.array([[1e12]])
    for k, z in enumerate(zs):
        x, P = predict(x, P, np.eye(1), np.zeros((1, 1)))
        x, P, *_ = update(x, P, [z], np.array([[4.0]]), np.eye(1))
        assert np.isclose(x[0], zs[:k + 1].mean(), atol=1e-6)
        assert np.isclose(P[0, 0], 4.0 / (k + 1), rtol=1e-6)


def test_log_likelihood_and_gain():
    x, P = np.array([1.0, -2.0]), np.array([[2.0, 0.3], [0.3, 1.0]])
    H, R = np.array([[1.0, 0.5]]), np.array([[0.25]])
    z = np.array([0.7])
    r = update(x, P, z, R, H)
    S = H @ P @ H.T + R
    assert np.allclose(r.S, S)
    assert np.allclose(r.K, P @ H.T @ np.linalg.inv(S))
    assert np.isclose(r.log_likelihood, multivariate_normal(mean=H @ x, cov=S).logpdf(z))
    # Joseph form equals the simple form for the optimal gain
    assert np.allclose(r.P, (np.eye(2) - r.K @ H) @ P)


def test_constant_velocity_track_is_smoothed():
    dt, n = 0.05, 200
    rng = np.random.default_rng(1)
    t = np.arange(n) * dt
    truth = np.stack([2.0 + 3.0 * t, -1.0 + 1.5 * t, 0.5 - 2.0 * t], 1)   # um, um/s
    sigma = 0.3
    zs = truth + rng.normal(0, sigma, truth.shape)
    m = constant_velocity_model(3, dt, q=1e-3, r=sigma, names=["x", "y", "z"])
    kf = KalmanFilter.from_model(m, x=np.r_[zs[0], 0, 0, 0], P=np.diag([sigma ** 2] * 3 + [25.0] * 3))
    res = kf.batch_filter(zs)
    raw = np.sqrt(np.mean((zs[50:] - truth[50:]) ** 2))
    filt = np.sqrt(np.mean((res.x[50:, :3] - truth[50:]) ** 2))
    assert filt < 0.4 * raw
    assert np.allclose(res.x[-1, 3:], [3.0, 1.5, -2.0], atol=0.3)   # velocity recovered
    sm = rts_smoother(res.x, res.P, m.F, m.Q)
    smooth = np.sqrt(np.mean((sm.x[50:, :3] - truth[50:]) ** 2))
    assert smooth < filt
    # dropped frames (NaN rows) are skipped, not fatal
    zs2 = zs.copy()
    zs2[10:15] = np.nan
    res2 = KalmanFilter.from_model(m, x=np.r_[zs[0], 0, 0, 0], P=np.eye(6)).batch_filter(zs2)
    assert not res2.measured[10:15].any() and np.all(np.isfinite(res2.x))


def test_pose_model_tracks_rotation_through_symmetry():
    gear = build_gear()
    dt, n = 0.04, 150
    w = np.array([0.0, 0.0, 0.8])          # rad/s about z: 275 deg in all, through 45 deg symmetries
    R_ref = np.eye(3)
    rng = np.random.default_rng(2)
    m = pose_constant_velocity_model(dt, q_pos=1e-3, q_rot=1e-3, r_pos=[0.05, 0.05, 0.3],
                                     r_rot=np.radians(0.5))
    assert m.F.shape == (12, 12) and m.H.shape == (6, 12)
    kf = KalmanFilter.from_model(m, x=np.zeros(12), P=np.diag([0.01] * 6 + [1.0] * 6))
    raw_err, filt_err = [], []
    S = gear.symmetries[:8, :3, :3]
    for k in range(n):
        R_true = axis_angle_to_matrix(w * k * dt)
        t_true = np.array([0.1 * k * dt, 0.0, 0.0])
        noise = axis_angle_to_matrix(rng.normal(0, np.radians(0.5), 3))
        # the estimator reports an arbitrary symmetric equivalent
        R_meas = noise @ R_true @ S[rng.integers(8)]
        kf.predict()
        R_pred, _ = state_to_pose(kf.x, R_ref)
        z = pose_to_measurement(R_meas, t_true + rng.normal(0, 0.05, 3), R_ref,
                                symmetries=gear.symmetries, R_pred=R_pred)
        kf.update(z)
        R_est, t_est = state_to_pose(kf.x, R_ref)
        kf.x, R_ref = recentre(kf.x, R_ref)   # keep the rotation chart at the estimate
        assert np.allclose(state_to_pose(kf.x, R_ref).R, R_est)
        if k >= 30:
            raw_err.append(symmetric_geodesic_deg(R_meas, R_true, gear.symmetries))
            filt_err.append(symmetric_geodesic_deg(R_est, R_true, gear.symmetries))
    assert np.mean(filt_err) < 0.6 * np.mean(raw_err)
    assert np.isclose(kf.x[11], 0.8, atol=0.05)      # angular rate about z recovered


def test_bad_shapes_and_values():
    x, P, F, Q = np.zeros(2), np.eye(2), np.eye(2), np.eye(2)
    with pytest.raises(ValueError, match="P"):
        predict(x, np.eye(3), F, Q)
    with pytest.raises(ValueError, match="F"):
        predict(x, P, np.eye(3), Q)
    with pytest.raises(ValueError, match="x"):
        predict(np.zeros((2, 2)), P, F, Q)
    with pytest.raises(ValueError, match="B, u"):
        predict(x, P, F, Q, B=np.eye(2))
    with pytest.raises(ValueError, match="H"):
        update(x, P, np.zeros(1), np.eye(1), np.eye(2))
    with pytest.raises(ValueError, match="R"):
        update(x, P, np.zeros(1), np.eye(2), np.ones((1, 2)))
    with pytest.raises(ValueError, match="NaN"):
        update(x, P, np.array([np.nan]), np.eye(1), np.ones((1, 2)))
    with pytest.raises(ValueError, match="positive definite"):
        update(x, np.zeros((2, 2)), np.zeros(1), np.zeros((1, 1)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="dim_x"):
        KalmanFilter(0, 1)
    with pytest.raises(ValueError, match="zs"):
        KalmanFilter(2, 1).batch_filter(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="dt"):
        constant_velocity_model(2, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="r"):
        constant_velocity_model(2, 0.1, 1.0, 0.0)
    with pytest.raises(ValueError, match="measured"):
        pose_constant_velocity_model(0.1, 1, 1, 1, 1, measured=("x", "w"))
    with pytest.raises(ValueError, match="x"):
        state_to_pose(np.zeros(3), np.eye(3))
    # column vectors are accepted
    r = update(np.zeros((2, 1)), P, np.zeros((1, 1)), np.eye(1), np.ones((1, 2)))
    assert r.x.shape == (2,)
