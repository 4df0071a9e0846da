"""A rigid micro-object: closed mesh, named 3-D feature points, symmetries.

The model frame is in micrometres. Symmetries follow the BOP toolkit's
``symmetries_discrete``: 4x4 model-frame transforms S with S(model) = model
(the identity included), so two poses (R, t) and (R S_R, t + R S_t) look the
same.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .errors import ConfigError, is_real, require

__all__ = ["ObjectModel", "load_model", "check_closed_mesh", "ROUNDING_SEGMENTS"]

#: segments about the circumference of the polyhedral ball that rounds a printed part's
#: edges (ObjectModel.rounded): 24, facets of 15 deg
ROUNDING_SEGMENTS = 24


_OPENED: dict = {}     # (mesh, features, radius digest) -> the checked rounded mesh, reused


def _opened(model: "ObjectModel", radius: float, name: str) -> trimesh.Trimesh:
    """``model``'s mesh opened by a ball of ``radius`` and checked (see
    :meth:`ObjectModel.rounded`); memoised, as a scenario parsed again asks it again."""
    import hashlib

    import manifold3d

    V, F = np.asarray(model.mesh.vertices, np.float32), np.asarray(model.mesh.faces, np.uint32)
    key = hashlib.sha1(V.tobytes() + F.tobytes() + model.feature_points.tobytes()
                       + np.float64(radius).tobytes()).hexdigest()
    if key not in _OPENED:
        solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=V, tri_verts=F))
        ball = manifold3d.Manifold.sphere(radius, ROUNDING_SEGMENTS)
        core = solid.minkowski_difference(ball)
        # counted on the eroded core: an object eroded away would come back as the lone ball
        pieces, cad = (0 if core.is_empty() else len(core.decompose())), len(solid.decompose())
        require(pieces == cad, name, radius,
                f"erases part of the object (its core falls into {pieces} pieces, the CAD has {cad}): "
                "a feature thinner than twice the radius cannot be printed")
        m = core.minkowski_sum(ball).to_mesh64()
        mesh = trimesh.Trimesh(vertices=np.asarray(m.vert_properties, float)[:, :3],
                               faces=np.asarray(m.tri_verts, np.int64), process=True)
        if len(model.feature_points):
            # a rounded corner keeps its virtual corner within r (sqrt(1 / sin^2(a/2) + 1) - 1)
            # of the surface, a in-plane angle a: 0.73 r for a right angle, 2 r down to 41 deg;
            # further off, the radius took a feature away (a tooth thinner than 2 r)
            gap = np.abs(trimesh.proximity.ProximityQuery(mesh).signed_distance(model.feature_points))
            k = int(np.argmax(gap))
            require(gap[k] <= 2.0 * radius, name, radius,
                    f"takes away the feature {model.feature_names[k]!r}: it lies {gap[k]:.3g} um from "
                    f"the rounded surface, beyond twice the radius (a feature thinner than 2 r, or "
                    "a corner sharper than 41 deg)")
        if len(_OPENED) >= 8:
            _OPENED.pop(next(iter(_OPENED)))
        _OPENED[key] = mesh
    return _OPENED[key].copy()


def check_closed_mesh(mesh: trimesh.Trimesh, name: str = "model.mesh") -> None:
    """Raise :class:`ConfigError` unless ``mesh`` is watertight with outward normals."""
    require(len(mesh.faces) > 0, name, f"{len(mesh.faces)} faces", "mesh is empty")
    require(bool(mesh.is_watertight), name, f"{len(mesh.faces)} faces",
            "mesh must be closed (watertight): a refracting body needs an inside")
    require(bool(mesh.is_winding_consistent), name, "winding", "faces must be consistently wound")
    require(float(mesh.volume) > 0, name, f"volume {float(mesh.volume):.4g}",
            "normals must point outward (positive signed volume)")


@dataclass
class ObjectModel:
    """A rigid object as the bench and the estimators see it.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Closed, outward-oriented surface in the model frame (um).
    feature_names : list of str
        Names of the feature points, e.g. ``"t03_tip_lead_top"``.
    feature_points : (F, 3) ndarray
        Feature points in the model frame (um).
    symmetries : (S, 4, 4) ndarray
        Discrete symmetry transforms of the model frame, identity first.
    base_z : float or None
        Model z of the face the object stands on (for a substrate), if any.
    info : dict
        Free-form description (e.g. the gear parameters).
    """

    mesh: trimesh.Trimesh
    feature_names: list[str]
    feature_points: np.ndarray
    symmetries: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    base_z: float | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.feature_points = np.asarray(self.feature_points, dtype=float).reshape(-1, 3)
        require(len(self.feature_names) == len(self.feature_points), "model.feature_names",
                len(self.feature_names), f"must match {len(self.feature_points)} feature points")
        require(len(set(self.feature_names)) == len(self.feature_names), "model.feature_names",
                "duplicates", "feature names must be unique")
        self.symmetries = np.asarray(self.symmetries, dtype=float).reshape(-1, 4, 4)
        check_closed_mesh(self.mesh)

    @property
    def features(self) -> dict[str, np.ndarray]:
        return {n: p for n, p in zip(self.feature_names, self.feature_points)}

    def feature_index(self, names) -> np.ndarray:
        """Indices of the named features (KeyError names the unknown one)."""
        lookup = {n: i for i, n in enumerate(self.feature_names)}
        out = []
        for n in names:
            if n not in lookup:
                raise ConfigError("features", n, "no such feature in the model")
            out.append(lookup[n])
        return np.array(out, dtype=int)

    def select(self, pattern: str) -> list[str]:
        """Feature names containing every '*'-separated part of ``pattern``."""
        parts = [p for p in pattern.split("*") if p]
        return [n for n in self.feature_names if all(p in n for p in parts)]

    @property
    def diameter(self) -> float:
        """Largest distance between two mesh vertices (BOP's model diameter)."""
        hull = self.mesh.convex_hull.vertices
        d = hull[:, None, :] - hull[None, :, :]
        return float(np.sqrt((d ** 2).sum(-1)).max())

    def scaled(self, factors) -> "ObjectModel":
        """The same object with its model-frame lengths multiplied by ``factors`` (sx, sy,
        sz), about its base's centre (x = y = 0, z = ``base_z``, or 0 without a base), so
        that it still stands where it stood: a printed part that shrank.

        Its symmetries are kept, which holds for the rotations about z of a gear when
        sx = sy.
        """
        f = np.asarray(factors, dtype=float).reshape(3)
        require(bool(np.all(f > 0)), "model.scale", f.tolist(), "factors must be > 0")
        about = np.array([0.0, 0.0, self.base_z if self.base_z is not None else 0.0])
        mesh = self.mesh.copy()
        mesh.vertices = (mesh.vertices - about) * f + about
        return ObjectModel(mesh=mesh, feature_names=list(self.feature_names),
                           feature_points=(self.feature_points - about) * f + about,
                           symmetries=self.symmetries.copy(), base_z=self.base_z,
                           info=dict(self.info))

    def rounded(self, radius: float, name: str = "model.edge_radius_um") -> "ObjectModel":
        """The same object with every convex edge and corner rounded to ``radius`` (um),
        as a print's voxel leaves them: the solid's morphological opening by a ball (its
        Minkowski difference with the ball, then the sum), so each convex edge becomes a
        cylinder and each convex corner a sphere of that radius, while flat faces, concave
        edges and the base plane stay where they were. The ball is a polyhedron of
        :data:`ROUNDING_SEGMENTS` segments about its circumference (its faces' normals
        within 7.5 deg of the true sphere's). The feature points (the CAD's corners, now
        virtual), the symmetries and ``base_z`` are kept. ``name`` is the field a refusal
        names: a radius that erases a part of the object (a tooth thinner than two radii)
        is refused, as the print would have lost it.
        """
        require(is_real(radius) and 0 < radius, name, radius, "must be a number > 0 (um)")
        mesh = _opened(self, float(radius), name)
        return ObjectModel(mesh=mesh, feature_names=list(self.feature_names),
                           feature_points=self.feature_points.copy(), symmetries=self.symmetries.copy(),
                           base_z=self.base_z, info=dict(self.info))

    def save(self, directory: str | Path) -> None:
        """Write ``model.ply`` and ``model_info.json`` (features, symmetries)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.mesh.export(directory / "model.ply")
        info = {
            "units": "um",
            "features": {n: [float(x) for x in p] for n, p in self.features.items()},
            "symmetries_discrete": [s.reshape(-1).tolist() for s in self.symmetries],
            "base_z": self.base_z,
            "diameter": self.diameter,
            "info": self.info,
        }
        (directory / "model_info.json").write_text(json.dumps(info, indent=1))


def load_model(mesh_path: str | Path, features: str | Path | dict | None = None,
               symmetries=None, base_z: float | None = None) -> ObjectModel:
    """Bring your own object: a closed mesh (STL/OBJ/PLY, um) and feature points.

    Parameters
    ----------
    mesh_path : path
        Mesh file; must be closed. Units are micrometres.
    features : path or dict, optional
        JSON ``{"name": [x, y, z], ...}`` or a ``model_info.json`` written by
        :meth:`ObjectModel.save`, or CSV lines ``name,x,y,z``. If omitted and
        ``mesh_path`` sits beside a ``model_info.json``, that is used.
    symmetries : array-like (S, 4, 4), optional
        Discrete symmetries; identity only if omitted.
    """
    mesh_path = Path(mesh_path)
    if not mesh_path.is_file():
        raise ConfigError("model.mesh", str(mesh_path), "file not found")
    try:
        mesh = trimesh.load(mesh_path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types
        raise ConfigError("model.mesh", str(mesh_path), f"cannot be read as a mesh: {exc}") from exc
    if features is None and (mesh_path.parent / "model_info.json").is_file():
        features = mesh_path.parent / "model_info.json"
    names, pts, info = [], [], {}
    if isinstance(features, dict):
        items = features.items()
    elif features is not None:
        fpath = Path(features)
        if not fpath.is_file():
            raise ConfigError("model.features", str(fpath), "file not found")
        if fpath.suffix.lower() == ".json":
            data = json.loads(fpath.read_text())
            if "features" in data:
                info = data
                data = data["features"]
            items = data.items()
        else:
            items = []
            for k, line in enumerate(fpath.read_text().splitlines()):
                if not line.strip() or line.startswith("#"):
                    continue
                parts = [p.strip() for p in line.split(",")]
                if len(parts) != 4:
                    raise ConfigError(f"model.features line {k + 1}", line, "expected name,x,y,z")
                items.append((parts[0], [float(p) for p in parts[1:]]))
    else:
        items = []
    for n, p in items:
        names.append(str(n))
        pts.append([float(x) for x in p])
    if symmetries is None and "symmetries_discrete" in info:
        symmetries = np.array(info["symmetries_discrete"]).reshape(-1, 4, 4)
    if base_z is None:
        base_z = info.get("base_z")
    return ObjectModel(mesh=mesh, feature_names=names,
                       feature_points=np.array(pts).reshape(-1, 3),
                       symmetries=np.eye(4)[None] if symmetries is None else symmetries,
                       base_z=base_z, info=info.get("info", {}))
