import numpy as np
import pytest
import trimesh

from scenes import Microscope, build_gear, euler_zyx_to_matrix
from scenes.geometry import rot_z
from scenes.model import ObjectModel
from estimators.pose.orientation import (TemplateOrientationEstimator, estimate_orientation,
                                         canonical_rotation, symmetric_geodesic_deg, mask_iou)
from estimators.pose.registration import mirror_twin
from estimators.pose.silhouette import SilhouetteRenderer

MIC = Microscope()
GEAR = build_gear()
REND = SilhouetteRenderer(GEAR)
EST = TemplateOrientationEstimator(GEAR, MIC)
EST_WIDE = TemplateOrientationEstimator(GEAR, MIC, step_deg=2.0, directions="axes+diagonals")


def observed(R, t, model=GEAR):
    r = REND if model is GEAR else SilhouetteRenderer(model)
    return r.render(R, t, MIC, shape=MIC.camera.shape, fill_holes=True)


def err_pair(res, R_true, sym=GEAR.symmetries):
    """Errors (deg, modulo symmetry) of the estimate and of its twin."""
    return (symmetric_geodesic_deg(res.R, R_true, sym), symmetric_geodesic_deg(res.R_twin, R_true, sym))


T_TRUE = np.array([1.3, -0.7, 2.0])


@pytest.mark.parametrize("est", [EST, EST_WIDE], ids=["axes", "axes+diagonals"])
def test_eq9_pose_from_identity(est):
    R_true = euler_zyx_to_matrix(-2.2081, 2.1893, -0.6422)
    res = est.update(observed(R_true, T_TRUE), np.eye(3), np.array([0.0, 0.0, 2.0]))
    e, e_twin = err_pair(res, R_true)
    assert res.success
    assert min(e, e_twin) < 1.0
    # the tilt (2.3 deg) is observable, its sign is not: detected and reported
    assert res.ambiguous and "ambiguity" in res.message
    assert abs(res.score - res.twin_score) < 2e-3
    assert 4.0 < res.twin_distance_deg < 5.2
    assert np.allclose(res.t[:2], T_TRUE[:2], atol=0.1 * MIC.um_per_px)
    assert res.t[2] == 2.0
    assert res.score > 0.99


@pytest.mark.parametrize("angles,start", [
    ((5.0, 10.0, 0.0), (3.0, 8.0, 2.0)),        # 10 deg tilt from a nearby pose
    ((20.0, -15.0, 8.0), (18.0, -12.0, 6.0)),   # 17 deg tilt
    ((5.0, 10.0, 0.0), (0.0, 0.0, 0.0)),        # 10 deg tilt from identity
])
def test_larger_tilts_converge(angles, start):
    R_true = euler_zyx_to_matrix(*angles)
    R0 = euler_zyx_to_matrix(*start)
    est = EST if start != (0.0, 0.0, 0.0) else EST_WIDE
    res = est.update(observed(R_true, T_TRUE), R0, np.zeros(3))
    e, e_twin = err_pair(res, R_true)
    assert min(e, e_twin) < 1.0
    # the member kept is the one nearer the start, and here that is the truth
    if start != (0.0, 0.0, 0.0):
        assert e < 1.0 and res.ambiguous


