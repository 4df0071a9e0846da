import cv2
import numpy as np
import pytest
import shapely.geometry as sg
import shapely.ops as so

from scenes import Microscope, build_gear, euler_zyx_to_matrix
from estimators.pose.contour import extract_contour, REFERENCE_POINTS
from estimators.pose.silhouette import SilhouetteRenderer
from estimators.synthetic import dog_frame

MIC = Microscope()
GEAR = build_gear()


brightfield = dog_frame    # the DoG brightfield look (estimators.synthetic)


def exact_filled_silhouette(model, R, t, mic):
    """Shapely polygon of the filled outer silhouette (union of projected triangles), px."""
    X = model.mesh.vertices @ R.T + t
    s = mic.K[0, 0]
    cu, cv = mic.camera.center
    uv = np.stack([X[:, 0] * s + cu, X[:, 1] * s + cv], 1)
    u = so.unary_union([p for p in (sg.Polygon(uv[f]) for f in model.mesh.faces) if p.area > 1e-9])
    return sg.Polygon(u.exterior)


def gear_frame(R, t, seed=0, **kw):
    cov = SilhouetteRenderer(GEAR).render(R, t, MIC, shape=MIC.camera.shape, mode="coverage",
                                          supersample=4)
    return brightfield(cov, seed=seed, **kw)


@pytest.mark.parametrize("angles,t,flip", [
    ((-2.2081, 2.1893, -0.6422), (1.37, -0.83, 0.0), False),
    ((17.0, 12.0, -5.0), (-3.11, 2.42, 0.0), True),
    ((0.0, 35.0, 20.0), (2.5, 1.05, 0.0), False),
])
def test_centroid_matches_analytic_silhouette(angles, t, flip):
    R = euler_zyx_to_matrix(*angles)
    t = np.array(t)
    poly = exact_filled_silhouette(GEAR, R, t, MIC)
    res = extract_contour(gear_frame(R, t, seed=3, flip=flip))
    assert res.valid and res.reason == "" and not res.touches_border
    assert np.hypot(*(res.centroid - [poly.centroid.x, poly.centroid.y])) < 0.5
    # filled mask close to the true silhouette (the zero crossing sits on the edge)
    assert res.boundary == "zero_crossing"
    assert abs(res.area / poly.area - 1) < 0.01
    assert res.mask.dtype == bool and res.mask.shape == MIC.camera.shape
    assert res.contour.ndim == 2 and res.contour.shape[1] == 2
    assert 8 < res.noise_sigma < 12  # true noise 10
    # contour points lie on the mask boundary, inside the image
    assert res.contour[:, 0].min() >= 0 and res.contour[:, 1].max() < MIC.camera.height


@pytest.mark.parametrize("kw,tol_px", [
    (dict(noise=60.0), 0.5), (dict(rim=0.2), 0.5), (dict(sig_a=2.5, sig_b=6.0), 0.5),
    (dict(sig_a=4.0, sig_b=9.0), 0.5), (dict(interior=0.1), 0.5),
    (dict(rim=0.15, noise=20.0), 1.0),   # rim peak ~2 noise sigmas: near the detection limit
], ids=["noise6%", "weak-rim", "defocus", "strong-defocus", "interior10%", "weak-and-noisy"])
def test_robust_to_appearance(kw, tol_px):
    R, t = euler_zyx_to_matrix(10.0, 8.0, -4.0), np.array([0.9, 1.1, 0.0])
    poly = exact_filled_silhouette(GEAR, R, t, MIC)
    res = extract_contour(gear_frame(R, t, seed=2, **kw))
    assert res.valid
    assert np.hypot(*(res.centroid - [poly.centroid.x, poly.centroid.y])) < tol_px
    assert abs(res.area / poly.area - 1) < 0.03


def test_boundary_rules():
    R, t = np.eye(3), np.zeros(3)
    poly = exact_filled_silhouette(GEAR, R, t, MIC)
    img = gear_frame(R, t, seed=1)
    zc = extract_contour(img)
    ridge = extract_contour(img, boundary="ridge")
    outer = extract_contour(img, boundary="outer")
    assert ridge.boundary_shift_px > 1 and outer.boundary_shift_px == 0
    assert outer.area > ridge.area and outer.area > zc.area
    assert abs(ridge.area / poly.area - 1) < 0.05
    assert abs(zc.area / poly.area - 1) < abs(ridge.area / poly.area - 1)
    for r in (ridge, outer):
        assert np.allclose(r.centroid, zc.centroid, atol=0.3)


def test_opaque_blob_falls_back_from_zero_crossing():
    yy, xx = np.mgrid[:160, :200]
    disk = (np.hypot(xx - 97.3, yy - 81.6) < 40).astype(float)
    img = 1000 - 600 * cv2.GaussianBlur(disk, (0, 0), 1.5)
    img += np.random.default_rng(0).normal(0, 5, img.shape)
    res = extract_contour(img)
    assert res.valid and res.boundary == "half_level"
    assert np.allclose(res.centroid, [97.3, 81.6], atol=0.3)
    assert abs(res.area / (np.pi * 40 ** 2) - 1) < 0.03
    assert extract_contour(img, boundary="outer").area > 1.2 * res.area


