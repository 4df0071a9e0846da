"""The TIE phase map and the phase boundary of extract_contour.

The frames obey the transport-of-intensity equation by construction:
``I = I0 (1 + c laplacian(G * thickness))`` with ``c`` of the sign of
``-dz`` (an object denser than its medium), plus noise.
"""
import cv2
import numpy as np
import pytest

from scenes import Microscope, build_gear, euler_zyx_to_matrix
from estimators.pose.contour import extract_contour
from estimators.pose.phase import tie_phase
from estimators.pose.silhouette import SilhouetteRenderer
from estimators.synthetic import tie_frame

MIC = Microscope()
GEAR = build_gear()


def gear_cov(R, t):
    return SilhouetteRenderer(GEAR).render(R, t, MIC, shape=MIC.camera.shape, mode="coverage",
                                           supersample=4)


def test_tie_phase_inverts_a_laplacian():
    yy, xx = np.mgrid[:200, :240]
    phi = np.exp(-((xx - 117.0) ** 2 + (yy - 93.0) ** 2) / (2 * 12.0 ** 2))
    lap = cv2.Laplacian(phi, cv2.CV_64F, ksize=1)
    psi = tie_phase(lap, reg_px=2000.0)
    # away from the zero frequency the inverse is exact: compare shapes, not offsets
    a, b = psi - psi[0, 0], phi - phi[0, 0]
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.999
    assert abs(a.max() / b.max() - 1) < 0.05
    # strong regularisation damps a large plateau (the documented trade-off)
    assert np.ptp(tie_phase(lap, reg_px=5.0)) < 0.5 * np.ptp(psi)


@pytest.mark.parametrize("c,sign", [(3.0, 1), (-3.0, -1)], ids=["near-side", "far-side"])
def test_phase_boundary_fills_the_silhouette_and_reads_the_side(c, sign):
    R, t = euler_zyx_to_matrix(12.0, 6.0, -3.0), np.array([0.8, -0.6, 0.0])
    cov = gear_cov(R, t)
    img = tie_frame(cov, c=c, seed=1)
    res = extract_contour(img, boundary="phase")
    assert res.valid and res.boundary == "phase"
    gt = cov > 0.5
    iou = (gt & res.mask).sum() / (gt | res.mask).sum()
    assert iou > 0.93
    rows, cols = np.nonzero(gt)
    # the inverse Laplacian integrates the noise twice (1/f^2): at 1 % pixel noise
    # the centroid scatters by about 0.25 px (0.52 px at worst over six seeds)
    assert np.hypot(*(res.centroid - [cols.mean(), rows.mean()])) < 0.75
    assert res.phase_sign == sign and res.phase_snr > 5
    # the other rules report no phase
    zc = extract_contour(img)
    assert zc.phase_sign == 0 and np.isnan(zc.phase_snr)


@pytest.mark.parametrize("shape", [(300, 310), (301, 311), (300, 311)])
def test_phase_mask_on_the_half_grid_whatever_the_parity(shape):
    """_phase_mask on crops of odd and even sizes: the half grid (padded to even,
    averaged 2x2, interpolated back) gives the full grid's mask within a pixel's
    worth of area and no shift."""
    from estimators.pose.contour import _phase_mask
    R, t = euler_zyx_to_matrix(12.0, 6.0, -3.0), np.array([0.8, -0.6, 0.0])
    cov = gear_cov(R, t)
    rows, cols = np.nonzero(cov > 0.5)
    r0, c0 = rows.min() - 30, cols.min() - 30
    crop = (tie_frame(cov, c=3.0, seed=3) - 1000.0)[r0:r0 + shape[0], c0:c0 + shape[1]]
    region = cv2.dilate((cov > 0.5).astype(np.uint8), np.ones((9, 9), np.uint8))
    region = region[r0:r0 + shape[0], c0:c0 + shape[1]]
    assert crop.shape == shape
    full, s1, _ = _phase_mask(crop, region, 3, 800.0, 50.0, scale=1)
    half, s2, _ = _phase_mask(crop, region, 3, 800.0, 50.0, scale=2)
    assert full.shape == half.shape == shape and s1 == s2 == 1
    assert (full ^ half).sum() < 0.01 * full.sum()
    m1, m2 = cv2.moments(full, True), cv2.moments(half, True)
    assert abs(m1["m10"] / m1["m00"] - m2["m10"] / m2["m00"]) < 0.15
    assert abs(m1["m01"] / m1["m00"] - m2["m01"] / m2["m00"]) < 0.15
    with pytest.raises(ValueError, match="phase_scale"):
        _phase_mask(crop, region, 3, 800.0, 50.0, scale=3)