def test_trust_region_and_start_score_gate():
    """``max_move_deg`` confines the search to a ball around the start; a start
    template scoring below ``min_start_score`` is returned unsearched."""
    R_true = euler_zyx_to_matrix(5.0, 10.0, 0.0)
    R0 = euler_zyx_to_matrix(3.0, 8.0, 2.0)          # 3.3 deg from the truth
    M = observed(R_true, T_TRUE)
    free = EST.update(M, R0, np.zeros(3))
    assert symmetric_geodesic_deg(free.R, R_true, GEAR.symmetries) < 1.0
    boxed = EST.update(M, R0, np.zeros(3), max_move_deg=1.0)
    move = symmetric_geodesic_deg(boxed.R, R0, GEAR.symmetries)
    assert move <= 1.0 + 1e-6 and boxed.score < free.score
    assert move > 0.5                                  # it went as far as it was let
    start = EST.update(M, R0, np.zeros(3), max_move_deg=1e-3)
    assert start.score < boxed.score < free.score
    skipped = EST.update(M, R0, np.zeros(3), min_start_score=0.999)
    assert skipped.n_polls == 0 and not skipped.success and "not searched" in skipped.message
    np.testing.assert_allclose(skipped.R, R0)
    assert abs(skipped.score - start.score) < 0.02      # the start, scored at full resolution
    searched = EST.update(M, R0, np.zeros(3), min_start_score=0.5)
    assert searched.n_polls > 0 and searched.score == free.score
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="min_start_score"):
            EST.update(M, R0, np.zeros(3), min_start_score=bad)
        with pytest.raises(ValueError, match="max_move_deg"):
            EST.update(M, R0, np.zeros(3), max_move_deg=bad)


def test_twin_kept_when_start_is_near_it():
    R_true = euler_zyx_to_matrix(5.0, 10.0, 0.0)
    R_twin = mirror_twin(R_true)
    R0 = euler_zyx_to_matrix(0.5, 0.3, 0.2) @ R_twin
    res = EST.update(observed(R_true, T_TRUE), R0, np.zeros(3))
    e, e_twin = err_pair(res, R_true)
    assert res.ambiguous and e_twin < 1.0 and e > 15.0


def test_flat_in_plane_rotation_is_not_ambiguous():
    R_true = rot_z(np.radians(7.0))
    res = EST.update(observed(R_true, T_TRUE), rot_z(np.radians(5.5)), np.zeros(3))
    assert symmetric_geodesic_deg(res.R, R_true, GEAR.symmetries) < 0.5
    assert not res.ambiguous and res.twin_distance_deg < 0.6


def test_canonical_pose_uses_symmetries():
    S = GEAR.symmetries
    assert symmetric_geodesic_deg(rot_z(np.radians(45.0)), np.eye(3), S) < 1e-6
    R = euler_zyx_to_matrix(50.0, 3.0, 1.0)
    Rc = canonical_rotation(R, S)
    assert symmetric_geodesic_deg(Rc, R, S) < 1e-6
    assert np.isclose(np.degrees(np.arccos((np.trace(Rc) - 1) / 2)),
                      np.degrees(np.arccos((np.trace(euler_zyx_to_matrix(5.0, 3.0, 1.0)) - 1) / 2)),
                      atol=0.5)
    R_true = euler_zyx_to_matrix(50.0, 3.0, 1.0)
    res = EST.update(observed(R_true, T_TRUE), euler_zyx_to_matrix(50.3, 2.8, 1.2), np.zeros(3))
    ang = np.degrees(np.arccos(np.clip((np.trace(res.R_canonical) - 1) / 2, -1, 1)))
    assert ang < 10.0  # the 50 deg in-plane angle is reported as about 5 deg
    assert symmetric_geodesic_deg(res.R_canonical, res.R, S) < 1e-6


def test_asymmetric_model_twin_is_rejected():
    # a frustum with its small top face off-centre: mirroring z changes the outline
    pts = np.array([[-8, -8, -4], [8, -8, -4], [8, 8, -4], [-8, 8, -4],
                    [2, -3, 4], [8, -3, 4], [8, 3, 4], [2, 3, 4.0]])
    hull = trimesh.convex.convex_hull(pts)
    model = ObjectModel(mesh=hull, feature_names=[], feature_points=np.zeros((0, 3)))
    R_true = euler_zyx_to_matrix(10.0, 12.0, -6.0)
    M = observed(R_true, np.zeros(3), model)
    res = estimate_orientation(M, euler_zyx_to_matrix(9.0, 11.0, -5.0), np.zeros(3), model, MIC)
    assert symmetric_geodesic_deg(res.R, R_true) < 1.0
    assert not res.ambiguous and res.twin_score < res.score - 0.01


