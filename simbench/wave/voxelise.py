"""The object's refractive index on the multislice grid, from its mesh.

Each slice (thickness dz, planes normal to the optical axis) holds the share
of each pixel that the object's cross-section at the slice's mid-plane
covers: the mesh cut by that plane (trimesh), its loops filled by the
even-odd rule on a grid ``supersample`` times finer, averaged back. The
slice's index contrast is that share times (n_object - n_medium).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.errors import ConfigError

__all__ = ["Grid", "slice_centres", "coverage"]


@dataclass(frozen=True)
class Grid:
    """A periodic lateral grid: ``nx`` x ``ny`` samples ``dx`` um apart, column i at world
    x = x0 + i dx, row j at y = y0 + j dx (pixel centres)."""

    nx: int
    ny: int
    dx: float
    x0: float
    y0: float

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)


def slice_centres(z_exit: float, z_top: float, dz: float) -> tuple[np.ndarray, float]:
    """Mid-planes of the slices from ``z_top`` down to ``z_exit`` (world z, the light going
    towards -z), in the order the light crosses them, and the slice thickness: ``dz``
    shrunk so that a whole number of slices fills the span exactly (faces at the span's
    ends then lie on slice boundaries)."""
    span = float(z_top) - float(z_exit)
    if not span > 0 or not dz > 0:
        raise ConfigError("slices", (z_exit, z_top, dz), "need z_top > z_exit and dz > 0")
    n = int(np.ceil(span / dz - 1e-9))
    d = span / n
    return z_top - d * (np.arange(n) + 0.5), d


_SHIFT = 8        # fractional bits of the vertices handed to OpenCV's polygon fill


def _fill(loops, grid: Grid, ss: int) -> np.ndarray:
    import cv2
    xs = np.concatenate([lp[:, 0] for lp in loops])
    ys = np.concatenate([lp[:, 1] for lp in loops])
    i0 = max(int(np.floor((xs.min() - grid.x0) / grid.dx)) - 1, 0)
    i1 = min(int(np.ceil((xs.max() - grid.x0) / grid.dx)) + 2, grid.nx)
    j0 = max(int(np.floor((ys.min() - grid.y0) / grid.dx)) - 1, 0)
    j1 = min(int(np.ceil((ys.max() - grid.y0) / grid.dx)) + 2, grid.ny)
    out = np.zeros(grid.shape, np.float32)
    if i1 <= i0 or j1 <= j0:
        return out
    fine = np.zeros(((j1 - j0) * ss, (i1 - i0) * ss), np.uint8)
    # fine sample k of pixel i sits at x0 + (i - 1/2 + (k + 1/2) / ss) dx
    step = grid.dx / ss
    fx0 = grid.x0 + (i0 - 0.5) * grid.dx + 0.5 * step
    fy0 = grid.y0 + (j0 - 0.5) * grid.dx + 0.5 * step
    one = np.zeros_like(fine)
    for lp in loops:
        pts = np.stack([(lp[:, 0] - fx0) / step, (lp[:, 1] - fy0) / step], axis=1)
        one[:] = 0
        cv2.fillPoly(one, [np.round(pts * (1 << _SHIFT)).astype(np.int32)], 1, cv2.LINE_8, _SHIFT)
        fine ^= one
    out[j0:j1, i0:i1] = fine.reshape(j1 - j0, ss, i1 - i0, ss).mean(axis=(1, 3))
    return out


def coverage(mesh, z_centres, grid: Grid, supersample: int = 4) -> np.ndarray:
    """(S, Ny, Nx) share of each pixel inside ``mesh`` (world coordinates, a closed
    trimesh) at each plane z = ``z_centres[s]``."""
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise ConfigError("supersample", supersample, "must be an integer >= 1")
    out = np.zeros((len(z_centres),) + grid.shape, np.float32)
    seen = {}
    for s, z in enumerate(z_centres):
        path = mesh.section(plane_origin=[0.0, 0.0, float(z)], plane_normal=[0.0, 0.0, 1.0])
        if path is None:
            continue
        loops = [np.asarray(lp, float)[:, :2] for lp in path.discrete if len(lp) >= 3]
        if not loops:
            continue
        key = b"".join(np.round(lp, 9).tobytes() for lp in sorted(loops, key=lambda a: tuple(a.min(0))))
        if key not in seen:
            seen[key] = _fill(loops, grid, int(supersample))
        out[s] = seen[key]
    return out
