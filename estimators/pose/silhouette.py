"""Fast rasterised silhouettes of a closed mesh under the parallel projection.

The silhouette of a closed, outward-oriented mesh seen along +z (the optical
axis, paper eq. 1-2) is the union of its *front-facing* triangles (outward
normal pointing back to the objective, ``(R n)_z < 0``). Filling the
triangles one by one is a Python loop; filling them all with one even-odd
``cv2.fillPoly`` call is wrong wherever two front layers overlap (a tilted
gear seen through its bore). This module rasterises the union with the
**non-zero winding rule**, vectorised:

1. Per pose, flag the front-facing faces. Each face is a closed loop, so the
   winding number of the union of the front faces is the sum of the winding
   numbers of the faces. Half-edges shared by two front faces cancel exactly,
   so only the edges with one front neighbour (the *contour generator*: the
   outer outline, the bore rim, occluding edges) are rasterised, with their
   signed multiplicity. This is a sparse incidence product, not a loop.
2. Every remaining edge is cut with the pixel-centre scanlines it spans
   (half-open in v, so a vertex on a scanline counts once); each crossing adds
   its signed weight to a difference image at its column (and its negative one
   row below), and one 2-D integral image (``cv2.integral``, float32) turns
   that into the winding number of every pixel.

``mode="binary"`` samples pixel centres exactly (pixel (r, c) is inside if
its centre (u, v) = (c, r) has a non-zero winding number). ``mode="coverage"``
returns the area fraction of each pixel covered: exact (box filter) along u,
and sampled with ``supersample`` scanlines per row along v. Coverage is what
the orientation search scores, because it moves continuously with the pose.

Poses are batched: :meth:`SilhouetteRenderer.render_batch` renders K poses
into a (K, h, w) stack with one ``np.bincount``.

Holes (the bore of the gear) are kept unless ``fill_holes=True``, which fills
every background region not connected to the window border (what a filled
outer contour of a real frame shows).
"""
from __future__ import annotations

import cv2
import numpy as np
import scipy.sparse as sp

from scenes.camera import Microscope

__all__ = ["SilhouetteRenderer", "render_silhouette", "projected_bbox", "window_around"]


_FRAC_STEPS = 4096.0


def _check_pose_batch(R, t):
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.ndim == 2:
        R = R[None]
    if t.ndim == 1:
        t = t[None]
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R: expected a (3, 3) or (K, 3, 3) rotation array, got shape {R.shape}")
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"t: expected a (3,) or (K, 3) translation array (um), got shape {t.shape}")
    if len(t) == 1 and len(R) > 1:
        t = np.repeat(t, len(R), axis=0)
    if len(R) == 1 and len(t) > 1:
        R = np.repeat(R, len(t), axis=0)
    if len(R) != len(t):
        raise ValueError(f"R and t: {len(R)} rotations but {len(t)} translations")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t[:, :2]))):
        raise ValueError("R, t: pose contains NaN or inf (only t_z may be NaN: it is not used)")
    return R, t


def _check_window(window, shape):
    if window is None:
        if shape is None:
            raise ValueError("window/shape: give the image shape (rows, cols) or a window")
        return 0, 0, int(shape[0]), int(shape[1])
    if len(window) != 4:
        raise ValueError(f"window: expected (row0, col0, height, width), got {window!r}")
    r0, c0, h, w = (int(x) for x in window)
    if h < 1 or w < 1:
        raise ValueError(f"window: height and width must be >= 1 px, got {window!r}")
    return r0, c0, h, w


def projected_bbox(vertices: np.ndarray, R: np.ndarray, t: np.ndarray,
                   microscope: Microscope) -> tuple[float, float, float, float]:
    """Pixel bounding box (u_min, v_min, u_max, v_max) of projected vertices.

    Parameters
    ----------
    vertices : (V, 3) ndarray
        Model-frame points, um.
    R : (3, 3) ndarray
        Model-to-world rotation.
    t : (3,) ndarray
        Translation, um.
    microscope : Microscope
    """
    K = microscope.K
    cu, cv = microscope.camera.center
    X = np.asarray(vertices, float) @ np.asarray(R, float)[:2].T
    u = X[:, 0] * K[0, 0] + (t[0] * K[0, 0] + cu)
    v = X[:, 1] * K[1, 1] + (t[1] * K[1, 1] + cv)
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def window_around(bbox, margin_px: float, shape=None) -> tuple[int, int, int, int]:
    """Integer window (row0, col0, height, width) holding ``bbox`` plus a margin.

    Parameters
    ----------
    bbox : (u_min, v_min, u_max, v_max)
        Pixel box.
    margin_px : float
        Extra pixels on each side.
    shape : (rows, cols), optional
        Clip the window to an image of this shape.
    """
    u0, v0, u1, v1 = bbox
    c0 = int(np.floor(u0 - margin_px))
    r0 = int(np.floor(v0 - margin_px))
    c1 = int(np.ceil(u1 + margin_px)) + 1
    r1 = int(np.ceil(v1 + margin_px)) + 1
    if shape is not None:
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, int(shape[1])), min(r1, int(shape[0]))
        if c1 <= c0 or r1 <= r0:
            raise ValueError(f"bbox {bbox}: lies outside the image of shape {tuple(shape)}")
    return r0, c0, r1 - r0, c1 - c0