@pytest.mark.parametrize("flip", [False, True])
def test_end_to_end_from_brightfield_frame(flip):
    """Synthetic brightfield frame -> filled contour -> template orientation."""
    import cv2
    from estimators.pose.contour import extract_contour
    R_true = euler_zyx_to_matrix(20.0, -15.0, 8.0)
    cov = REND.render(R_true, T_TRUE, MIC, shape=MIC.camera.shape, mode="coverage",
                      supersample=4).astype(float)
    ga, gb = cv2.GaussianBlur(cov, (0, 0), 1.2), cv2.GaussianBlur(cov, (0, 0), 3.0)
    img = 1000 * (1 - 0.02 * gb + (-0.8 if flip else 0.8) * (ga - gb))
    img += np.random.default_rng(5).normal(0, 10, img.shape)
    c = extract_contour(img)
    res = EST_WIDE.update(c.mask, np.eye(3), np.zeros(3), centroid=c.centroid)
    assert min(err_pair(res, R_true)) < 1.0
    assert np.allclose(res.t[:2], T_TRUE[:2], atol=0.5 * MIC.um_per_px)


def test_mask_iou():
    m = np.zeros((10, 10), bool)
    m[2:6, 2:6] = True
    cov = np.zeros((2, 10, 10), np.float32)
    cov[0][2:6, 2:6] = 1
    cov[1][2:6, 4:8] = 1
    assert np.allclose(mask_iou(cov, m), [1.0, 8 / 24])
    assert np.isclose(mask_iou(cov[1], m), 8 / 24)


def test_bad_input():
    M = observed(np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        EST.update(M[:100], np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="2-D"):
        EST.update(M[None], np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="empty"):
        EST.update(np.zeros_like(M), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="rotation"):
        EST.update(M, 2 * np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="translation"):
        EST.update(M, np.eye(3), np.zeros(2))
    with pytest.raises(ValueError, match="translation"):
        EST.update(M, np.eye(3), np.array([np.nan, 0.0, 0.0]))
    # an unknown depth passes through
    assert np.isnan(EST.update(M, np.eye(3), np.array([0.0, 0.0, np.nan])).t[2])
    with pytest.raises(ValueError, match="directions"):
        TemplateOrientationEstimator(GEAR, MIC, directions="random")
    with pytest.raises(ValueError, match="step_deg"):
        TemplateOrientationEstimator(GEAR, MIC, step_deg=-1)
    with pytest.raises(ValueError, match="min_step_deg"):
        TemplateOrientationEstimator(GEAR, MIC, step_deg=0.1, min_step_deg=0.5)
    with pytest.raises(ValueError, match="coarse_scale"):
        TemplateOrientationEstimator(GEAR, MIC, coarse_scale=0.3)
    with pytest.raises(TypeError, match="microscope"):
        TemplateOrientationEstimator(GEAR, None)
    with pytest.raises(ValueError, match="symmetries"):
        symmetric_geodesic_deg(np.eye(3), np.eye(3), np.zeros((2, 2, 5)))


def test_expmap_batch_is_rodrigues_for_every_vector():
    from estimators.pose.orientation import expmap_batch
    from scenes.geometry import axis_angle_to_matrix, rot_x
    W = np.random.default_rng(2).normal(0.0, 1.0, (20, 3))
    W = np.vstack([W, np.zeros(3), [np.pi / 3, 0.0, 0.0]])
    R = expmap_batch(W)
    for w, r in zip(W, R):                                   # float rounding of a few products
        assert np.allclose(r, axis_angle_to_matrix(w), rtol=0, atol=1e-12)
    assert np.allclose(R[-2], np.eye(3), atol=0) and np.allclose(R[-1], rot_x(np.pi / 3), atol=1e-12)
