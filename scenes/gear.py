"""Parametric micro-gear CAD (trimesh) with named tooth-corner features.

The gear is a prism: a toothed outline in the x-y plane, extruded along z,
centred on the model origin (z from -height/2 to +height/2), with an optional
round bore. Each tooth is a trapezoid between the root and tip circles; its
four outline corners (two on the root circle, two on the tip circle), on the
top and on the bottom face, are the named feature points the paper's local
windows sit on.

Feature names: ``t{k:02d}_{tip|root}_{a|b}_{top|bot}``; tooth k is centred at
angle ``phase + k * 360/N`` degrees, corner ``a`` on its clockwise (smaller
angle) flank, ``b`` on the other.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np
import shapely.geometry as sg
import trimesh

from .errors import require
from .geometry import rot_x, rot_z
from .model import ObjectModel

__all__ = ["GearSpec", "gear_outline", "gear_polygon", "build_gear"]


@dataclass(frozen=True)
class GearSpec:
    """Gear parameters (lengths in um, angles in degrees).

    Attributes
    ----------
    teeth : int
        Number of teeth N (the gear's N-fold symmetry).
    tip_radius, root_radius : float
        Radii of the tip (addendum) and root (dedendum) circles.
    bore_radius : float
        Radius of the central hole; 0 for none.
    height : float
        Thickness along z (the paper's gear is 11.2 um tall).
    tip_width : float
        Angular width of a tooth at the tip, as a fraction of the pitch angle.
    root_width : float
        Angular width of a tooth at the root, as a fraction of the pitch angle
        (>= tip_width gives tapered flanks; equal gives radial flanks).
    phase_deg : float
        Angle of tooth 0's centre line.
    arc_segments : int
        Segments per tip or root arc of the outline.
    """

    teeth: int = 8
    tip_radius: float = 9.0
    root_radius: float = 7.0
    bore_radius: float = 2.5
    height: float = 11.2
    tip_width: float = 0.35
    root_width: float = 0.5
    phase_deg: float = 0.0
    arc_segments: int = 6

    def __post_init__(self):
        f = "gear"
        require(isinstance(self.teeth, (int, np.integer)) and 3 <= self.teeth <= 200,
                f"{f}.teeth", self.teeth, "must be an integer in [3, 200]")
        require(self.height > 0, f"{f}.height", self.height, "must be > 0 um")
        require(self.root_radius > 0, f"{f}.root_radius", self.root_radius, "must be > 0 um")
        require(self.tip_radius > self.root_radius, f"{f}.tip_radius", self.tip_radius,
                f"must exceed root_radius = {self.root_radius}")
        require(0 <= self.bore_radius < self.root_radius * 0.95, f"{f}.bore_radius",
                self.bore_radius, f"must be in [0, 0.95 * root_radius = {0.95 * self.root_radius:.3g})")
        require(0 < self.tip_width <= self.root_width, f"{f}.tip_width", self.tip_width,
                f"must be in (0, root_width = {self.root_width}]")
        require(0 < self.root_width < 1, f"{f}.root_width", self.root_width, "must be in (0, 1)")
        require(isinstance(self.arc_segments, (int, np.integer)) and 1 <= self.arc_segments <= 64,
                f"{f}.arc_segments", self.arc_segments, "must be an integer in [1, 64]")


def _arc(r: float, a0: float, a1: float, n: int, include_end: bool) -> np.ndarray:
    a = np.linspace(a0, a1, n + 1)
    if not include_end:
        a = a[:-1]
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def gear_outline(spec: GearSpec) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Counter-clockwise outline (M, 2) and the 2-D tooth corners by name."""
    n = spec.teeth
    pitch = 2 * np.pi / n
    wt, wr = spec.tip_width * pitch, spec.root_width * pitch
    phase = np.radians(spec.phase_deg)
    pts, corners = [], {}
    for k in range(n):
        c = phase + k * pitch
        ra, ta, tb, rb = c - wr / 2, c - wt / 2, c + wt / 2, c + wr / 2
        corners[f"t{k:02d}_root_a"] = np.array([spec.root_radius * np.cos(ra), spec.root_radius * np.sin(ra)])
        corners[f"t{k:02d}_tip_a"] = np.array([spec.tip_radius * np.cos(ta), spec.tip_radius * np.sin(ta)])
        corners[f"t{k:02d}_tip_b"] = np.array([spec.tip_radius * np.cos(tb), spec.tip_radius * np.sin(tb)])
        corners[f"t{k:02d}_root_b"] = np.array([spec.root_radius * np.cos(rb), spec.root_radius * np.sin(rb)])
        pts.append(corners[f"t{k:02d}_root_a"][None])
        pts.append(_arc(spec.tip_radius, ta, tb, spec.arc_segments, include_end=True))
        # root arc from this tooth's b flank to the next tooth's a flank
        nxt = c + pitch - wr / 2
        pts.append(_arc(spec.root_radius, rb, nxt, spec.arc_segments, include_end=False))
    return np.concatenate(pts, axis=0), corners


def gear_polygon(spec: GearSpec) -> sg.Polygon:
    """The gear's cross-section: its toothed outline with the bore as a hole."""
    outline, _ = gear_outline(spec)
    holes = []
    if spec.bore_radius > 0:
        m = max(24, 4 * spec.arc_segments)
        holes = [_arc(spec.bore_radius, 0, 2 * np.pi, m, include_end=False)[::-1]]
    poly = sg.Polygon(outline, holes)
    require(poly.is_valid, "gear", asdict(spec), "outline polygon is self-intersecting")
    return poly


def build_gear(spec: GearSpec | None = None) -> ObjectModel:
    """The micro-gear as an :class:`ObjectModel` (watertight, outward normals).

    Symmetries: the N rotations about z, and (the outline being mirror
    symmetric about each tooth's centre line and the prism about its
    mid-plane) the N half-turns about in-plane axes, 2N in all.
    """
    spec = spec or GearSpec()
    _, corners2d = gear_outline(spec)
    mesh = trimesh.creation.extrude_polygon(gear_polygon(spec), spec.height)
    mesh.apply_translation([0.0, 0.0, -spec.height / 2.0])
    mesh.merge_vertices()
    mesh.fix_normals()

    names, pts = [], []
    for face, z in (("top", spec.height / 2.0), ("bot", -spec.height / 2.0)):
        for key, xy in corners2d.items():
            names.append(f"{key}_{face}")
            pts.append([xy[0], xy[1], z])
    # order: by tooth, then corner, then face: stable and readable
    order = np.lexsort((names, ))
    names = [names[i] for i in order]
    pts = np.array(pts)[order]

    sym = []
    phase = np.radians(spec.phase_deg)
    for flip in (False, True):
        for k in range(spec.teeth):
            S = np.eye(4)
            Rz = rot_z(2 * np.pi * k / spec.teeth)
            if flip:
                # half-turn about the centre line of tooth 0 (angle = phase)
                axis_R = rot_z(phase) @ rot_x(np.pi) @ rot_z(-phase)
                S[:3, :3] = Rz @ axis_R
            else:
                S[:3, :3] = Rz
            sym.append(S)
    return ObjectModel(mesh=mesh, feature_names=names, feature_points=pts,
                       symmetries=np.array(sym), base_z=-spec.height / 2.0,
                       info={"kind": "gear", **asdict(spec)})