def test_otsu_of_a_crop_as_of_its_frame():
    """``otsu_pixels``: a crop's Otsu threshold counts the frame's pixels beyond it as
    background like its border, so it is the whole frame's, not the crop's own."""
    from skimage.filters import threshold_otsu
    from estimators.pose.contour import _otsu
    rng = np.random.default_rng(3)
    f = np.abs(rng.normal(0.0, 1.0, (480, 640))) + 0.5          # background energy
    yy, xx = np.mgrid[:480, :640]
    r = np.hypot(xx - 320.0, yy - 240.0)
    f += 40.0 * np.exp(-((r - 90.0) / 12.0) ** 2) + 8.0 * (r < 90)   # a rim and a faint interior
    whole = float(threshold_otsu(f))
    crop = f[240 - 140:240 + 140, 320 - 140:320 + 140]
    own, as_frame = float(threshold_otsu(crop)), _otsu(crop, f.size)
    assert abs(own - whole) > 1.0                                 # the crop alone differs
    assert abs(as_frame - whole) < 0.05 * abs(own - whole)
    assert _otsu(crop, None) == own and _otsu(crop, crop.size) == own
    img = gear_frame(euler_zyx_to_matrix(5, 3, 1), np.array([0.7, 0.2, 0]), seed=2)
    with pytest.raises(ValueError, match="otsu_pixels"):
        extract_contour(img, threshold="otsu", otsu_pixels=0)


def test_otsu_and_flat_field_agree():
    R, t = euler_zyx_to_matrix(5, 3, 1), np.array([0.7, 0.2, 0])
    img = gear_frame(R, t, seed=2)
    a = extract_contour(img)
    b = extract_contour(img, threshold="otsu")
    c = extract_contour(img, background=np.full(img.shape, 1000.0))
    for r in (b, c):
        assert r.valid
        assert np.hypot(*(r.centroid - a.centroid)) < 0.5


def c_shape(shape=(200, 240)):
    """A thick 'C' (annulus with a gap): its centroid lies outside the shape."""
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    cx, cy = 121.3, 98.6
    r = np.hypot(xx - cx, yy - cy)
    ang = np.degrees(np.arctan2(yy - cy, xx - cx))
    return ((r > 30) & (r < 60) & (np.abs(ang) > 40)).astype(float)


def test_reference_points_non_convex():
    m = c_shape()
    img = brightfield(m, seed=4)
    res = extract_contour(img, reference="distance_max")
    assert res.valid
    assert set(res.points) == set(REFERENCE_POINTS)
    rows, cols = np.nonzero(m)
    assert np.allclose(res.centroid, [cols.mean(), rows.mean()], atol=0.5)

    def inside(p):
        return bool(m[int(round(p[1])), int(round(p[0]))])

    assert not inside(res.points["centroid"])            # the centroid falls in the hole
    assert inside(res.points["distance_max"])             # the inscribed-circle centre does not
    assert np.array_equal(res.reference_point, res.points["distance_max"])
    # the minimum enclosing circle of the C is centred near the C's centre
    assert np.hypot(*(res.points["enclosing_circle"] - [121.3, 98.6])) < 3


def test_blank_frame_is_invalid():
    rng = np.random.default_rng(0)
    for img in (np.full((120, 160), 1000.0), 1000 + rng.normal(0, 10, (120, 160))):
        res = extract_contour(img)
        assert not res.valid and "no object" in res.reason
        assert np.all(np.isnan(res.centroid)) and not res.mask.any()


def test_object_touching_border_is_flagged():
    t = np.array([MIC.field_of_view_um[0] / 2 - 4.0, 0.0, 0.0])  # hangs over the right edge
    res = extract_contour(gear_frame(np.eye(3), t))
    assert res.touches_border and not res.valid
    assert "border" in res.reason
    assert np.isfinite(res.centroid).all()


def test_integer_frames_work():
    R, t = np.eye(3), np.array([0.4, 0.3, 0.0])
    img = np.clip(gear_frame(R, t, seed=5), 0, 4095).astype(np.uint16)
    res = extract_contour(img)
    poly = exact_filled_silhouette(GEAR, R, t, MIC)
    assert res.valid and np.hypot(*(res.centroid - [poly.centroid.x, poly.centroid.y])) < 0.5


def test_bad_input():
    img = np.full((50, 50), 100.0)
    with pytest.raises(ValueError, match="2-D"):
        extract_contour(np.zeros((4, 50, 50)))
    with pytest.raises(ValueError, match="dtype"):
        extract_contour(np.zeros((50, 50), bool))
    with pytest.raises(ValueError, match="dtype"):
        extract_contour(np.zeros((50, 50), complex))
    bad = img.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        extract_contour(bad)
    with pytest.raises(ValueError, match="reference"):
        extract_contour(img, reference="middle")
    with pytest.raises(ValueError, match="boundary"):
        extract_contour(img, boundary="inner")
    with pytest.raises(ValueError, match="threshold"):
        extract_contour(img + np.eye(50) * 50, threshold="li")
    with pytest.raises(ValueError, match="sigma"):
        extract_contour(img, sigma=0)
    with pytest.raises(ValueError, match="background"):
        extract_contour(img, background=np.zeros((10, 10)))
    with pytest.raises(ValueError, match="closing_radius"):
        extract_contour(img, closing_radius=-1)
    with pytest.raises(ValueError, match="too small"):
        extract_contour(np.zeros((4, 4)))
