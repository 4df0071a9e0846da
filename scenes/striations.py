"""Layer striations of a printed prism: the walls a print's slicing leaves.

A two-photon print is written layer by layer, each layer a row of voxels
whose rounded flanks make the side walls scalloped: every layer bulges out at
its middle and meets the next in a groove. :func:`wall_offset` is that profile
(a semicircle per layer, scaled to its depth, centred so that the meshed
wall's mean position is the CAD's); :func:`striated_prism` builds the prism of a
cross-section with its side walls moved by it. The layers start at the base
(the print starts on the slide).
"""
from __future__ import annotations

import numpy as np
import shapely.geometry as sg
import shapely.geometry.polygon as sgp
import trimesh

from .errors import ConfigError

__all__ = ["wall_offset", "layer_levels", "striated_prism", "striated", "LEVELS_PER_LAYER"]

#: wall levels per layer: its profile sampled at 8 heights evenly spaced in the
#: semicircle's angle, denser towards the grooves, so that the chords stay within 10 % of
#: the depth of the smooth profile (at a height, nearest the grooves; 18 % with even heights)
LEVELS_PER_LAYER = 8


def layer_levels() -> np.ndarray:
    """(K + 1,) the heights within a layer, as fractions u of it, where the wall is sampled:
    u_k = (1 - cos(pi k / K)) / 2, K = :data:`LEVELS_PER_LAYER` (denser towards the grooves,
    where the profile is steep)."""
    return (1.0 - np.cos(np.pi * np.arange(LEVELS_PER_LAYER + 1) / LEVELS_PER_LAYER)) / 2.0


def _bulge(u) -> np.ndarray:
    return np.sqrt(np.clip(1.0 - (2.0 * np.asarray(u, float) - 1.0) ** 2, 0.0, None))


def _sampled_mean() -> float:
    """The mean over a layer of the wall the mesh samples (chords between the levels)."""
    u = layer_levels()
    b = _bulge(u)
    return float(np.sum(np.diff(u) * (b[1:] + b[:-1]) / 2.0))


def wall_offset(z, z0: float, step: float, depth: float) -> np.ndarray:
    """Outward displacement (um) of the wall at heights ``z`` over layers of ``step`` from
    ``z0``: ``depth (sqrt(1 - (2u - 1)^2) - m)``, u the height's fraction of its layer and m
    the mean of that semicircle as the mesh samples it (its chords between
    :func:`layer_levels`; 0.77, against pi/4 for the smooth one), so that the meshed wall's
    mean position is the CAD's. The bulge at a layer's middle is ``depth (1 - m)``, the
    groove between layers ``-depth m``."""
    u = np.mod((np.asarray(z, float) - z0) / step, 1.0)
    return depth * (_bulge(u) - _SAMPLED_MEAN)


_SAMPLED_MEAN = _sampled_mean()


def _rings(poly: sg.Polygon) -> list[np.ndarray]:
    """Each ring of the polygon (exterior counter-clockwise, holes clockwise: the solid on
    the left) as (M, 2) vertices without the closing repeat."""
    p = sgp.orient(poly, 1.0)
    return [np.asarray(r.coords)[:-1] for r in (p.exterior, *p.interiors)]


def _miter_normals(ring: np.ndarray) -> np.ndarray:
    """Per vertex the offset direction that moves both adjacent edges out by one unit."""
    e = np.roll(ring, -1, axis=0) - ring
    n = np.c_[e[:, 1], -e[:, 0]] / np.linalg.norm(e, axis=1)[:, None]     # outward (solid on the left)
    prev = np.roll(n, 1, axis=0)
    c = 1.0 + (prev * n).sum(1)
    if np.any(c < 0.2):                      # corners sharper than ~37 deg: the miter runs away
        k = int(np.argmin(c))
        angle = 180.0 - float(np.degrees(np.arccos(np.clip(c[k] - 1.0, -1.0, 1.0))))
        raise ConfigError("faults.part.striation_depth_um", f"a {angle:.0f} deg corner at "
                          f"({ring[k, 0]:.3g}, {ring[k, 1]:.3g}) um",
                          "striations cannot follow a cross-section's corner sharper than 37 deg")
    return (prev + n) / c[:, None]


