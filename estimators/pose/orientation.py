"""3-D orientation by online model-based templates (paper section II-E.3).

Templates are silhouettes of the CAD model rendered *online* at small relative
rotations of +-dtheta about the current estimate, matched with the filled
extracted contour of the current frame; the angle step shrinks until it falls
below a tolerance (a compass / pattern search on SO(3)).

Choices
-------
- **Score: intersection over union** of the template's pixel coverage T
  (anti-aliased along u, see :mod:`.silhouette`) and the filled observed mask
  M: ``IoU = sum(T M) / (sum T + sum M - sum(T M))``. The paper matches
  templates with the *filled* contour, so a region score is the natural one;
  it uses every boundary pixel at once, needs no contour correspondence, and
  coverage makes it move continuously with the pose. Templates are rendered
  with holes filled (the observed mask has the bore filled too).
- **Moves**: left perturbations ``R' = exp(h d) R`` about world axes (x, y:
  out-of-plane tilts; z: in-plane rotation), ``d`` in the 6 axis directions
  and, with ``directions="axes+diagonals"``, the 12 pairwise diagonals (which
  follow oblique valleys; 3x the templates, for a first frame far from the
  answer, e.g. with ``step_deg=2``). Each poll
  renders all candidates and the current pose in one batch; a per-axis
  parabola through the (-h, 0, +h) scores proposes one combined move to its
  vertex, scored with the next poll. The best candidate is taken if it
  raises the IoU, otherwise the step is halved.
- **Translation**: t_xy is not searched; each template is placed so that its
  silhouette centroid falls on the observed mask's centroid (paper II-E.1:
  the 2-D position comes from the contour). The centroid offset of the
  silhouette from the projected model origin is re-measured from the current
  template at every poll. t_z passes through unchanged (not observable).
- **Coarse to fine**: steps above ``fine_step_deg`` are scored on a 2x
  downsampled grid (``coarse_scale``; the observed mask is area-averaged
  onto it, not re-binarised, which would bias the tilt by ~0.3 deg), the
  rest at full resolution. The defaults (dtheta = 0.5 deg halved down to
  0.1 deg, all on the coarse grid) are for frame-to-frame tracking; for a
  first frame far from the answer use ``step_deg=2`` and
  ``directions="axes+diagonals"``.

Ambiguities, detected and reported
----------------------------------
- Symmetry: poses R and R S (S in ``model.symmetries``) look the same.
  ``R_canonical`` is the equivalent closest to ``reference`` (identity by
  default); errors should be measured modulo the symmetries
  (:func:`symmetric_geodesic_deg`).
- Mirror twin: under parallel projection the silhouette of D R H (D =
  diag(1, 1, -1), H the model's mirror through its z = 0 plane) is the
  silhouette of R applied to the mirrored model. For a model symmetric about
  that plane (the gear: a prism centred on z = 0) it is *identical*: the
  *sign* of the out-of-plane tilt cannot be read from a binary silhouette at
  any tilt. The twin is rendered and scored; ``ambiguous`` is True when it
  scores within ``ambiguity_tol`` of the best and is a different pose (more
  than ``twin_min_deg`` away modulo symmetries). The estimate kept is the one
  of the pair closest to the starting pose (the tracking prior); the other is
  ``R_twin``. Local depth (section II-D) can settle it.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scenes.camera import Microscope
from .registration import mirror_twin
from .silhouette import SilhouetteRenderer

__all__ = ["OrientationResult", "TemplateOrientationEstimator", "estimate_orientation",
           "canonical_rotation", "symmetric_geodesic_deg", "mask_iou", "expmap_batch"]


def _sym_rotations(symmetries) -> np.ndarray:
    if symmetries is None:
        return np.eye(3)[None]
    S = np.asarray(symmetries, dtype=float)
    if S.ndim == 2:
        S = S[None]
    if S.shape[1:] == (4, 4):
        S = S[:, :3, :3]
    if S.shape[1:] != (3, 3):
        raise ValueError(f"symmetries: expected (S, 4, 4) or (S, 3, 3), got shape {S.shape}")
    return S


def symmetric_geodesic_deg(R_est: np.ndarray, R_gt: np.ndarray, symmetries=None) -> float:
    """Geodesic rotation error (deg) modulo the model's symmetries.

    ``min_S angle(R_est^T R_gt S)`` over the symmetry rotations S (BOP
    convention: R S looks like R).

    Parameters
    ----------
    R_est, R_gt : (3, 3) ndarray
    symmetries : (S, 4, 4) or (S, 3, 3) ndarray, optional
    """
    S = _sym_rotations(symmetries)
    M = np.asarray(R_est, float).T @ np.asarray(R_gt, float)
    c = (np.einsum("ij,sji->s", M, S) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c.max(), -1.0, 1.0))))


def canonical_rotation(R: np.ndarray, symmetries=None, reference=None) -> np.ndarray:
    """The symmetry-equivalent R S closest (geodesic) to ``reference`` (identity)."""
    S = _sym_rotations(symmetries)
    Ref = np.eye(3) if reference is None else np.asarray(reference, float)
    cand = np.asarray(R, float) @ S
    c = np.einsum("ij,sij->s", Ref, cand)   # trace(Ref^T R S)
    return cand[int(np.argmax(c))]


def mask_iou(coverage: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Soft IoU of coverage maps (..., h, w) in [0, 1] with a binary mask (h, w)."""
    T = coverage.reshape(-1, mask.size) if coverage.ndim > 2 else coverage.reshape(1, -1)
    m = mask.reshape(-1).astype(np.float32)
    inter = T @ m
    union = T.sum(axis=1, dtype=np.float64) + float(m.sum()) - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
    return iou if coverage.ndim > 2 else iou[0]


