"""The two-face tilt cue (estimators/pose/tilt.py) on frames of the two-face image model,
built independently of the cue (its own rasteriser, disk blurs where the cue fits Gaussians)."""
import math

import numpy as np
import pytest
import trimesh

from scenes import Microscope, build_gear
from scenes.geometry import rot_x, rot_y, rot_z
from scenes.model import ObjectModel
from estimators.pose import geodesic_deg
from estimators.pose.tilt import TwoFaceTilt

MIC = Microscope()
GEAR = build_gear()
T_XY = np.array([0.4, -0.3])


def _cap_coverage(R, face, ss=4):
    """(480, 640) area coverage of one cap of the gear under pose (R, T_XY): its
    triangles (normals along +-z in the model) projected and filled with OpenCV at ss x
    resolution, then averaged down; independent of the cue's own silhouette renderer."""
    import cv2
    from scenes.camera import project
    m = GEAR.mesh
    nz = m.face_normals[:, 2]
    tri = m.faces[(nz > 0.999) if face == "top" else (nz < -0.999)]
    uv = project(m.vertices, R, np.r_[T_XY, 0.0], MIC)
    H, W = MIC.camera.shape
    img = np.zeros((H * ss, W * ss), np.uint8)
    pts = np.round((uv[tri] + 0.5) * ss - 0.5).astype(np.int32)
    cv2.fillPoly(img, list(pts), 1)
    return img.reshape(H, ss, W, ss).mean(axis=(1, 3))


def _disk_blur(img, radius_px):
    """Geometric defocus: a uniform disk (pillbox) of the given radius, not the cue's
    Gaussian stand-in for it."""
    import cv2
    r = max(float(radius_px), 0.5)
    n = int(np.ceil(r))
    y, x = np.mgrid[-n:n + 1, -n:n + 1]
    k = (np.hypot(x, y) <= r).astype(np.float64)
    return cv2.filter2D(img.astype(np.float64), -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def two_face_frame(R, near, blur_px, seed=0, noise=0.01):
    """A 640x480 frame of two caps' coverages each blurred by its own outline's defocus
    (near face by blur_px, far face by blur_px + h tan(theta_c') inside the object): the
    slab where both overlap, the two crescents where one does. Built without the cue's
    code: its own rasteriser and a disk blur where the cue fits Gaussians."""
    far = "top" if near == "bottom" else "bottom"
    opt = MIC.optics
    far_extra = 11.2 * math.tan(math.asin(opt.na_condenser / opt.n_object)) / MIC.um_per_px
    bn = _disk_blur(_cap_coverage(R, near), blur_px)
    bf = _disk_blur(_cap_coverage(R, far), blur_px + far_extra)
    img = 1.0 + 0.15 * bn * bf - 0.55 * bn * (1 - bf) - 0.35 * bf * (1 - bn)
    rng = np.random.default_rng(seed)
    return (1000 * (img + noise * rng.standard_normal(img.shape))).astype(np.float32)


def test_the_caps_and_the_far_faces_extra_blur():
    cue = TwoFaceTilt(GEAR, MIC)
    assert cue.height_um == pytest.approx(11.2, abs=1e-6)
    theta = math.asin(MIC.optics.na_condenser / MIC.optics.n_object)
    assert cue.far_extra_px == pytest.approx(11.2 * math.tan(theta) / MIC.um_per_px)


@pytest.mark.parametrize("near", ["bottom", "top"])
def test_a_tilt_is_found_from_the_untilted_start_with_its_sign(near):
    spin = rot_z(math.radians(12.0))
    R_true = rot_x(math.radians(-4.0)) @ rot_y(math.radians(5.0)) @ spin
    frame = two_face_frame(R_true, near, blur_px=6.0)
    cue = TwoFaceTilt(GEAR, MIC)
    r = cue.measure(frame, spin, T_XY, near)
    assert r.valid, r.reason
    assert geodesic_deg(r.R, R_true) < 1.0, (r.delta_deg, geodesic_deg(spin, R_true))
    assert r.twin_ratio < 0.9 and r.gain > 0.3
    # the same frame read with the other face near: the mirror twin (tilt sign flipped)
    other = "top" if near == "bottom" else "bottom"
    w = cue.measure(frame, spin, T_XY, other)
    twin = rot_x(math.radians(4.0)) @ rot_y(math.radians(-5.0)) @ spin
    assert geodesic_deg(w.R, twin) < geodesic_deg(w.R, R_true)


def test_an_untilted_frame_stays_untilted_and_a_flat_one_is_rejected():
    spin = rot_z(math.radians(-20.0))
    cue = TwoFaceTilt(GEAR, MIC)
    r = cue.measure(two_face_frame(spin, "bottom", blur_px=2.0, seed=3), spin, T_XY, "bottom")
    assert geodesic_deg(r.R, spin) < 0.6
    # no object in the frame: nothing to gain over the start
    flat = np.full((480, 640), 1000.0, np.float32) + np.random.default_rng(1).normal(0, 5, (480, 640))
    f = cue.measure(flat.astype(np.float32), spin, T_XY, "bottom")
    assert not f.valid and "gains" in f.reason
    blank = np.zeros((480, 640), np.float32)
    b = cue.measure(blank, spin, T_XY, "bottom")
    assert not b.valid and "blank" in b.reason


def test_bad_input_is_named():
    cue = TwoFaceTilt(GEAR, MIC)
    with pytest.raises(ValueError, match="near"):
        cue.measure(np.zeros((480, 640)), np.eye(3), T_XY, "middle")
    with pytest.raises(ValueError, match="frame"):
        cue.measure(np.zeros((480, 640, 3)), np.eye(3), T_XY, "top")
    with pytest.raises(ValueError, match="scale"):
        TwoFaceTilt(GEAR, MIC, scale=0.0)
    with pytest.raises(ValueError, match="steps_deg"):
        TwoFaceTilt(GEAR, MIC, steps_deg=())
    ball = ObjectModel(mesh=trimesh.creation.icosphere(subdivisions=2, radius=5.0),
                       feature_names=["c"], feature_points=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="two flat faces"):
        TwoFaceTilt(ball, MIC)