def striated_prism(poly: sg.Polygon, z0: float, z1: float, step: float, depth: float) -> trimesh.Trimesh:
    """The prism of cross-section ``poly`` from ``z0`` to ``z1`` with its side walls moved
    out by :func:`wall_offset` (every edge of the section offset by the same amount, its
    corners mitred), sampled at :func:`layer_levels` in each layer, and at the top;
    the caps are the offset sections at ``z0`` and ``z1``. Closed, outward normals."""
    n_layers = int(np.ceil((z1 - z0) / step - 1e-9))
    z = (z0 + step * (np.arange(n_layers)[:, None] + layer_levels()[None, :-1])).ravel()
    z = np.r_[z[z < z1 - 1e-9], z1]
    d = wall_offset(z, z0, step, depth)
    parts, caps = [], {0: [], len(z) - 1: []}
    for ring in _rings(poly):
        m = _miter_normals(ring)
        M, L = len(ring), len(z)
        V = (ring[None, :, :] + d[:, None, None] * m[None, :, :]).reshape(-1, 2)
        V = np.c_[V, np.repeat(z, M)]
        lv, iv = np.meshgrid(np.arange(L - 1), np.arange(M), indexing="ij")
        a = lv * M + iv
        b = lv * M + (iv + 1) % M
        F = np.r_[np.c_[a.ravel(), b.ravel(), (b + M).ravel()], np.c_[a.ravel(), (b + M).ravel(), (a + M).ravel()]]
        parts.append(trimesh.Trimesh(vertices=V, faces=F, process=False))
        for lev in caps:
            caps[lev].append(V[lev * M:(lev + 1) * M, :2])
    for lev, rings in caps.items():
        section = sg.Polygon(rings[0], rings[1:])
        v2, f = trimesh.creation.triangulate_polygon(section)
        top = lev != 0
        cap = trimesh.Trimesh(vertices=np.c_[v2, np.full(len(v2), z[lev])], faces=f if top else f[:, ::-1],
                              process=False)
        parts.append(cap)
    mesh = trimesh.util.concatenate(parts)
    mesh.merge_vertices(digits_vertex=9)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.fix_normals()
    return mesh


def striated(model, step: float, depth: float, name: str = "faults.part.striation_step_um"):
    """The parametric gear ``model`` (an :class:`~scenes.model.ObjectModel` that
    :func:`scenes.gear.build_gear` made) printed in layers of ``step`` (um) whose walls bulge
    by ``depth`` (um): its mesh replaced by :func:`striated_prism` of its cross-section, its
    features and base kept, its symmetries too but for the half-turns about in-plane axes
    where the height is not a whole number of layers. Other models are refused, naming ``name``: their
    walls are not known as a cross-section."""
    from dataclasses import fields

    from .gear import GearSpec, gear_polygon
    from .model import ObjectModel

    info = model.info or {}
    if info.get("kind") != "gear":
        raise ConfigError(name, step, "striates the parametric gear ([object] gear) only: a mesh "
                                      "from a file has no cross-section to stack")
    spec = GearSpec(**{f.name: info[f.name] for f in fields(GearSpec)})
    z0 = float(model.base_z)
    mesh = striated_prism(gear_polygon(spec), z0, z0 + spec.height, step, depth)
    sym = model.symmetries
    layers = spec.height / step
    if abs(layers - round(layers)) > 1e-6:
        # a part layer at the top: the half-turns about in-plane axes no longer map it on itself
        sym = sym[sym[:, 2, 2] > 0]
    return ObjectModel(mesh=mesh, feature_names=list(model.feature_names),
                       feature_points=model.feature_points.copy(), symmetries=sym.copy(),
                       base_z=model.base_z, info=dict(info))
