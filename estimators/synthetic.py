"""Synthetic brightfield frames for the estimators' tests and benchmarks (no renderer).

:func:`dog_frame` and :func:`tie_frame` make one frame from a coverage map (an
absorbing-rim look with one blur, and a pure phase object obeying the
transport-of-intensity equation). The rest is the tracker's scene:

The gear's silhouette (coverage) gets a brightfield rim, a signed difference
of Gaussians (dark rim, bright halo) plus a 3 % interior attenuation, blurred
by a defocus that grows with the depth of the gear's **top face** under each
pixel, ``sigma = S0 + BETA |depth|`` px (spatially varying: a tilted gear is
sharper on one side), plus Gaussian noise. The gear rides the stage: its top
face is at the focal plane at stage 0 (flat pose); the focal plane moves k
(about 0.88) um per um of stage. The local features are the top-face
corners, whose depth the frames encode; the gear is thin (5 um), so that its
outline is the top face's (a full-height gear's silhouette is the envelope
of its top and bottom faces, whose corners are then not on the outline).

These frames model an absorbing rim, for which the contour's zero crossing
is the edge (pass ``contour_params={"boundary": "zero_crossing", ...}`` to
:class:`estimators.tracker.PaperTracker`); rendered frames of the
transparent gear obey the transport-of-intensity equation instead.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from scenes import GearSpec, Microscope, build_gear, euler_zyx_to_matrix
from scenes.camera import project
from scenes.geometry import axis_angle_to_matrix
from .pose.registration import simulate_clicks
from .pose.silhouette import SilhouetteRenderer
from .protocol import Clicks

MIC = Microscope()
GEAR = build_gear(GearSpec(height=5.0))   # a thin gear: the top face makes the outline
REND = SilhouetteRenderer(GEAR)
K_AX = MIC.optics.axial_scale
HALF = GEAR.info["height"] / 2.0
TZ0 = -HALF                       # top face in focus at stage 0 (flat pose)
S0, BETA = 0.6, 1.2               # defocus blur law, px and px/um
LEVELS = np.array([0.6, 1.0, 1.5, 2.2, 3.2, 4.6, 6.6, 9.5, 13.5])
BG = 1000.0

# the calibration scene: static, tilted 3 deg; an up-and-down stage scan
R_CAL = euler_zyx_to_matrix(12.0, 2.5, -1.5)
T_CAL_XY = np.array([0.6, -0.4])
S_CAL = np.r_[np.linspace(-8.0, 8.0, 41), np.linspace(8.0, -8.0, 41)]


def dog_frame(coverage, seed=0, noise=10.0, bg=1000.0, rim=0.8, sig_a=1.2, sig_b=3.0,
              interior=0.02, flip=False):
    """Brightfield-like frame (float64) of an object from its coverage map, one blur.

    The edge gets a signed difference of Gaussians of the silhouette (a dark
    rim on one side, a bright halo on the other; ``flip`` swaps them, as
    defocus through focus does), the interior an attenuation ``interior``
    (2 %), plus seeded Gaussian noise of std ``noise``.
    """
    cov = np.asarray(coverage, np.float64)
    ga = cv2.GaussianBlur(cov, (0, 0), sig_a)
    gb = cv2.GaussianBlur(cov, (0, 0), sig_b)
    s = -1.0 if flip else 1.0
    img = bg * (1 - interior * gb + s * rim * (ga - gb))
    return img + np.random.default_rng(seed).normal(0.0, noise, img.shape)


def tie_frame(coverage, c=3.0, blur=2.0, bg=1000.0, noise=10.0, seed=0):
    """A frame (float64) of a uniform slab of footprint ``coverage`` that obeys the TIE.

    ``I = I0 (1 + c laplacian(G_blur * footprint))`` plus seeded Gaussian
    noise: a pure phase object at defocus of sign ``-sign(c)``
    (:mod:`estimators.pose.phase`).
    """
    thick = cv2.GaussianBlur(np.asarray(coverage, np.float64), (0, 0), blur)
    lap = cv2.Laplacian(thick, cv2.CV_64F, ksize=1)
    img = bg * (1.0 + c * lap)
    return img + np.random.default_rng(seed).normal(0.0, noise, img.shape)


def world_t(t_xy, s):
    return np.array([t_xy[0], t_xy[1], TZ0 + s])


def true_depths(R, t, s):
    """Depth of every model feature relative to the focal plane (um)."""
    zw = GEAR.feature_points @ R[2] + t[2]
    return zw - MIC.focal_plane_z(s)


def render(R, t, s, seed=0, noise=5.0, rim=0.8, absorb=0.03):
    """A synthetic brightfield frame of the gear at pose (R, t) and stage s.

    ``absorb``: the interior attenuation (0.03). With ``absorb=0`` the frame
    is a pure phase object's: the difference of Gaussians is a band-passed
    Laplacian of the footprint, as the transport-of-intensity equation gives
    for a slab (its inverse Laplacian is a filled plateau), which is what the
    tracker's default contour, the phase boundary, expects.
    """
    H, W = MIC.camera.shape
    uvv = project(REND.vertices, R, t, MIC)
    c0, r0 = (np.floor(uvv.min(0)) - 60).astype(int)
    c1, r1 = (np.ceil(uvv.max(0)) + 60).astype(int)
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, W), min(r1, H)
    win = (r0, c0, r1 - r0, c1 - c0)
    cov = REND.render(R, t, MIC, window=win, mode="coverage", supersample=2).astype(np.float32)
    # depth of the top-face plane under each pixel
    gv, gu = np.mgrid[r0:r1, c0:c1]
    xy = np.stack([(gu - MIC.camera.center[0]) * MIC.um_per_px - t[0],
                   (gv - MIC.camera.center[1]) * MIC.um_per_px - t[1]], -1)
    A = R[:2, :2]
    rhs = xy - HALF * R[:2, 2]
    m = rhs @ np.linalg.inv(A).T                      # model (x, y) on the top plane
    depth = m @ R[2, :2] + HALF * R[2, 2] + t[2] - MIC.focal_plane_z(s)
    sig = np.clip(S0 + BETA * np.abs(depth), LEVELS[0], LEVELS[-1]).astype(np.float32)
    j = np.clip(np.searchsorted(LEVELS, sig) - 1, 0, len(LEVELS) - 2)
    w = (sig - LEVELS[j]) / (LEVELS[j + 1] - LEVELS[j])
    lo = np.zeros_like(cov)
    hi = np.zeros_like(cov)
    used = np.unique(j)
    for q in np.union1d(used, used + 1):
        sd = LEVELS[q]
        sa = math.hypot(1.0, sd)
        ga = cv2.GaussianBlur(cov, (0, 0), sa)
        gb = cv2.GaussianBlur(cov, (0, 0), 2.5 * sa)
        img_q = BG * (1.0 - absorb * gb + rim / sa * (ga - gb))
        lo = np.where(j == q, img_q, lo)
        hi = np.where(j + 1 == q, img_q, hi)
    img = np.full((H, W), BG, np.float64)
    img[r0:r1, c0:c1] = (1 - w) * lo + w * hi
    img += np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 4095).astype(np.uint16)


def clicks_for(R, t, seed, faces=("top", "bot")):
    """8 clicked tooth-tip corners, 1 px noise: 4 on the top face and 4 on the bottom
    (non-coplanar: the registration rules out the mirror twin), or 8 on the top face."""
    names = []
    for face in faces:
        sel = GEAR.select(f"*_tip_*_{face}")
        n = 8 // len(faces)
        off = 0 if face == "top" else 2
        names += [sel[(off + i * len(sel) // n) % len(sel)] for i in range(n)]
    P = GEAR.feature_points[GEAR.feature_index(names)]
    return Clicks(names=names, uv=simulate_clicks(P, R, t, MIC, sigma_px=1.0, seed=seed))


def sequence(T=40, turns=(15, 30)):
    """Stage triangle below focus (the contour's best range on these frames), a slow
    3-D rotation (tilt 2-4 deg about a turning axis, spin 0.3 deg/frame), x-y drift.
    ``turns``: the frames where the stage reverses."""
    k = np.arange(T)
    s = np.interp(k, [0, turns[0], turns[1], T - 1], [-0.9, -0.2, -0.7, -0.4])
    poses = []
    for i in k:
        axis = np.array([math.cos(0.05 * i), math.sin(0.05 * i), 0.0])
        tilt = math.radians(3.0 + 1.0 * math.sin(0.1 * i))
        R = axis_angle_to_matrix(axis * tilt) @ euler_zyx_to_matrix(12.0 + 0.3 * i, 0.0, 0.0)
        t = world_t(T_CAL_XY + np.array([0.01 * i, 0.006 * i]), s[i])
        poses.append((R, t))
    return s, poses