class SilhouetteRenderer:
    """Rasteriser of a closed mesh's silhouette, with the topology precomputed.

    Parameters
    ----------
    mesh : trimesh.Trimesh or ObjectModel
        Closed, consistently wound, outward-oriented surface in the model
        frame (um). An :class:`scenes.model.ObjectModel` passes its mesh.

    Attributes
    ----------
    vertices : (V, 3) ndarray
        Model-frame vertices, um.
    faces : (F, 3) ndarray of int
    face_normals : (F, 3) ndarray
        Outward unit normals (model frame).
    edges : (E, 2) ndarray of int
        Unique undirected edges (a < b).

    Notes
    -----
    Scratch buffers are kept between calls for speed (fresh large arrays
    cost page faults), so one renderer must not be used from two threads at
    once; make one per thread.
    """

    def __init__(self, mesh):
        mesh = getattr(mesh, "mesh", mesh)
        V = np.asarray(mesh.vertices, dtype=float)
        Fc = np.asarray(mesh.faces, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or Fc.ndim != 2 or Fc.shape[1] != 3 or len(Fc) == 0:
            raise ValueError(f"mesh: expected (V, 3) vertices and (F, 3) faces, got "
                             f"{V.shape} and {Fc.shape}")
        self.vertices = V
        self.faces = Fc
        self.face_normals = np.asarray(mesh.face_normals, dtype=float)
        a = Fc.reshape(-1)                       # half-edge tails, face-major
        b = Fc[:, [1, 2, 0]].reshape(-1)         # half-edge heads
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * len(V) + hi
        ukey, inv = np.unique(key, return_inverse=True)
        self.edges = np.stack([ukey // len(V), ukey % len(V)], axis=1)
        direction = np.where(a < b, 1.0, -1.0)
        face_of_he = np.repeat(np.arange(len(Fc)), 3)
        # (E, F) signed incidence: edge weight = sum of its half-edges of front faces
        self._incidence = sp.csr_matrix((direction, (inv, face_of_he)),
                                        shape=(len(self.edges), len(Fc)))
        self._ws: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ core
    def _crossings(self, R, t, microscope, window, supersample, scale=1.0):
        """Signed scanline crossings of all poses: (k, row, x, weight)."""
        r0w, c0w, h, w = window
        K = microscope.K
        cu, cv = microscope.camera.center
        ss = int(supersample)
        # frame pixel u maps to (u + 0.5) * scale - 0.5 on a grid of scale x the resolution
        kx, ky = K[0, 0] * scale, K[1, 1] * scale
        ou, ov = (cu + 0.5) * scale - 0.5 - c0w, (cv + 0.5) * scale - 0.5 - r0w
        Xw = np.einsum("vj,kij->kvi", self.vertices, R[:, :2, :])          # (K, V, 2)
        u = Xw[..., 0] * kx + (t[:, 0:1] * kx + ou)
        v = Xw[..., 1] * ky + (t[:, 1:2] * ky + ov)
        y = (v + 0.5) * ss - 0.5                                           # scanline coords
        nz = np.einsum("fj,kj->kf", self.face_normals, R[:, 2, :])           # (K, F)
        front = (nz < -1e-9).astype(float)
        W = np.asarray(self._incidence @ front.T).T                        # (K, E)
        k_idx, e_idx = np.nonzero(np.abs(W) > 0.5)
        wt = W[k_idx, e_idx]
        ia, ib = self.edges[e_idx, 0], self.edges[e_idx, 1]
        xa, ya = u[k_idx, ia], y[k_idx, ia]
        xb, yb = u[k_idx, ib], y[k_idx, ib]
        up = yb > ya
        wt = np.where(up, wt, -wt)
        ylo, yhi = np.minimum(ya, yb), np.maximum(ya, yb)
        Hs = h * ss
        rs = np.clip(np.ceil(ylo), 0, Hs).astype(np.int64)
        re = np.clip(np.ceil(yhi), 0, Hs).astype(np.int64)
        cnt = np.maximum(re - rs, 0)
        total = int(cnt.sum())
        rep = np.repeat(np.arange(len(cnt)), cnt)
        starts = np.cumsum(cnt) - cnt
        row = rs[rep] + (np.arange(total) - starts[rep])
        dy = (yb - ya)[rep]
        x = xa[rep] + (row - ya[rep]) * (xb - xa)[rep] / dy
        return k_idx[rep], row, x, wt[rep], Hs, w

    def render_batch(self, R, t, microscope: Microscope, shape=None, window=None,
                     mode: str = "binary", supersample: int = 1,
                     fill_holes: bool = False, scale: float = 1.0, copy: bool = True) -> np.ndarray:
        """Silhouettes of K poses in one pass.

        Parameters
        ----------
        R : (K, 3, 3) or (3, 3) ndarray
            Model-to-world rotations.
        t : (K, 3) or (3,) ndarray
            Translations, um (t_z has no effect: parallel projection).
        microscope : Microscope
        shape : (rows, cols), optional
            Full image shape; used when ``window`` is None.
        window : (row0, col0, height, width), optional
            Render only this sub-window of the image (pixel (r, c) of the
            output is image pixel (row0 + r, col0 + c)).
        mode : {"binary", "coverage"}
            Exact pixel-centre sampling (bool) or covered area fraction
            (float32 in [0, 1]).
        supersample : int
            Scanlines per pixel row in ``"coverage"`` mode (1..16).
        fill_holes : bool
            Fill background regions not connected to the window border.
        scale : float
            Pixel-grid scale (0 < scale <= 4): 0.5 renders on the grid of the
            frame downsampled 2x (frame pixel u maps to (u + 0.5) scale - 0.5,
            as ``cv2.resize(..., interpolation=cv2.INTER_AREA)`` does);
            ``shape``/``window`` are then on that grid.
        copy : bool
            False returns a view into a scratch buffer the renderer reuses,
            valid until its next call: a search that scores each batch at
            once (the orientation search) saves the copy.

        Returns
        -------
        (K, h, w) ndarray
            bool for ``"binary"``, float32 for ``"coverage"``.
        """
        if mode not in ("binary", "coverage"):
            raise ValueError(f"mode: expected 'binary' or 'coverage', got {mode!r}")
        if not (isinstance(supersample, (int, np.integer)) and 1 <= supersample <= 16):
            raise ValueError(f"supersample: expected an integer in [1, 16], got {supersample!r}")
        if not isinstance(microscope, Microscope):
            raise TypeError(f"microscope: expected scenes.camera.Microscope, got {type(microscope).__name__}")
        if not (np.isfinite(scale) and 0 < scale <= 4):
            raise ValueError(f"scale: expected a pixel-grid scale in (0, 4], got {scale!r}")
        R, t = _check_pose_batch(R, t)
        win = _check_window(window, shape)
        return self._render(R, t, microscope, win, mode, int(supersample), fill_holes,
                            float(scale), copy=bool(copy))

    def _buffer(self, name, size, dtype):
        """A reused scratch buffer (fresh large arrays cost page faults)."""
        buf = self._ws.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = np.zeros(max(size, 1), dtype)
            self._ws[name] = buf
        return buf[:size]

    def _render(self, R, t, microscope, win, mode, supersample, fill_holes, scale, copy):
        """Core of :meth:`render_batch` on checked input.

        With ``copy=False`` the result is a view into a scratch buffer, valid
        until the next call (the orientation search uses that).
        """
        ss = 1 if mode == "binary" else supersample
        k, row, x, wt, Hs, w = self._crossings(R, t, microscope, win, ss, scale)
        nK = len(R)
        stride = w + 2
        # Each crossing adds its weight at its column of row r and subtracts it
        # at the same column of row r + 1: a difference image D2 whose 2-D
        # integral is the row-wise cumulative sum of the crossings, i.e. the
        # winding number (the K frames stack vertically; the pairs cancel
        # across frame boundaries). The scratch buffer is kept all-zero
        # between calls by clearing only the entries written.
        base = (k * Hs + row) * stride
        acc = self._buffer("acc", nK * Hs * stride + stride, np.float32)
        if mode == "binary":
            idx = base + np.clip(np.ceil(x), 0, w + 1).astype(np.int64)
            val = wt.astype(np.float32)
        else:
            c0 = np.floor(x + 0.5)
            # coverage fractions on a 1/4096 grid: every partial sum is then a
            # dyadic number exactly representable in float32, so the float32
            # integral image is exact (no drift down the columns)
            f = np.round((c0 + 0.5 - x) * _FRAC_STEPS) / _FRAC_STEPS
            i0 = base + np.clip(c0, 0, w + 1).astype(np.int64)
            i1 = base + np.clip(c0 + 1, 0, w + 1).astype(np.int64)
            idx = np.concatenate([i0, i1])
            val = np.concatenate([wt * f, wt * (1.0 - f)]).astype(np.float32)
        idx = np.concatenate([idx, idx + stride])
        np.add.at(acc, idx, np.concatenate([val, -val]))
        rows_all = nK * Hs + 1
        integ = self._buffer("integ", (rows_all + 1) * (stride + 1), np.float32)
        integ = integ.reshape(rows_all + 1, stride + 1)
        cv2.integral(acc.reshape(rows_all, stride), integ, sdepth=cv2.CV_32F)
        acc[idx] = 0.0
        wind = integ[1:nK * Hs + 1, 1:w + 1].reshape(nK, Hs, w)
        if mode == "binary":
            out = np.abs(wind) > 0.5
        else:
            cov = self._buffer("cov", nK * Hs * w, np.float32).reshape(nK, Hs, w)
            # the winding of the front faces is a sum of triangle coverages, exact
            # (dyadic) and so never negative: only the overlaps need clipping
            np.minimum(wind, 1.0, out=cov)
            out = cov
            if ss > 1:
                out = out.reshape(nK, Hs // ss, ss, w).mean(axis=2, dtype=np.float32)
        if fill_holes:
            self._fill_holes_stack(out)
        return out.copy() if copy and out.base is not None else out

    def _fill_holes_stack(self, stack: np.ndarray) -> np.ndarray:
        """Fill holes of a (K, h, w) stack of masks/coverages in place, one flood fill.

        The K frames are stacked into one canvas separated by background rows
        and framed by a background border, so a single ``cv2.floodFill`` from
        the corner reaches every frame's outside background; whatever
        background it does not reach is a hole.
        """
        nK, h, w = stack.shape
        canvas = self._buffer("canvas", (nK * (h + 1) + 1) * (w + 2), np.uint8)
        canvas = canvas.reshape(nK * (h + 1) + 1, w + 2)
        canvas[0] = 0
        body = canvas[1:].reshape(nK, h + 1, w + 2)
        body[:, h] = 0
        body[:, :h, 0] = 0
        body[:, :h, w + 1] = 0
        np.greater(stack, 0.5, out=body[:, :h, 1:w + 1], casting="unsafe")
        cv2.floodFill(canvas, None, (0, 0), 2, flags=4)
        holes = self._buffer("holes", nK * h * w, bool).reshape(nK, h, w)
        np.equal(body[:, :h, 1:w + 1], 0, out=holes)
        np.copyto(stack, np.ones((), stack.dtype), where=holes)
        return stack

    def render(self, R, t, microscope: Microscope, shape=None, window=None,
               mode: str = "binary", supersample: int = 1, fill_holes: bool = False,
               scale: float = 1.0) -> np.ndarray:
        """Silhouette of one pose: (h, w) array (see :meth:`render_batch`)."""
        R = np.asarray(R, dtype=float)
        if R.shape != (3, 3):
            raise ValueError(f"R: expected a (3, 3) rotation, got shape {R.shape}")
        return self.render_batch(R, t, microscope, shape=shape, window=window, mode=mode,
                                 supersample=supersample, fill_holes=fill_holes, scale=scale)[0]


def render_silhouette(mesh, R, t, microscope: Microscope, shape=None, window=None,
                      mode: str = "binary", supersample: int = 1,
                      fill_holes: bool = False) -> np.ndarray:
    """Silhouette of ``mesh`` at pose (R, t): one-shot form of :class:`SilhouetteRenderer`.

    Parameters
    ----------
    mesh : trimesh.Trimesh or ObjectModel
    R : (3, 3) ndarray
    t : (3,) ndarray
        um.
    microscope : Microscope
    shape : (rows, cols), optional
        Defaults to the camera's (height, width) when no window is given.
    window, mode, supersample, fill_holes
        As in :meth:`SilhouetteRenderer.render_batch`.

    Returns
    -------
    (h, w) ndarray
    """
    if shape is None and window is None:
        shape = microscope.camera.shape
    return SilhouetteRenderer(mesh).render(R, t, microscope, shape=shape, window=window,
                                           mode=mode, supersample=supersample,
                                           fill_holes=fill_holes)