def test_phase_on_the_half_grid_matches_the_full_grid():
    """The default phase grid (2x2-averaged, interpolated back) gives the mask of the
    full-resolution map to a fraction of a pixel, through extract_contour."""
    R, t = euler_zyx_to_matrix(12.0, 6.0, -3.0), np.array([0.8, -0.6, 0.0])
    cov = gear_cov(R, t)
    img = tie_frame(cov, c=3.0, seed=3)
    full = extract_contour(img, boundary="phase", phase_scale=1)
    half = extract_contour(img, boundary="phase")
    assert full.boundary == half.boundary == "phase"
    assert (full.mask ^ half.mask).sum() < 0.01 * full.mask.sum()
    assert np.hypot(*(full.centroid - half.centroid)) < 0.2
    assert half.phase_sign == full.phase_sign == 1
    gt = cov > 0.5
    assert (gt & half.mask).sum() / (gt | half.mask).sum() > 0.93
    # the detected region (rims and halos) holds the mask
    assert np.all(half.region_bbox[:2] <= half.bbox[:2]) and np.all(half.region_bbox[2:] >= half.bbox[2:])
    assert half.region_bbox[2] - half.region_bbox[0] > half.bbox[2] - half.bbox[0]
    with pytest.raises(ValueError, match="phase_scale"):
        extract_contour(img, boundary="phase", phase_scale=3)


def test_phase_boundary_under_uneven_contrast():
    """Contrast growing fourfold across the object (uneven defocus): the plateau
    is uneven too, and Otsu's level still puts the mask on the silhouette."""
    R, t = np.eye(3), np.zeros(3)
    cov = gear_cov(R, t)
    img = tie_frame(cov, c=3.0, noise=8.0, seed=2)
    ramp = np.linspace(0.4, 1.6, img.shape[1])[None, :]
    img = 1000.0 + (img - 1000.0) * ramp           # contrast grows from left to right
    rows, cols = np.nonzero(cov > 0.5)
    truth = np.array([cols.mean(), rows.mean()])
    ph = extract_contour(img, boundary="phase")
    assert ph.valid and ph.boundary == "phase"
    assert np.hypot(*(ph.centroid - truth)) < 1.0
    assert abs(ph.area / (cov > 0.5).sum() - 1) < 0.15


def test_phase_boundary_bad_input():
    img = tie_frame(gear_cov(np.eye(3), np.zeros(3)))
    with pytest.raises(ValueError, match="phase_reg_px"):
        extract_contour(img, boundary="phase", phase_reg_px=0.0)
    with pytest.raises(ValueError, match="reg_px"):
        tie_phase(img, reg_px=-1.0)
    with pytest.raises(ValueError, match="pad_px"):
        tie_phase(img, pad_px=-2)
    with pytest.raises(ValueError, match="2-D"):
        tie_phase(np.zeros(10))
    bad = img.copy()
    bad[2, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        tie_phase(bad)


@pytest.mark.parametrize("c,sign", [(3.0, 1), (-3.0, -1)])
def test_phase_side_reads_the_side_inside_a_given_silhouette(c, sign):
    from estimators.pose.phase import phase_side
    R, t = euler_zyx_to_matrix(5.0, 3.0, 0.0), np.array([0.4, 0.2, 0.0])
    cov = gear_cov(R, t)
    img = tie_frame(cov, c=c, seed=4)
    s, snr = phase_side(img, cov > 0.5)
    assert s == sign and snr > 5
    # no object in the mask: no sign
    s0, q0 = phase_side(img, np.zeros(img.shape, bool))
    assert s0 == 0 and np.isnan(q0)


def test_phase_side_bad_input():
    from estimators.pose.phase import phase_side
    img = tie_frame(gear_cov(np.eye(3), np.zeros(3)))
    with pytest.raises(ValueError, match="mask"):
        phase_side(img, np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="margin_px"):
        phase_side(img, img > 1000, margin_px=0)
    with pytest.raises(ValueError, match="background"):
        phase_side(img, img > 1000, background=float("nan"))


def test_phase_side_snr_on_pure_noise():
    """The null distribution the snr cut (3, estimators.depth.phase_side) relies on:
    on frames of white noise the snr rarely passes 3 and never 6."""
    from estimators.pose.phase import phase_side
    sil = gear_cov(euler_zyx_to_matrix(10.0, 3.0, 1.0), np.array([0.5, -0.3, 0.0])) > 0.5
    q = np.array([phase_side(1000.0 + np.random.default_rng(s).normal(0.0, 10.0, sil.shape), sil)[1]
                  for s in range(60)])
    assert np.all(np.isfinite(q))
    assert np.mean(q >= 3.0) < 0.12 and q.max() < 6.0
    assert 0.5 < np.median(q) < 1.6
