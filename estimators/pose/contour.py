"""Contour-based 2-D position of a transparent object in a brightfield frame.

Paper section II-E.1: the object's 2-D position is taken from its extracted
contour: the centroid of the filled contour for convex objects, another point
inside the contour for non-convex ones.

A transparent micro-gear in brightfield is not a dark blob. Its interior sits
near the background grey level; its edges show a dark rim and a bright halo
(Becke lines) whose balance flips with defocus. So the object is found by
where the image *deviates* from the background, whatever the sign:

1. background b: a robust statistic (median) of the frame, a given constant,
   or a given flat-field image;
2. noise sigma_n: the MAD of horizontal pixel differences / sqrt 2 (robust to
   the object and to smooth illumination gradients);
3. local deviation energy: ``f = sqrt(G_s2 * (G_s1 * (I - b))^2) / sigma_g``,
   in units of the noise of ``G_s1 * noise`` (``sigma_g`` computed from the
   discrete kernel), so pure noise gives f ~ 1 whatever the camera;
4. threshold f > k (``threshold="noise"``, k = ``k_noise``), or Otsu's
   threshold of f (``"otsu"``), or a given number (noise units), with
   hysteresis: connected regions above k/2 that contain a pixel above k;
5. morphological closing (disk), hole filling, largest connected component;
6. boundary placement: the thresholded region reaches past the edge by the
   blur tail of the rim. With ``boundary="zero_crossing"`` (default) the edge
   is put where the smoothed signed deviation ``G_s1 * (I - b)`` changes
   sign between the outer lobe of the rim and the inner one (dark rim /
   bright halo or the reverse: the Becke pair straddles the edge); the
   pixels of the outer lobe connected to the outside are removed, so the
   boundary follows the local geometry, corners included. If no sign change
   is found across the rim (an opaque, uniformly dark object), it falls back
   to ``"half_level"``: the mask is shrunk to the depth where the mean
   smoothed deviation, averaged over the outline at equal distance from the
   outside, reaches half its peak (the edge of a blurred step).
   ``boundary="ridge"`` shrinks to the depth where the mean deviation energy
   peaks instead (a global offset; it rounds concave corners and is biased
   when the two lobes differ in strength; if the energy does not fall off
   inside, nothing is shrunk). ``boundary="outer"`` keeps the threshold
   boundary. On the synthetic frames of the tests the
   zero-crossing mask has the area of the true silhouette within 0.5 %
   (IoU 0.995), the ridge mask within 5 % (IoU 0.95-0.97); this matters for
   the orientation, which reads tilt from the mask's extent.

Reference points, all computed (``result.points``), one selected:

- ``"centroid"``: centroid of the filled mask (image moments). For
  non-convex shapes it can fall outside the object.
- ``"distance_max"``: the maximum of the distance transform of the filled
  mask, the centre of the largest inscribed circle: always inside.
- ``"enclosing_circle"``: centre of the minimum enclosing circle of the
  contour; stable under local contour noise, but may lie outside for strongly
  non-convex shapes.

Pixel coordinates are (u, v) = (col, row), pixel centres at integers.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .phase import object_phase

__all__ = ["ContourResult", "extract_contour", "REFERENCE_POINTS"]

REFERENCE_POINTS = ("centroid", "distance_max", "enclosing_circle")


@dataclass
class ContourResult:
    """The extracted object of one frame.

    Attributes
    ----------
    mask : (M, N) bool ndarray
        Filled object region (outer contour filled, holes included).
    contour : (K, 2) float ndarray
        Outer contour as pixel (u, v), OpenCV order; empty if no object.
    centroid : (2,) ndarray
        Centroid (u, v) of ``mask`` in px (NaN if no object).
    reference_point : (2,) ndarray
        The point selected by ``reference`` (u, v), px.
    reference : str
        Which point ``reference_point`` is (see :data:`REFERENCE_POINTS`).
    points : dict of str -> (2,) ndarray
        All reference points.
    area : float
        Area of ``mask`` in px.
    bbox : (4,) ndarray
        (u_min, v_min, u_max, v_max) of ``mask`` pixels.
    region_bbox : (4,) ndarray
        The same for the detected deviation region before its boundary is
        moved (rims and halos included): the extent a crop around the object
        must hold for the object not to touch the crop's border.
    valid : bool
        True if an object was found wholly inside the frame.
    reason : str
        Why not valid ("" if valid).
    touches_border : bool
        The object reaches the image border (partly outside the field of
        view: its centroid is biased).
    background : float
        Background grey level used (median if a flat field was given).
    noise_sigma : float
        Estimated pixel noise (grey levels).
    threshold : float
        Threshold on the deviation energy, in noise units.
    boundary_shift_px : float
        How far the mask was shrunk from the threshold boundary (px, mean).
    boundary : str
        The boundary rule actually applied (``"phase"`` falls back to
        ``"zero_crossing"`` when its map has no plateau, and
        ``"zero_crossing"`` to ``"half_level"``).
    energy : (M, N) float32 ndarray
        The deviation-energy map f (noise units).
    phase_sign : int
        With ``boundary="phase"``: the sign of the TIE phase plateau, +1 when
        the object is nearer the objective than the focal plane (depth < 0),
        -1 beyond it (for an object denser than its medium); 0 otherwise.
    phase_snr : float
        With ``boundary="phase"``: the plateau's median over the robust
        spread of the phase map on the background (NaN otherwise); below a
        few, ``phase_sign`` is not to be trusted (near focus the deviation,
        and with it the phase map, vanishes).
    """

    mask: np.ndarray
    contour: np.ndarray
    centroid: np.ndarray
    reference_point: np.ndarray
    reference: str
    points: dict = field(default_factory=dict)
    area: float = 0.0
    bbox: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    region_bbox: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    valid: bool = False
    reason: str = ""
    touches_border: bool = False
    background: float = float("nan")
    noise_sigma: float = float("nan")
    threshold: float = float("nan")
    boundary_shift_px: float = 0.0
    boundary: str = ""
    energy: np.ndarray | None = None
    phase_sign: int = 0
    phase_snr: float = float("nan")


def _as_image(image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"image: expected a 2-D array (rows, cols), got shape {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise ValueError(f"image: too small ({a.shape}); need at least 8 x 8 pixels")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"image: expected an integer or float grey-level array, got dtype {a.dtype}")
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        n = int(np.count_nonzero(~np.isfinite(a)))
        raise ValueError(f"image: contains {n} NaN/inf pixels; mask or repair them first")
    return a


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(a, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)


def _kernel_l2(sigma: float) -> float:
    """L2 norm of the 2-D discrete Gaussian kernel cv2 uses for ``sigma``."""
    ksize = int(round(sigma * 4 * 2 + 1)) | 1  # cv2's rule for float images
    g = cv2.getGaussianKernel(ksize, sigma, cv2.CV_64F).ravel()
    return float(np.sum(g ** 2))  # ||g (x) g||_2 = ||g||_2^2


def _fill_holes(mask_u8: np.ndarray) -> np.ndarray:
    h, w = mask_u8.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = mask_u8
    cv2.floodFill(canvas, None, (0, 0), 2, flags=4)
    return (canvas[1:-1, 1:-1] != 2).astype(np.uint8)


def _ridge_depth(dist: np.ndarray, energy: np.ndarray, mask: np.ndarray, max_depth: float) -> float:
    """Depth (px, in distance-transform units) of the first energy ridge inside ``mask``."""
    inside = mask.astype(bool)
    d = dist[inside]
    nb = int(min(max_depth, d.max())) + 1
    if nb < 3:
        return 0.0
    b = np.rint(d).astype(np.int64)
    keep = b < nb
    cnt = np.bincount(b[keep], minlength=nb).astype(float)
    sm = np.bincount(b[keep], weights=energy[inside][keep], minlength=nb)
    prof = np.where(cnt > 0, sm / np.maximum(cnt, 1), np.nan)
    prof[0] = np.nan  # dt = 0 never occurs inside
    for i in range(1, nb - 1):
        if not np.isfinite(prof[i]):
            continue
        left = prof[i - 1] if np.isfinite(prof[i - 1]) else -np.inf
        right = prof[i + 1]
        if prof[i] >= left and prof[i] > right:
            tail = prof[i + 1:]
            tail = tail[np.isfinite(tail)]
            # a true ridge: the energy falls well below the peak further inside
            if tail.size and tail.min() < prof[i] / 1.2:
                if np.isfinite(left) and np.isfinite(right):
                    den = left - 2 * prof[i] + right
                    off = 0.5 * (left - right) / den if den < 0 else 0.0
                    return float(i + np.clip(off, -0.5, 0.5))
                return float(i)
            return 0.0
    return 0.0


def _half_level_depth(dist, g, mask, max_depth):
    """Depth (dt units) where the mean |G * (I - b)| first reaches half its peak."""
    inside = mask.astype(bool)
    nb = int(min(max_depth, dist.max())) + 1
    if nb < 3:
        return 0.0
    b = np.rint(dist[inside]).astype(np.int64)
    keep = b < nb
    cnt = np.bincount(b[keep], minlength=nb)
    prof = np.abs(np.bincount(b[keep], weights=g[inside][keep], minlength=nb) / np.maximum(cnt, 1))
    prof[0] = 0.0
    half = 0.5 * prof[1:].max()
    i = 1 + int(np.argmax(prof[1:] >= half))
    if i == 1:
        return 0.0
    lo, hi = prof[i - 1], prof[i]
    return float(i - 1 + (half - lo) / (hi - lo)) if hi > lo else float(i)


def _zero_crossing_mask(mask_c, dist, g, f, depth):
    """Remove the outer lobe of the rim: the edge is the sign change of G * (I - b).

    Returns the new mask (or None without a sign change across the rim) and
    the mean inward shift of the boundary (px).
    """
    inside = mask_c.astype(bool)
    nb = int(min(depth, dist.max())) + 1
    if nb < 3:
        return None, 0.0
    b = np.rint(dist[inside]).astype(np.int64)
    keep = b < nb
    cnt = np.bincount(b[keep], minlength=nb)
    prof = np.bincount(b[keep], weights=g[inside][keep], minlength=nb) / np.maximum(cnt, 1)
    prof[0] = 0.0
    # the outer lobe: the first depth where the profile is significant (the
    # faint fringe of the threshold region carries the background offset)
    first = int(np.argmax(np.abs(prof) >= 0.25 * np.abs(prof).max()))
    outer = np.sign(prof[first])
    if outer == 0:
        return None, 0.0
    flips = np.flatnonzero((np.sign(prof[first + 1:]) == -outer) & (cnt[first + 1:] > 0))
    if flips.size == 0:
        return None, 0.0
    z = first + 1 + int(flips[0])             # first depth bin past the zero crossing
    # a Becke pair has two lobes of comparable strength; a weak outer "lobe"
    # is a background offset in front of a one-signed (opaque) edge
    if np.abs(prof[1:z]).max() < 0.1 * np.abs(prof[z:]).max():
        return None, 0.0
    band = inside & (dist <= z + 2)   # no deeper: an interior offset of the same sign must not leak in
    lobe = (band & (outer * g > 0)).astype(np.uint8)
    n, lab = cv2.connectedComponents(lobe, connectivity=4)
    ring = inside & (dist <= 1.5) & (lobe > 0)
    touch = np.unique(lab[ring])
    touch = touch[touch > 0]
    if touch.size == 0:
        return None, 0.0
    remove = np.isin(lab, touch)
    new = (inside & ~remove).astype(np.uint8)
    new = _fill_holes(new)
    n2, lab2, st2, _ = cv2.connectedComponentsWithStats(new, connectivity=8)
    if n2 <= 1:
        return None, 0.0
    new = (lab2 == 1 + int(np.argmax(st2[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    return new, _mean_inward_shift(mask_c, new)


def _mean_inward_shift(mask, new) -> float:
    """How far ``new`` lies inside ``mask`` on average (px): area lost over perimeter."""
    per = max(cv2.arcLength(max(cv2.findContours(mask, cv2.RETR_EXTERNAL,
                                                 cv2.CHAIN_APPROX_NONE)[0], key=len), True), 1.0)
    return float(mask.sum() - new.sum()) / per


def _otsu(f, total=None, band: int = 8, nbins: int = 256) -> float:
    """Otsu's threshold of ``f``, as if ``f`` were a crop of a frame of ``total``
    pixels whose pixels beyond the crop are distributed as the crop's border band."""
    from skimage.filters import threshold_otsu

    if total is None or total <= f.size:
        return float(threshold_otsu(f, nbins=nbins))
    lo, hi = float(f.min()), float(f.max())
    if not hi > lo:
        return lo
    edges = np.linspace(lo, hi, nbins + 1)
    counts = np.histogram(f, bins=edges)[0].astype(np.float64)
    b = min(band, max(1, min(f.shape) // 4))
    ring = np.concatenate([f[:b].ravel(), f[-b:].ravel(), f[b:-b, :b].ravel(), f[b:-b, -b:].ravel()])
    rc = np.histogram(ring, bins=edges)[0].astype(np.float64)
    counts += rc * ((total - f.size) / max(rc.sum(), 1.0))
    return float(threshold_otsu(hist=(counts, 0.5 * (edges[1:] + edges[:-1]))))


def _phase_mask(d, region, closing_radius, reg_px, min_area, scale=2):
    """Object mask from the TIE phase of ``d`` inside the filled ``region`` (both crops).

    With ``scale=2`` the phase is solved on the crop area-averaged 2x2 (a
    quarter of the pixels; the inverse Laplacian is a 1/f^2 low-pass, so
    the map loses nothing the mask needs) and brought back to full
    resolution by bilinear interpolation before it is thresholded, so the
    boundary keeps its sub-pixel place. Returns (mask uint8 or None, sign, snr).
    """
    from skimage.filters import threshold_otsu

    h, w = d.shape
    if scale == 2:
        dp = np.zeros((h + h % 2, w + w % 2), np.float32)
        dp[:h, :w] = d
        rp = np.zeros(dp.shape, np.float32)
        rp[:h, :w] = region
        ds = cv2.resize(dp, (dp.shape[1] // 2, dp.shape[0] // 2), interpolation=cv2.INTER_AREA)
        rs = cv2.resize(rp, (dp.shape[1] // 2, dp.shape[0] // 2), interpolation=cv2.INTER_AREA)
        ph = object_phase(ds, rs >= 0.5, reg_px=reg_px / 2.0, ring_px=2)
        if ph is not None:
            vals = ph.psi[rs >= 0.5]
            p = cv2.resize(ph.psi, (dp.shape[1], dp.shape[0]),
                           interpolation=cv2.INTER_LINEAR)[:h, :w]
    elif scale == 1:
        ph = object_phase(d, region, reg_px=reg_px)
        if ph is not None:
            p = ph.psi
            vals = p[region.astype(bool)]
    else:
        raise ValueError(f"phase_scale: must be 1 or 2, got {scale!r}")
    if ph is None:
        return None, 0, float("nan")
    inside = region.astype(bool)
    if not vals.size or not np.ptp(vals) > 0:
        return None, 0, float("nan")
    m = ((p > float(threshold_otsu(vals))) & inside).astype(np.uint8)
    if closing_radius > 0:
        k = 2 * closing_radius + 1
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) & region
    n, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return None, 0, float("nan")
    m = _fill_holes((lab == 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))).astype(np.uint8))
    if int(m.sum()) < min_area:
        return None, 0, float("nan")
    return m, ph.sign, ph.snr


def extract_contour(image, *, background="median", sigma: float = 1.5,
                    energy_sigma: float = 2.0, threshold="noise", k_noise: float = 5.0,
                    closing_radius: int = 3, min_area: float = 50.0,
                    boundary: str = "zero_crossing", reference: str = "centroid",
                    phase_reg_px: float = 800.0, phase_scale: int = 2,
                    otsu_pixels: int | None = None) -> ContourResult:
    """Extract the outer contour of a transparent object and its 2-D position.

    Parameters
    ----------
    image : (M, N) ndarray
        Grey-level brightfield frame (integer or float), indexed (row, col).
    background : {"median"} or float or (M, N) ndarray
        Background estimate: the frame's median, a constant, or a flat-field
        image of the empty field.
    sigma : float
        Pre-smoothing of the deviation (px), > 0.
    energy_sigma : float
        Smoothing of the squared deviation (px), > 0: bridges the zero
        crossing between a dark rim and its bright halo.
    threshold : {"noise", "otsu"} or float
        Threshold on the deviation energy: ``k_noise`` noise units, Otsu's
        threshold, or a given value in noise units.
    k_noise : float
        Noise multiple for ``threshold="noise"``, > 0.
    closing_radius : int
        Radius (px) of the disk for morphological closing, >= 0.
    min_area : float
        Smallest object area (px) accepted.
    boundary : {"zero_crossing", "ridge", "outer", "phase"}
        Where to put the mask boundary (see module notes).
    reference : {"centroid", "distance_max", "enclosing_circle"}
        The reference point reported as ``reference_point``.
    phase_reg_px : float
        Regularisation length of the phase map for ``boundary="phase"`` (px,
        > 0; see :func:`estimators.pose.phase.tie_phase`).
    otsu_pixels : int, optional
        For ``threshold="otsu"`` on a crop of a larger frame: the frame's
        pixel count. The pixels beyond the crop are counted as background
        like the crop's border band (8 px), so the threshold is the one the
        whole frame would give (Otsu's threshold depends on how much
        background the histogram holds; a crop's alone is higher, and cuts
        the faint halo of a gear far from focus).
    phase_scale : {2, 1}
        Grid of the phase map for ``boundary="phase"``: 2 (default) solves it
        on the crop averaged 2x2 and interpolates it back (5-6 ms less per
        whole 640x480 frame; on the rendered datasets the masks differ from
        the full-resolution ones by under 2 % of their area and are as close
        to the truth, ``results/benchmarks/contour.md``), 1 at full
        resolution.

    Returns
    -------
    ContourResult
        ``valid`` is False, with a ``reason``, for a frame with no object or
        an object touching the image border.

    Raises
    ------
    ValueError
        Wrong ndim or dtype, NaN/inf pixels, bad parameters.
    """
    a = _as_image(image)
    if reference not in REFERENCE_POINTS:
        raise ValueError(f"reference: expected one of {REFERENCE_POINTS}, got {reference!r}")
    if boundary not in ("zero_crossing", "ridge", "outer", "phase"):
        raise ValueError(f"boundary: expected 'zero_crossing', 'ridge', 'outer' or 'phase', "
                         f"got {boundary!r}")
    for name, v in (("sigma", sigma), ("energy_sigma", energy_sigma), ("k_noise", k_noise),
                    ("phase_reg_px", phase_reg_px)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
    if otsu_pixels is not None and not (isinstance(otsu_pixels, (int, np.integer)) and otsu_pixels >= 1):
        raise ValueError(f"otsu_pixels: must be None or a pixel count >= 1, got {otsu_pixels!r}")
    if phase_scale not in (1, 2):
        raise ValueError(f"phase_scale: must be 1 or 2, got {phase_scale!r}")
    if not (isinstance(closing_radius, (int, np.integer)) and closing_radius >= 0):
        raise ValueError(f"closing_radius: must be an integer >= 0 px, got {closing_radius!r}")
    if not (np.isfinite(min_area) and min_area >= 1):
        raise ValueError(f"min_area: must be >= 1 px, got {min_area!r}")

    H, W = a.shape
    if isinstance(background, str):
        if background != "median":
            raise ValueError(f"background: expected 'median', a number or an image, got {background!r}")
        bg = float(np.median(a[::4, ::4]))
        d = a - bg
    elif np.ndim(background) == 0:
        bg = float(background)
        if not np.isfinite(bg):
            raise ValueError(f"background: must be finite, got {background!r}")
        d = a - bg
    else:
        bimg = np.asarray(background, dtype=np.float32)
        if bimg.shape != a.shape:
            raise ValueError(f"background: flat-field shape {bimg.shape} differs from image {a.shape}")
        if not np.all(np.isfinite(bimg)):
            raise ValueError("background: flat field contains NaN/inf")
        bg = float(np.median(bimg[::4, ::4]))
        d = a - bimg

    dd = d[::4, 1::2] - d[::4, 0:-1:2]  # horizontal neighbour differences
    sig_n = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) / np.sqrt(2.0)
    span = float(np.abs(d).max())
    empty = np.zeros((H, W), bool)

    def invalid(reason, **kw):
        nan2 = np.full(2, np.nan)
        return ContourResult(mask=kw.pop("mask", empty), contour=np.zeros((0, 2)), centroid=nan2,
                             reference_point=nan2, reference=reference,
                             points={k: nan2 for k in REFERENCE_POINTS}, valid=False,
                             reason=reason, background=bg, noise_sigma=sig_n, **kw)

    if span == 0.0 or span <= 3.0 * sig_n:
        return invalid(f"no object: the frame is blank (max |I - background| = {span:.3g}, "
                       f"noise sigma = {sig_n:.3g})")
    # a noiseless (synthetic) frame: take a floor of 1e-4 of the contrast
    sig_eff = max(sig_n, 1e-4 * span)
    g = _gauss(d, sigma)
    e = _gauss(g * g, energy_sigma)
    np.maximum(e, 0.0, out=e)
    f = np.sqrt(e) / np.float32(sig_eff * _kernel_l2(sigma))

    if isinstance(threshold, str):
        if threshold == "noise":
            thr = float(k_noise)
        elif threshold == "otsu":
            thr = max(_otsu(f, otsu_pixels), float(k_noise) / 2)
        else:
            raise ValueError(f"threshold: expected 'noise', 'otsu' or a number, got {threshold!r}")
    else:
        thr = float(threshold)
        if not (np.isfinite(thr) and thr > 0):
            raise ValueError(f"threshold: must be > 0 (noise units), got {threshold!r}")

    # hysteresis: regions above half the threshold that hold a pixel above it
    # (joins the pieces of a weak, broken rim without admitting noise specks)
    lo = (f > 0.5 * thr).astype(np.uint8)
    n_lo, lab_lo = cv2.connectedComponents(lo, connectivity=8)
    lut = np.zeros(n_lo, np.uint8)
    lut[np.unique(lab_lo[f > thr])] = 1
    lut[0] = 0
    raw = lut[lab_lo]
    if closing_radius > 0:
        k = 2 * closing_radius + 1
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        # pad so closing does not glue the object to the border artificially
        pad = closing_radius + 1
        rp = cv2.copyMakeBorder(raw, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        raw_c = cv2.morphologyEx(rp, cv2.MORPH_CLOSE, ker)[pad:-pad, pad:-pad]
    else:
        raw_c = raw
    filled = _fill_holes(raw_c)
    cands, _ = cv2.findContours(filled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not cands:
        return invalid(f"no object: nothing above the threshold ({thr:.3g} noise units)",
                       threshold=thr, energy=f)
    big = max(cands, key=cv2.contourArea)
    x0, y0, bw, bh = cv2.boundingRect(big)
    # work on the object's bounding box, framed by one background pixel
    mask_c = np.zeros((bh + 2, bw + 2), np.uint8)
    cv2.drawContours(mask_c, [big - np.array([x0 - 1, y0 - 1], np.int32)], -1, 1, cv2.FILLED)
    if int(mask_c.sum()) < min_area:
        return invalid(f"no object: largest region {int(mask_c.sum())} px < min_area = {min_area:g}",
                       threshold=thr, energy=f)

    def crop_of(arr):
        out = np.zeros((bh + 2, bw + 2), arr.dtype)
        out[1:-1, 1:-1] = arr[y0:y0 + bh, x0:x0 + bw]
        return out

    dist = cv2.distanceTransform(mask_c, cv2.DIST_L2, 5)
    shift = 0.0
    phase_sign, phase_snr = 0, float("nan")
    if boundary == "phase":
        # the phase map needs background around the object: a margin, within the frame
        mg = 16
        ra, rb = max(y0 - mg, 0), min(y0 + bh + mg, H)
        ca, cb = max(x0 - mg, 0), min(x0 + bw + mg, W)
        region = np.zeros((rb - ra, cb - ca), np.uint8)
        region[y0 - ra:y0 - ra + bh, x0 - ca:x0 - ca + bw] = mask_c[1:-1, 1:-1]
        pm, phase_sign, phase_snr = _phase_mask(d[ra:rb, ca:cb], region, closing_radius,
                                                phase_reg_px, min_area, phase_scale)
        if pm is not None:
            new = np.zeros_like(mask_c)
            new[1:-1, 1:-1] = pm[y0 - ra:y0 - ra + bh, x0 - ca:x0 - ca + bw]
            shift = _mean_inward_shift(mask_c, new)
            mask_c = new
            dist = cv2.distanceTransform(mask_c, cv2.DIST_L2, 5)
        else:
            boundary = "zero_crossing"      # no plateau: fall back to the edges
    if boundary == "zero_crossing":
        new_mask, shift = _zero_crossing_mask(mask_c, dist, crop_of(g), crop_of(f),
                                              depth=max(4.0 * (sigma + energy_sigma) + 2,
                                                        0.3 * float(dist.max())))
        if new_mask is not None and int(new_mask.sum()) >= min_area:
            mask_c = new_mask
            dist = cv2.distanceTransform(mask_c, cv2.DIST_L2, 5)
        else:
            # no sign change across the rim (an opaque object): the edge of a
            # blurred step is where the deviation reaches half its peak
            boundary = "half_level"
            shift = _half_level_depth(dist, crop_of(g), mask_c, 4.0 * (sigma + energy_sigma) + 2)
            shrunk = (dist > shift).astype(np.uint8)
            if shift > 0 and int(shrunk.sum()) >= min_area:
                mask_c = shrunk
                dist = cv2.distanceTransform(mask_c, cv2.DIST_L2, 5)
            else:
                shift = 0.0
    if boundary == "ridge":
        shift = _ridge_depth(dist, crop_of(f), mask_c, max_depth=4.0 * (sigma + energy_sigma) + 2)
        if shift > 0:
            shrunk = (dist > shift).astype(np.uint8)
            if int(shrunk.sum()) >= min_area:
                mask_c = shrunk
                dist = cv2.distanceTransform(mask_c, cv2.DIST_L2, 5)
            else:
                shift = 0.0

    contours, _ = cv2.findContours(mask_c, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    off = np.array([x0 - 1, y0 - 1], float)
    cont = max(contours, key=len).reshape(-1, 2).astype(float) + off
    mom = cv2.moments(mask_c, binaryImage=True)
    area = float(mom["m00"])
    centroid = np.array([mom["m10"] / area, mom["m01"] / area]) + off
    r, c = np.unravel_index(int(np.argmax(dist)), dist.shape)
    (cx, cy), _rad = cv2.minEnclosingCircle(cont.astype(np.float32))
    points = {"centroid": centroid, "distance_max": np.array([float(c), float(r)]) + off,
              "enclosing_circle": np.array([cx, cy], dtype=float)}
    mask = np.zeros((H, W), bool)
    mask[y0:y0 + bh, x0:x0 + bw] = mask_c[1:-1, 1:-1].astype(bool)
    rows = np.flatnonzero(mask_c.any(axis=1)) + (y0 - 1)
    cols = np.flatnonzero(mask_c.any(axis=0)) + (x0 - 1)
    bbox = np.array([cols[0], rows[0], cols[-1], rows[-1]], dtype=float)
    # judged on the detected region before the boundary is moved inwards
    touches = bool(x0 == 0 or y0 == 0 or x0 + bw == W or y0 + bh == H)
    reason = ("object touches the image border: it is partly outside the field of view and "
              "its centroid is biased") if touches else ""
    return ContourResult(mask=mask, contour=cont, centroid=centroid,
                         reference_point=points[reference], reference=reference, points=points,
                         area=area, bbox=bbox,
                         region_bbox=np.array([x0, y0, x0 + bw - 1, y0 + bh - 1], dtype=float),
                         valid=not touches, reason=reason,
                         touches_border=touches, background=bg, noise_sigma=sig_n,
                         threshold=thr, boundary_shift_px=shift, boundary=boundary, energy=f,
                         phase_sign=int(phase_sign), phase_snr=float(phase_snr))