@dataclass
class OrientationResult:
    """Result of one template-matching update.

    Attributes
    ----------
    R : (3, 3) ndarray
        Estimated rotation (the member of the mirror pair closest to the
        start), continuous with the start (no symmetry jump).
    t : (3,) ndarray
        Translation, um: x, y from centroid alignment, z passed through.
    score : float
        IoU of the best template with the observed mask.
    R_canonical : (3, 3) ndarray
        ``R`` moved to the symmetry-equivalent closest to the reference.
    R_twin : (3, 3) ndarray
        The mirror twin D R H of ``R``.
    t_twin : (3,) ndarray
    twin_score : float
        IoU of the twin.
    twin_distance_deg : float
        Angle between R and its twin modulo symmetries (0 for a flat pose).
    ambiguous : bool
        The twin is a different pose with the same score: the tilt sign is
        not observable from the silhouette.
    step_deg : float
        Final angle step.
    n_polls : int
    n_templates : int
        Templates rendered.
    success : bool
        The step shrank below ``min_step_deg`` (converged).
    message : str
    """

    R: np.ndarray
    t: np.ndarray
    score: float
    R_canonical: np.ndarray
    R_twin: np.ndarray
    t_twin: np.ndarray
    twin_score: float
    twin_distance_deg: float
    ambiguous: bool
    step_deg: float
    n_polls: int
    n_templates: int
    success: bool
    message: str


def _directions(kind: str) -> np.ndarray:
    ax = np.eye(3)
    d = [s * ax[i] for i in range(3) for s in (1.0, -1.0)]
    if kind == "axes+diagonals":
        for i in range(3):
            for j in range(i + 1, 3):
                for si in (1.0, -1.0):
                    for sj in (1.0, -1.0):
                        d.append((si * ax[i] + sj * ax[j]) / np.sqrt(2.0))
    elif kind != "axes":
        raise ValueError(f"directions: expected 'axes' or 'axes+diagonals', got {kind!r}")
    return np.array(d)


