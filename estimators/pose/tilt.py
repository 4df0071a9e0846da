"""Out-of-plane tilt of a two-faced transparent object from one brightfield frame.

The silhouette templates of :mod:`.orientation` match a filled contour; on a
transparent gear several micrometres from focus the contour is a blurred
halo that matches no silhouette (templates rejected on the bench's rendered
frames), and a tilt of a few degrees changes the silhouette by a pixel or
two. What does change visibly is the relation of the object's two flat faces
(the caps of an extruded prism such as the gear): tilted by theta, the
projections of the top and bottom cap are shifted against each other by
h sin(theta) (h the height: 1.6 um, 21 px, at 8 deg on the default gear), and
the face nearer to the focal plane shows a sharp outline where the farther
one is blurred.

Image model (geometric optics under Koehler illumination, the light going
from the condenser through the far face to the near face and on to the focal
plane): each cap's projected coverage blurred by the defocus of its own
outline, the near face's by a disk of radius r (its distance to the focal
plane times the tangent of the condenser cone in water), the far face's by
r + h tan(theta_c') (the cone inside the object over its height). With b_n,
b_f those blurred coverages, the frame is fitted per candidate pose by least
squares on four columns:

    I ~ c0 + c1 b_n b_f + c2 b_n (1 - b_f) + c3 b_f (1 - b_n)

(the slab where a ray crosses both faces: no net deflection; the crescent
where it crosses only the near face and a wall; the crescent where it
crosses only the far face and a wall: each with its own brightness, fitted,
so a frame's gain and defocus contrast do not matter). Blurs are Gaussian
with sigma = r / 2 (the disk's second moment), on a grid of ``scale`` of the
frame's resolution.

The mirror twin (sign of the tilt)
----------------------------------
The caps' outlines alone are the same for the pose and its mirror twin (the
top cap's projection of one is the bottom cap's of the other). The blurs
tell them apart: which outline is sharp. The fit at pose R with the near
face swapped is the fit of the twin, so ``twin_ratio`` (residual of the
estimate over its twin's) < 1 says the frame prefers the sign found. Which
face is near the focal plane is an input (``near``: the tracker knows its
stage against the calibration); with the wrong one the twin is returned.

Checked on the bench's ``rotate-and-translate`` frames (tilt up to 9 deg,
from the untilted pose at the true spin and position, near face from the
truth; results/benchmarks/tilt.md, ``tools/tilt_study.py``): accepted on 16
of 30 frames, rotation error 1.7 deg mean (2.6 max) against 7.2 deg for the
untilted start, the twin ratio 0.46-0.76 (the right sign) on all of them;
where the near face is 3 um or more from focus the fit explains hardly more
than the untilted pose (``gain`` < 0.1) and the frame is rejected. About
50 ms per call (some 60 templates at a third of the resolution). The same
on the path-traced frames of that trajectory (15 of 30, 1.8 deg).
:class:`estimators.tracker.PaperTracker` uses it with ``tilt_cue=True`` (off
by default) where the templates are rejected.

Regime: the model is geometric optics of a thick, strongly refracting body
(the gear: 11 um of IP-L in water, tens of radians of phase), which the
bench's ray-traced frames are. On a weak phase object whose frames follow
the transport-of-intensity equation (``estimators.synthetic``: the edges are
bipolar lines, not regions) it does not hold: it fits some of those frames
well at a wrong tilt, and the gates do not catch it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import cv2
import numpy as np

from scenes.camera import Microscope

from .orientation import expmap_batch
from .silhouette import SilhouetteRenderer, projected_bbox, window_around

__all__ = ["TiltResult", "TwoFaceTilt"]


def _other(face: str) -> str:
    return "top" if face == "bottom" else "bottom"


@dataclass(frozen=True)
class TiltResult:
    """What :meth:`TwoFaceTilt.measure` found.

    Attributes
    ----------
    valid : bool
        The fit explains the frame better than the start by ``min_gain`` and
        prefers its sign over the twin's by ``max_twin_ratio``.
    R : (3, 3) ndarray
        The start rotated about the world x and y axes by ``delta_deg``.
    delta_deg : (2,) ndarray
        The tilt change found, deg about world x and y.
    gain : float
        1 - residual / residual at the start pose (0: no better).
    twin_ratio : float
        Residual of the estimate over its mirror twin's (< 1: this sign).
    blur_px : float
        The near face's blur radius fitted, frame px.
    n_templates : int
    reason : str
        Empty when valid.
    """

    valid: bool
    R: np.ndarray
    delta_deg: np.ndarray
    gain: float
    twin_ratio: float
    blur_px: float
    n_templates: int
    reason: str = ""


class TwoFaceTilt:
    """Tilt of an object with two parallel flat faces, by the two-face image model.

    Parameters
    ----------
    model : ObjectModel
        Its mesh must have flat faces with outward normals along +z and -z of
        the model frame (the caps of an extrusion along z).
    microscope : Microscope
    scale : float
        Grid of the fit, a fraction of the frame's resolution (0 < scale <= 1).
    blur_grid_px : sequence of float
        Candidate blur radii of the near face's outline, frame px.
    steps_deg : sequence of float
        Compass steps of the search (the 4 neighbours about world x and y per
        poll, recentred on the best until none is better, then the next step).
    min_gain : float
        Least relative residual drop against the start for a valid result.
    max_twin_ratio : float
        Largest residual ratio of the estimate over its twin for a valid result.
    margin_px : float
        Window margin around the projected object, frame px.
    normal_tol : float
        Cap faces: |n_z| >= 1 - normal_tol.
    """

    def __init__(self, model, microscope: Microscope, *, scale: float = 1.0 / 3.0,
                 blur_grid_px=(2.0, 6.0, 12.0, 20.0), steps_deg=(2.0, 1.0, 0.5),
                 min_gain: float = 0.1, max_twin_ratio: float = 0.8, margin_px: float = 40.0,
                 normal_tol: float = 1e-3):
        if not isinstance(microscope, Microscope):
            raise TypeError(f"microscope: expected scenes.camera.Microscope, got {type(microscope).__name__}")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale: expected a grid fraction in (0, 1], got {scale!r}")
        if not blur_grid_px or min(blur_grid_px) < 0:
            raise ValueError(f"blur_grid_px: expected radii >= 0 px, got {blur_grid_px!r}")
        if not steps_deg or min(steps_deg) <= 0:
            raise ValueError(f"steps_deg: expected positive steps, got {steps_deg!r}")
        mesh = getattr(model, "mesh", model)
        V = np.asarray(mesh.vertices, float)
        Fc = np.asarray(mesh.faces, np.int64)
        N = np.asarray(mesh.face_normals, float)
        up, down = N[:, 2] >= 1 - normal_tol, N[:, 2] <= -(1 - normal_tol)
        if not up.any() or not down.any():
            raise ValueError("model: no two flat faces with normals along +z and -z of the model "
                             "frame (the tilt cue needs the caps of an extrusion along z)")
        z_top = float(np.median(V[Fc[up]].reshape(-1, 3)[:, 2]))
        z_bot = float(np.median(V[Fc[down]].reshape(-1, 3)[:, 2]))
        if not z_top > z_bot:
            raise ValueError(f"model: the +z face (z = {z_top:g}) is not above the -z face (z = {z_bot:g})")
        self.height_um = z_top - z_bot
        self.z_top, self.z_bot = z_top, z_bot
        self.microscope = microscope
        self.scale = float(scale)
        self.blur_grid_px = tuple(float(b) for b in blur_grid_px)
        self.steps_deg = tuple(float(s) for s in steps_deg)
        self.min_gain, self.max_twin_ratio = float(min_gain), float(max_twin_ratio)
        self.margin_px = float(margin_px)
        self._vertices = V

        def cap(sel, flip):
            f, n = Fc[sel], N[sel]
            if flip:
                f, n = f[:, ::-1], -n
            return SilhouetteRenderer(SimpleNamespace(vertices=V, faces=f, face_normals=n))
        # each cap in both windings: rendered as front-facing whichever way it looks
        self._caps = {("top", True): cap(up, True), ("top", False): cap(up, False),
                      ("bottom", True): cap(down, False), ("bottom", False): cap(down, True)}
        opt = microscope.optics
        theta_in = math.asin(min(opt.na_condenser / opt.n_object, 1.0))
        # the far face's outline is blurred by the cone inside the object over its height
        self.far_extra_px = self.height_um * math.tan(theta_in) / microscope.um_per_px

    # ---------------------------------------------------------------- model
    def _coverages(self, R, t_xy, face, win):
        """(K, h, w) coverage of ``face`` ("top"/"bottom") at K poses on the fit grid."""
        front = bool(np.median(R[:, 2, 2]) > 0)     # the model's +z turned away from the objective
        rend = self._caps[(face, front)]
        t = np.c_[np.repeat(np.asarray(t_xy, float)[None, :2], len(R), axis=0), np.zeros(len(R))]
        return rend.render_batch(R, t, self.microscope, window=win, mode="coverage",
                                 supersample=2, scale=self.scale)

    def _blur(self, stack, radius_px):
        s = max(radius_px * self.scale / 2.0, 0.3)
        out = np.empty_like(stack)
        for k in range(len(stack)):
            cv2.GaussianBlur(stack[k], (0, 0), s, dst=out[k], borderType=cv2.BORDER_REPLICATE)
        return out

    @staticmethod
    def _residuals(y, cols):
        """Least-squares residual of y on [1, cols...] per candidate; cols (K, C, P)."""
        K, C, P = cols.shape
        X = np.concatenate([np.ones((K, 1, P), cols.dtype), cols], axis=1).astype(np.float64)
        G = np.einsum("kip,kjp->kij", X, X)
        b = np.einsum("kip,p->ki", X, y)
        G += np.eye(C + 1)[None] * (1e-9 * np.trace(G, axis1=1, axis2=2)[:, None, None] + 1e-12)
        c = np.linalg.solve(G, b[..., None])[..., 0]
        return float(y @ y) - np.einsum("ki,ki->k", c, b)

    def _fit(self, y, R, t_xy, near, blur, win, cover=None):
        """Residuals of the K poses R at one near-face blur; ``cover`` (near, far)
        coverages from :meth:`_cover` when already rendered."""
        cn, cf = self._cover(R, t_xy, near, win) if cover is None else cover
        bn = self._blur(cn, blur).reshape(len(cn), -1)
        bf = self._blur(cf, blur + self.far_extra_px).reshape(len(cf), -1)
        cols = np.stack([bn * bf, bn * (1 - bf), bf * (1 - bn)], axis=1)
        return self._residuals(y, cols)

    def _cover(self, R, t_xy, near, win):
        """(near, far) caps' coverages of the K poses R."""
        return self._coverages(R, t_xy, near, win), self._coverages(R, t_xy, _other(near), win)

    def _best_blur(self, y, R1, t_xy, near, win):
        """(blur, residual, (near, far) coverages) of one pose over the blur grid (one render)."""
        cover = self._cover(R1[None], t_xy, near, win)
        res = [float(self._fit(y, R1[None], t_xy, near, b, win, cover)[0]) for b in self.blur_grid_px]
        k = int(np.argmin(res))
        return self.blur_grid_px[k], res[k], cover

    # ---------------------------------------------------------------- measure
    def measure(self, frame, R, t_xy, near: str) -> TiltResult:
        """The tilt about world x and y that best explains ``frame`` near pose (R, t_xy).

        Parameters
        ----------
        frame : (H, W) ndarray
            The brightfield frame.
        R : (3, 3) ndarray
            Start rotation (its rotation about the optical axis is kept).
        t_xy : (2,) array-like
            The object's position, um (as the tracker's t).
        near : {"top", "bottom"}
            The model cap (+z or -z face) nearer to the focal plane.
        """
        if near not in ("top", "bottom"):
            raise ValueError(f"near: expected 'top' or 'bottom', got {near!r}")
        img = np.asarray(frame)
        if img.ndim != 2:
            raise ValueError(f"frame: expected a 2-D image, got shape {img.shape}")
        R = np.asarray(R, float)
        t = np.r_[np.asarray(t_xy, float)[:2], 0.0]
        box = projected_bbox(self._vertices, R, t, self.microscope)
        r0, c0, hh, ww = window_around(box, self.margin_px, img.shape)
        crop = img[r0:r0 + hh, c0:c0 + ww].astype(np.float32)
        w_s, h_s = max(int(round(ww * self.scale)), 8), max(int(round(hh * self.scale)), 8)
        small = cv2.resize(crop, (w_s, h_s), interpolation=cv2.INTER_AREA)
        y = small.astype(np.float64).ravel()
        y = y - y.mean()
        if not np.isfinite(y).all() or float(y @ y) <= 0.0:
            return TiltResult(False, R.copy(), np.zeros(2), 0.0, math.nan, math.nan, 0,
                              "frame: blank or non-finite in the object's window")
        # the grid of the fit: the crop's pixels on the scaled frame grid
        win = (int(round(r0 * self.scale)), int(round(c0 * self.scale)), h_s, w_s)
        n = 0
        # the near face's blur at the start pose
        blur, res0, _ = self._best_blur(y, R, t, near, win)
        n += len(self.blur_grid_px)
        # compass search about world x and y at the current blur, then the blur again
        # at the estimate; repeated while the blur changes (a wrong tilt looks
        # blurrier: the start's blur is too wide for the tilted pose)
        d = np.zeros(2)
        best = res0
        # the 4 axis neighbours (the 8 of a 3 x 3 square: the same estimates on the
        # rotate-translate frames in 1.8 times the time)
        offs = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)], float)
        for _round in range(3):
            for step in self.steps_deg:
                while np.max(np.abs(d)) <= 15.0:
                    cand = d[None] + offs * step
                    Rs = expmap_batch(np.c_[np.radians(cand), np.zeros(len(cand))]) @ R
                    res = self._fit(y, Rs, t, near, blur, win)
                    n += len(res)
                    k = int(np.argmin(res))
                    if res[k] >= best:
                        break
                    best, d = float(res[k]), cand[k]
            R_best = expmap_batch(np.r_[np.radians(d), 0.0][None])[0] @ R
            new_blur, best, cover = self._best_blur(y, R_best, t, near, win)
            n += len(self.blur_grid_px)
            if new_blur == blur:
                break
            blur = new_blur
        # the twin: the same caps with the near face swapped (no new render)
        twin = float(self._fit(y, R_best[None], t, _other(near), blur, win, cover[::-1])[0])
        n += 1
        gain = 1.0 - best / res0 if res0 > 0 else 0.0
        ratio = best / twin if twin > 0 else math.inf
        reason = ""
        if gain < self.min_gain:
            reason = f"the two-face fit gains {gain:.3f} < {self.min_gain:g} over the start (a frame too far from focus)"
        elif ratio > self.max_twin_ratio:
            reason = f"the mirror twin fits as well (ratio {ratio:.3f} > {self.max_twin_ratio:g})"
        elif np.max(np.abs(d)) > 15.0:
            reason = f"the tilt ran off by {np.max(np.abs(d)):.1f} deg"
        return TiltResult(not reason, R_best, d.copy(), float(gain), float(ratio), float(blur), n, reason)
