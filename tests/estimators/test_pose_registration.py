import numpy as np
import pytest

from scenes import Microscope, build_gear, euler_zyx_to_matrix, project
from estimators.pose.registration import (register_orthographic, register_features,
                                          simulate_clicks, mirror_twin, geodesic_deg)

MIC = Microscope()
GEAR = build_gear()
X = GEAR.feature_points          # 32 tooth corners, top and bottom faces
TOP = X[X[:, 2] > 0]              # 16 coplanar points

POSES = [((-2.2081, 2.1893, -0.6422), (1.2, -3.4, 5.0)),
         ((30.0, -20.0, 15.0), (-4.0, 2.0, 0.0)),
         ((170.0, 60.0, -75.0), (0.5, 0.5, -2.0))]


@pytest.mark.parametrize("angles,t", POSES)
def test_noiseless_recovery(angles, t):
    R, t = euler_zyx_to_matrix(*angles), np.array(t)
    uv = project(X, R, t, MIC)
    r = register_orthographic(X, uv, MIC, t_z=-7.5)
    assert r.success and not r.planar and not r.ambiguous
    assert geodesic_deg(r.R, R) < 1e-6
    assert np.allclose(r.t[:2], t[:2], atol=1e-9)
    assert r.t[2] == -7.5 and r.t_z_observable is False
    assert r.rms_px < 1e-8
    assert np.allclose(r.R.T @ r.R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r.R), 1)
    assert len(r.candidates) == 2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_clicks(seed):
    R, t = euler_zyx_to_matrix(-2.2081, 2.1893, -0.6422), np.array([1.2, -3.4, 0.0])
    uv = simulate_clicks(X, R, t, MIC, sigma_px=1.0, seed=seed)
    r = register_orthographic(X, uv, MIC)
    assert geodesic_deg(r.R, R) < 0.5
    assert np.all(np.abs(r.t[:2] - t[:2]) < 0.05)          # um, ~0.7 px
    # rms of 2-D residuals ~ sqrt(2) sigma sqrt((2N - 5) / 2N)
    assert 1.0 < r.rms_px < 1.8
    assert np.allclose(r.residuals_px, uv - project(X, r.R, r.t, MIC))
    assert 0.6 < r.sigma_px < 1.4


def test_mirror_twin_projects_planar_points_identically():
    R, t = euler_zyx_to_matrix(10.0, 8.0, -5.0), np.array([2.0, 1.0, 0.0])
    Rt = mirror_twin(R, (0, 0, 1))
    assert np.isclose(np.linalg.det(Rt), 1.0) and geodesic_deg(R, Rt) > 5
    # the top face lies on z = 5.6: the twin needs t' = t + 2c (R n)_xy
    c = TOP[0, 2]
    tt = t.copy()
    tt[:2] += 2 * c * R[:2, 2]
    assert np.allclose(project(TOP, R, t, MIC), project(TOP, Rt, tt, MIC), atol=1e-9)
    # for the mid-plane symmetric gear D R D equals D R H with n = z
    D = np.diag([1.0, 1, -1])
    assert np.allclose(Rt, D @ R @ D)
    # ... but with correspondences across both faces the twin does not fit
    assert not np.allclose(project(X, R, t, MIC), project(X, Rt, t, MIC), atol=0.5)


def test_planar_ambiguity_resolved_by_prior():
    R, t = euler_zyx_to_matrix(10.0, 8.0, -5.0), np.array([2.0, 1.0, 0.0])
    Rt = mirror_twin(R)
    uv = project(TOP, R, t, MIC)
    for prior, want in ((R, R), (Rt, Rt)):
        r = register_orthographic(TOP, uv, MIC, R_prior=prior)
        assert r.planar and r.ambiguous and r.distinct
        assert "ambiguity" in r.message
        assert geodesic_deg(r.R, want) < 1e-5
        assert r.rms_px < 1e-6
        a, b = r.candidates
        assert abs(a.rms_px - b.rms_px) < 1e-6
        assert {round(geodesic_deg(a.R, R), 3), round(geodesic_deg(b.R, R), 3)} == \
            {0.0, round(geodesic_deg(Rt, R), 3)}