def expmap_batch(W: np.ndarray) -> np.ndarray:
    """Rodrigues for (K, 3) rotation vectors -> (K, 3, 3)."""
    th = np.linalg.norm(W, axis=1)
    k = W / np.where(th > 0, th, 1.0)[:, None]
    Kx = np.zeros((len(W), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2] = -k[:, 2], k[:, 1]
    Kx[:, 1, 0], Kx[:, 1, 2] = k[:, 2], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1 - np.cos(th))[:, None, None]
    return np.eye(3) + s * Kx + c * (Kx @ Kx)


class TemplateOrientationEstimator:
    """Online model-based template matching for the 3-D orientation.

    The fitted state is the model's silhouette topology (precomputed once)
    and the search settings; :meth:`update` is then called per frame.

    Parameters
    ----------
    model : ObjectModel
        CAD model (mesh + symmetries).
    microscope : Microscope
    step_deg : float
        Initial angle step dtheta (deg).
    min_step_deg : float
        Stop when the step falls below this (deg).
    directions : {"axes+diagonals", "axes"}
        Poll pattern (18 or 6 moves).
    fine_step_deg : float
        Steps above this are scored on the coarse grid, the others at full
        resolution (0: all on the coarse grid; the final score and the twin
        test are always at full resolution). For the last few hundredths of
        a degree use e.g. ``min_step_deg=0.03, fine_step_deg=0.1``.
    coarse_scale : float
        Pixel-grid scale of the coarse stage (1.0 disables it).
    supersample : int
        Scanlines per row of the template coverage.
    margin_px : float
        Window margin around the object (px).
    max_templates : int
        Budget of rendered templates per update.
    mirror_normal : (3,) array-like
        Model-frame normal of the mirror plane defining the twin.
    ambiguity_tol : float
        IoU difference below which the twin counts as equally good.
    twin_min_deg : float
        A twin closer than this (modulo symmetries) is the same pose.
    reference : (3, 3) ndarray, optional
        Reference rotation for ``R_canonical`` (identity if omitted).
    """

    def __init__(self, model, microscope: Microscope, *, step_deg: float = 0.5,
                 min_step_deg: float = 0.1, directions: str = "axes",
                 fine_step_deg: float = 0.0, coarse_scale: float = 0.5, supersample: int = 1,
                 margin_px: float = 4.0, max_templates: int = 600,
                 mirror_normal=(0.0, 0.0, 1.0), ambiguity_tol: float = 2e-3,
                 twin_min_deg: float = 0.5, reference=None):
        if not isinstance(microscope, Microscope):
            raise TypeError(f"microscope: expected scenes.camera.Microscope, got {type(microscope).__name__}")
        for name, v in (("step_deg", step_deg), ("min_step_deg", min_step_deg),
                        ("margin_px", margin_px)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v!r}")
        if not (np.isfinite(fine_step_deg) and fine_step_deg >= 0):
            raise ValueError(f"fine_step_deg: must be >= 0, got {fine_step_deg!r}")
        if min_step_deg > step_deg:
            raise ValueError(f"min_step_deg: {min_step_deg} exceeds step_deg = {step_deg}")
        if coarse_scale not in (1.0, 0.5, 0.25):
            raise ValueError(f"coarse_scale: must be 1, 0.5 or 0.25, got {coarse_scale!r}")
        if not (isinstance(max_templates, (int, np.integer)) and max_templates >= 1):
            raise ValueError(f"max_templates: must be an integer >= 1, got {max_templates!r}")
        self.model = model
        self.microscope = microscope
        self.renderer = SilhouetteRenderer(model)
        self.symmetries = _sym_rotations(getattr(model, "symmetries", None))
        self.step_deg = float(step_deg)
        self.min_step_deg = float(min_step_deg)
        self.dirs = _directions(directions)
        self.fine_step_deg = float(fine_step_deg)
        self.coarse_scale = float(coarse_scale)
        self.supersample = int(supersample)
        self.margin_px = float(margin_px)
        self.max_templates = int(max_templates)
        self.mirror_normal = np.asarray(mirror_normal, float)
        self.ambiguity_tol = float(ambiguity_tol)
        self.twin_min_deg = float(twin_min_deg)
        self.reference = None if reference is None else np.asarray(reference, float)

    # -------------------------------------------------------------- helpers
    def _t_for(self, offset_px, c_obs, tz):
        """Translation placing the silhouette centroid on c_obs (offset from origin, px)."""
        K = self.microscope.K
        cu, cv = self.microscope.camera.center
        p0 = c_obs - offset_px
        return np.array([(p0[0] - cu) / K[0, 0], (p0[1] - cv) / K[1, 1], tz])

    def _score(self, Rs, t, level):
        """IoU (K,) and silhouette-centroid offsets (K, 2), frame px, of K poses.

        ``t`` is (3,) or (K, 3); offsets are relative to each projected origin.
        """
        win, G, f, m_sum = level
        t = np.ascontiguousarray(np.broadcast_to(np.asarray(t, float), (len(Rs), 3)))
        cov = self.renderer.render_batch(Rs, t, self.microscope, window=win, mode="coverage",
                                         supersample=self.supersample, fill_holes=True, scale=1.0 / f,
                                         copy=False)
        # one matrix product gives sum(T M), sum(T), sum(T u), sum(T v) per template
        S = cov.reshape(len(Rs), -1) @ G
        inter, area = S[:, 0].astype(float), np.maximum(S[:, 1].astype(float), 1e-9)
        iou = inter / np.maximum(area + m_sum - inter, 1e-9)
        cu_ = S[:, 2] / area + win[1]
        cv_ = S[:, 3] / area + win[0]
        K = self.microscope.K
        ccu, ccv = self.microscope.camera.center
        pu = t[:, 0] * K[0, 0] + ccu
        pv = t[:, 1] * K[1, 1] + ccv
        off = np.stack([(cu_ + 0.5) * f - 0.5 - pu, (cv_ + 0.5) * f - 0.5 - pv], axis=1)
        return iou, off

    def _level(self, mask, bbox, f: int):
        """Window (on the 1/f grid), binary mask crop, factor and coordinate grids."""
        u0, v0, u1, v1 = bbox
        H, W = mask.shape
        m = self.margin_px
        c0 = int(np.floor((u0 - m) / f)) * f
        r0 = int(np.floor((v0 - m) / f)) * f
        c1 = int(np.ceil((u1 + m + 1) / f)) * f
        r1 = int(np.ceil((v1 + m + 1) / f)) * f
        crop = np.zeros((r1 - r0, c1 - c0), np.float32)
        rr0, cc0, rr1, cc1 = max(r0, 0), max(c0, 0), min(r1, H), min(c1, W)
        crop[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0] = mask[rr0:rr1, cc0:cc1]
        if f > 1:
            crop = cv2.resize(crop, (crop.shape[1] // f, crop.shape[0] // f),
                              interpolation=cv2.INTER_AREA)
        h, w = crop.shape
        win = (r0 // f, c0 // f, h, w)
        gv, gu = np.mgrid[0:h, 0:w]   # window-relative coordinates (float32-exact)
        mk = (crop if f > 1 else (crop >= 0.5)).reshape(-1)  # area fractions on the coarse grid
        G = np.stack([mk, np.ones(h * w), gu.reshape(-1), gv.reshape(-1)], axis=1)
        return win, np.ascontiguousarray(G, dtype=np.float32), f, float(mk.sum())

    # ---------------------------------------------------------------- update
    def update(self, mask, R, t, centroid=None, *, min_start_score: float | None = None,
               max_move_deg: float | None = None) -> OrientationResult:
        """Refine the orientation to the filled contour mask of one frame.

        Parameters
        ----------
        mask : (M, N) bool ndarray
            Filled object mask (e.g. :attr:`ContourResult.mask`).
        R : (3, 3) ndarray
            Current (prior) rotation estimate.
        t : (3,) ndarray
            Current translation, um; t_z passes through (NaN allowed).
        centroid : (2,) array-like, optional
            Observed centroid (u, v) px; computed from ``mask`` if omitted.
        min_start_score : float, optional
            If the template at the start pose scores a lower IoU (on the
            search grid), no search is made: the result is the start pose,
            scored at full resolution, with ``success=False`` (a caller that
            will reject any template below some score saves the search where
            it cannot get there: a mask biased by defocus halos).
        max_move_deg : float, optional
            Trust region: candidates farther than this from ``R`` (geodesic,
            deg) are not taken (a caller that rejects larger moves saves the
            walk out of it).

        Returns
        -------
        OrientationResult
        """
        mask = np.asarray(mask)
        H, W = self.microscope.camera.shape
        if mask.ndim != 2:
            raise ValueError(f"mask: expected a 2-D array (rows, cols), got shape {mask.shape}")
        if mask.shape != (H, W):
            raise ValueError(f"mask: shape {mask.shape} differs from the camera's {(H, W)}")
        mask = mask.astype(bool)
        for name, v in (("min_start_score", min_start_score), ("max_move_deg", max_move_deg)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0 or None, got {v!r}")
        if not mask.any():
            raise ValueError("mask: empty (no object); skip this frame (contour result invalid)")
        R0 = np.asarray(R, dtype=float)
        t0 = np.asarray(t, dtype=float)
        if R0.shape != (3, 3) or not np.allclose(R0.T @ R0, np.eye(3), atol=1e-6):
            raise ValueError(f"R: expected a (3, 3) rotation matrix, got {R0!r}")
        if t0.shape != (3,) or not np.all(np.isfinite(t0[:2])) or np.isinf(t0[2]):
            raise ValueError(f"t: expected a (3,) translation (um), x and y finite, z finite or "
                             f"NaN (unknown), got {t0!r}")
        if centroid is None:
            mom = cv2.moments(mask.astype(np.uint8), binaryImage=True)
            c_obs = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])
        else:
            c_obs = np.asarray(centroid, dtype=float).reshape(2)

        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        # the window must hold the observed object and any template near it
        ext = float(np.ptp(self.renderer.vertices @ R0[:2].T, axis=0).max()) * self.microscope.K[0, 0]
        grow = 0.03 * ext + 2.0
        bbox = (cols[0] - grow, rows[0] - grow, cols[-1] + grow, rows[-1] + grow)
        fc = max(1, int(round(1.0 / self.coarse_scale)))
        levels = {True: self._level(mask, bbox, 1)}
        if fc > 1:
            levels[False] = self._level(mask, bbox, fc)

        def level(fine):
            return levels[bool(fine) or fc == 1]

        Rc = R0.copy()
        tz = float(t0[2])
        step = self.step_deg
        # initial centroid offset of the start template
        lv = level(step <= self.fine_step_deg)
        iou0, off0 = self._score(Rc[None], t0, lv)
        off = off0[0]
        n_polls, n_tmp = 0, 1
        skip = min_start_score is not None and float(iou0[0]) < min_start_score
        cos_max = -2.0 if max_move_deg is None else np.cos(np.radians(max_move_deg))
        newton = None      # combined move proposed by the previous poll, scored in this one
        while (not skip and step >= self.min_step_deg
               and n_tmp + len(self.dirs) + 2 <= self.max_templates):
            lv = level(step <= self.fine_step_deg)
            tc = self._t_for(off, c_obs, tz)
            h = np.radians(step)
            cands = [Rc[None], expmap_batch(self.dirs * h) @ Rc]
            if newton is not None:
                cands.append(newton[None])
            Rs = np.concatenate(cands)
            iou, offs = self._score(Rs, tc, lv)
            n_polls += 1
            n_tmp += len(Rs)
            if max_move_deg is not None:   # cos of the angle of Rs R0^T, from its trace
                iou = np.where((np.einsum("kij,ij->k", Rs, R0) - 1.0) / 2.0 >= cos_max, iou, -1.0)
            k = int(np.argmax(iou))
            f0 = iou[0]
            # per-axis parabola through (-h, 0, +h): a combined move to its vertex
            fp, fm = iou[1:7:2], iou[2:7:2]
            curv = fp + fm - 2.0 * f0
            with np.errstate(divide="ignore", invalid="ignore"):
                s_ax = np.where(curv < 0, -h * (fp - fm) / (2.0 * curv),
                                np.where(np.maximum(fp, fm) > f0, h * np.sign(fp - fm), 0.0))
            s_ax = np.clip(np.nan_to_num(s_ax), -2 * h, 2 * h)
            newton = (expmap_batch(s_ax[None])[0] @ Rc
                      if np.count_nonzero(np.abs(s_ax) > 1e-3 * h) >= 2 else None)
            off = offs[k]
            if k > 0 and iou[k] > f0 + 1e-6:
                Rc = Rs[k]
            else:
                step *= 0.5
        converged = step < self.min_step_deg

        # final score at full resolution, and the mirror twin
        lv = level(True)
        tc = self._t_for(off, c_obs, tz)
        Rt = mirror_twin(Rc, self.mirror_normal)
        iou, offs = self._score(np.stack([Rc, Rt]), tc, lv)
        n_tmp += 2
        t_best = self._t_for(offs[0], c_obs, tz)
        t_twin = self._t_for(offs[1], c_obs, tz)
        score, twin_score = float(iou[0]), float(iou[1])
        if np.abs(offs - off).max() > 0.02:   # re-centre the templates whose centroid moved
            iou2, _ = self._score(np.stack([Rc, Rt]), np.stack([t_best, t_twin]), lv)
            n_tmp += 2
            score, twin_score = float(iou2[0]), float(iou2[1])
        twin_dist = symmetric_geodesic_deg(Rc, Rt, self.symmetries)
        ambiguous = bool(twin_dist > self.twin_min_deg and twin_score >= score - self.ambiguity_tol)
        R_out, t_out, R_tw, t_tw = Rc, t_best, Rt, t_twin
        if ambiguous and symmetric_geodesic_deg(Rt, R0, self.symmetries) < \
                symmetric_geodesic_deg(Rc, R0, self.symmetries):
            R_out, t_out, R_tw, t_tw = Rt, t_twin, Rc, t_best
            score, twin_score = twin_score, score
        if skip:   # (the step never shrank: not converged)
            msg = (f"not searched: the start template's IoU {float(iou0[0]):.3f} is below "
                   f"min_start_score = {min_start_score:g}")
        else:
            msg = "converged" if converged else f"template budget ({self.max_templates}) exhausted"
        if ambiguous:
            msg += (f"; tilt-sign ambiguity: the mirror twin ({twin_dist:.2f} deg away) scores the "
                    f"same; kept the one closest to the start")
        return OrientationResult(R=R_out, t=t_out, score=score,
                                 R_canonical=canonical_rotation(R_out, self.symmetries, self.reference),
                                 R_twin=R_tw, t_twin=t_tw, twin_score=twin_score,
                                 twin_distance_deg=twin_dist, ambiguous=ambiguous, step_deg=step,
                                 n_polls=n_polls, n_templates=n_tmp, success=converged, message=msg)


def estimate_orientation(mask, R, t, model, microscope: Microscope, **kwargs) -> OrientationResult:
    """One-shot form of :class:`TemplateOrientationEstimator` (``kwargs`` go to it)."""
    return TemplateOrientationEstimator(model, microscope, **kwargs).update(mask, R, t)