def test_twin_rejected_when_points_are_not_planar():
    # small tilt, top and bottom corners: the twin is 11.2 um * sin(tilt) off
    R, t = euler_zyx_to_matrix(-2.2081, 2.1893, -0.6422), np.zeros(3)
    uv = simulate_clicks(X, R, t, MIC, sigma_px=0.3, seed=4)
    r = register_orthographic(X, uv, MIC, R_prior=mirror_twin(R))
    assert not r.ambiguous
    assert geodesic_deg(r.R, R) < 0.5   # the wrong prior is overruled by the data


def test_register_named_features_and_unknown_depth():
    R, t = euler_zyx_to_matrix(12.0, -6.0, 3.0), np.array([0.5, -1.5, 0.0])
    names = [f"t{k:02d}_tip_a_top" for k in (0, 2, 4, 6)] + [f"t{k:02d}_tip_b_bot" for k in (1, 3, 5)]
    uv = project(GEAR.feature_points[GEAR.feature_index(names)], R, t, MIC)
    r = register_features(GEAR, names, uv, MIC, t_z=np.nan)
    assert geodesic_deg(r.R, R) < 1e-6 and np.isnan(r.t[2])
    with pytest.raises(ValueError, match="no such feature"):
        register_features(GEAR, names[:-1] + ["t99_tip_a_top"], uv, MIC)


def test_simulate_clicks_statistics_and_seed():
    R, t = euler_zyx_to_matrix(5, 5, 5), np.zeros(3)
    pts = np.repeat(X, 100, axis=0)
    a = simulate_clicks(pts, R, t, MIC, sigma_px=2.0, seed=7)
    b = simulate_clicks(pts, R, t, MIC, sigma_px=2.0, seed=np.random.default_rng(7))
    assert np.array_equal(a, b)
    err = a - project(pts, R, t, MIC)
    assert abs(err.std() - 2.0) < 0.1 and abs(err.mean()) < 0.1
    r = simulate_clicks(X, R, t, MIC, sigma_px=0.5, seed=1, round_to_pixel=True)
    assert np.array_equal(r, np.round(r))
    assert np.allclose(simulate_clicks(X, R, t, MIC, sigma_px=0.0), project(X, R, t, MIC))


def test_degenerate_and_bad_input():
    R, t = np.eye(3), np.zeros(3)
    uv = project(X, R, t, MIC)
    with pytest.raises(ValueError, match="at least 4"):
        register_orthographic(X[:3], uv[:3], MIC)
    line = np.stack([np.linspace(0, 5, 6), np.zeros(6), np.zeros(6)], 1)
    with pytest.raises(ValueError, match="collinear"):
        register_orthographic(line, project(line, R, t, MIC), MIC)
    same = np.zeros((5, 3))
    with pytest.raises(ValueError, match="collinear"):
        register_orthographic(same, project(same, R, t, MIC), MIC)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        register_orthographic(X[:, :2], uv, MIC)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        register_orthographic(X, uv[:, :1], MIC)
    with pytest.raises(ValueError, match="clicks"):
        register_orthographic(X, uv[:-1], MIC)
    bad = uv.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        register_orthographic(X, bad, MIC)
    with pytest.raises(TypeError, match="microscope"):
        register_orthographic(X, uv, None)
    with pytest.raises(ValueError, match="R_prior"):
        register_orthographic(X, uv, MIC, R_prior=np.eye(2))
    with pytest.raises(ValueError, match="sigma_px"):
        register_orthographic(X, uv, MIC, sigma_px=-1)
    with pytest.raises(ValueError, match="sigma_px"):
        simulate_clicks(X, R, t, MIC, sigma_px=-1)
