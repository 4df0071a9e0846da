"""The Mitsuba scene of one dataset: a refracting body, a condenser, a sensor.

- The object (IP-L, ``n_object``) is a dielectric in the medium (water). With
  a substrate it stands on a glass slide: glass and IP-L are index-matched
  (both ~1.52), so the contact face is no optical interface; the slide and
  the object are fused into one closed body (a mesh union), with the
  object's index. Without a substrate the object floats in the medium.
- Koehler brightfield: a distant emitting disk above the sample subtends the
  condenser half-angle asin(NA_c / n_medium) from every point of the field,
  so unrefracted background rays are lit exactly when their direction lies
  in the condenser cone. Rays the object refracts into the cone light up
  (bright halos), rays refracted out of it go dark (dark rims).
- The sensor is :class:`simbench.sensor.TelecentricSensor`.

The scene is loaded once per dataset (per worker process); each frame only
moves the body's vertices and the sensor's planes (:meth:`SceneHandle.set_frame`).
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
import trimesh

from .backend import mitsuba

mi = mitsuba()
from . import sensor as _sensor  # noqa: E402,F401  (registers "telecentric")

__all__ = ["SceneHandle", "build_body", "EMITTER_DISTANCE_UM", "SLAB_HALF_WIDTH_UM",
           "SLAB_THICKNESS_UM"]

#: Integrator plugins the bench can render with (``path``: Mitsuba's stock
#: path tracer; others are registered by simbench modules on import).
INTEGRATORS = ["path", "brightfield"]

EMITTER_DISTANCE_UM = 1.0e4     # condenser disk height above the field
SLAB_HALF_WIDTH_UM = 250.0      # the glass slide, much wider than the field and cones
SLAB_THICKNESS_UM = 60.0


def build_body(model, substrate: bool, base_z: float = 0.0) -> trimesh.Trimesh | None:
    """The refracting body in the model frame: the object, fused with its slide.

    ``model`` may be None (an empty field: only the slide, its top at
    ``base_z``, or nothing at all).
    """
    mesh = model.mesh.copy() if model is not None else None
    if not substrate:
        return mesh
    base = base_z if model is None else (
        model.base_z if model.base_z is not None else float(mesh.bounds[0, 2]))
    slab = trimesh.creation.box(extents=(2 * SLAB_HALF_WIDTH_UM, 2 * SLAB_HALF_WIDTH_UM,
                                         SLAB_THICKNESS_UM))
    slab.apply_translation([0.0, 0.0, base - SLAB_THICKNESS_UM / 2.0])
    if mesh is None:
        return slab
    body = trimesh.boolean.union([mesh, slab], engine="manifold")
    if not body.is_watertight:
        raise RuntimeError("the union of the object and its slide is not watertight")
    return body


def _sampler_for(requested: str, spp: int) -> str:
    """A sampler that honours ``spp`` exactly.

    Mitsuba's ``stratified`` and ``ldsampler`` samplers need a square power
    of two (1, 4, 16, 64, 256, ...) and round other counts; those fall back
    to ``independent`` instead of being silently rounded.
    """
    square_pow2 = spp > 0 and spp & (spp - 1) == 0 and int(round(spp ** 0.5)) ** 2 == spp
    if requested in ("stratified", "ldsampler", "multijitter", "orthogonal") and not square_pow2:
        return "independent"
    return requested


@dataclass
class SceneHandle:
    """A loaded scene with its sensor and the handles to change per frame."""

    scene: object
    sensor: object
    params: object
    body_vertices: np.ndarray | None   # (V, 3) model frame; None for an empty field
    base_z: float
    substrate: bool
    spp: int
    debris_vertices: np.ndarray | None = None   # (V, 3) heights above the slide's top
    visitor_vertices: np.ndarray | None = None  # (V, 3) from its base centre

    @classmethod
    def build(cls, model, microscope, substrate: bool, spp: int, max_depth: int = 12,
              sampler: str = "stratified", extra_shapes: dict | None = None,
              condenser_fraction: float = 0.5, integrator: str = "path",
              integrator_options: dict | None = None, condenser=None,
              debris=None, visitor=None) -> "SceneHandle":
        """Load the scene once.

        ``model`` may be None (empty field); ``extra_shapes`` adds Mitsuba
        shape dicts that do not move (test targets such as a knife edge).
        ``integrator`` names a registered Mitsuba integrator plugin taking
        ``max_depth`` (the stock ``path``, or the bench's own, see
        :data:`INTEGRATORS`); ``integrator_options`` are further properties
        of that plugin (``render.integrator_options``, validated by
        :mod:`scenes.scenario`; the plugin rejects any it does not take).
        ``condenser`` (a :class:`scenes.faults.CondenserFaults`, optional)
        tilts the condenser's cone and sets its true NA; the sensor's pupil
        sampling follows the true NA (its strata stay centred on the
        optical axis: a tilted cone straddles them, unbiased, noisier).
        ``debris`` (optional) is ``(centres, sample)``: the (N, 3) centres of
        :meth:`scenes.scenario.Scenario.debris_centres` and the
        :class:`scenes.faults.SampleFaults` with their radius and index:
        dielectric spheres (icospheres of 2562 vertices, smooth normals) in
        one mesh that :meth:`set_frame` moves with the stage. ``visitor``
        (optional): a second part's closed mesh (trimesh, its base centre at
        the origin), of the object's resin, that :meth:`set_frame` places.
        """
        if integrator not in INTEGRATORS:
            raise ValueError(f"render.integrator = {integrator!r}: known: {', '.join(INTEGRATORS)}")
        options = dict(integrator_options or {})
        if "max_depth" in options or "type" in options:
            raise ValueError(f"render.integrator_options: {sorted({'max_depth', 'type'} & set(options))} "
                             "are set by render.max_depth and render.integrator")
        if integrator == "brightfield":
            from . import integrator as _integrator  # noqa: F401  (registers the plugin)
        if condenser is not None and condenser.active:
            from dataclasses import replace
            microscope = replace(microscope, optics=condenser.true_optics(microscope.optics))
        opt = microscope.optics
        body = build_body(model, substrate)
        base = 0.0 if model is None else (
            model.base_z if model.base_z is not None else float(model.mesh.bounds[0, 2]))
        theta_c = np.arcsin(opt.na_condenser / opt.n_medium)
        radius = EMITTER_DISTANCE_UM * np.tan(theta_c)
        with tempfile.TemporaryDirectory() as tmp:
            T = mi.ScalarTransform4f
            sd = {"type": "scene",
                  "integrator": {**options, "type": integrator, "max_depth": int(max_depth)}}
            def dielectric(name, mesh, n_inside, smooth=False):
                """A mesh shape of ``n_inside`` in the medium, written to the scene's folder."""
                path = os.path.join(tmp, f"{name}.ply")
                mesh.export(path)
                sd[name] = {"type": "ply", "filename": path, "face_normals": not smooth,
                            "bsdf": {"type": "dielectric", "int_ior": float(n_inside),
                                     "ext_ior": float(opt.n_medium)}}
                return np.asarray(mesh.vertices, dtype=np.float64)

            if body is not None:
                dielectric("body", body, opt.n_object)
            debris_v = None
            if debris is not None and len(debris[0]):
                centres, sample = debris
                ball = trimesh.creation.icosphere(subdivisions=4, radius=float(sample.debris_radius_um))
                parts = [trimesh.Trimesh(ball.vertices + c, ball.faces, process=False) for c in centres]
                debris_v = dielectric("debris", trimesh.util.concatenate(parts), sample.debris_index, smooth=True)
            visitor_v = None if visitor is None else dielectric("visitor", visitor, opt.n_object)
            sd.update(extra_shapes or {})
            if condenser is not None and condenser.tilt_deg:
                # the disk's centre along the tilted axis, its face (local +z) to the origin
                centre = [float(v) for v in EMITTER_DISTANCE_UM * condenser.axis()]
                place = T().look_at(origin=centre, target=[0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0]) \
                    @ T().scale(float(radius))
            else:
                place = T().translate([0.0, 0.0, EMITTER_DISTANCE_UM]).scale(float(radius)) \
                    .rotate([1, 0, 0], 180.0)
            sd["condenser"] = {
                    "type": "disk", "to_world": place,
                    "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}},
                }
            # the parser merges meshes of one material into one shape: the visitor (the
            # object's resin) must stay its own to be moved on its own
            scene = mi.load_dict(sd, optimize=visitor is None)
        sdict = _sensor.sensor_dict(microscope, substrate, condenser_fraction=condenser_fraction)
        sdict["sampler"] = {"type": _sampler_for(sampler, int(spp)), "sample_count": int(spp)}
        sensor = mi.load_dict(sdict)
        params = mi.traverse(scene)
        return cls(scene=scene, sensor=sensor, params=params,
                   body_vertices=None if body is None else np.asarray(body.vertices, dtype=np.float64),
                   base_z=base,
                   substrate=substrate, spp=int(spp), debris_vertices=debris_v, visitor_vertices=visitor_v)

    def set_frame(self, R: np.ndarray, t: np.ndarray, focal_z: float,
                  start_z: float | None = None, interface_z: float | None = None,
                  visitor_at=None) -> None:
        """Pose the body and move the focal plane (no reload, no recompilation).

        ``start_z`` overrides where rays start without a substrate (below
        every shape; by default 1 um below the body). ``interface_z`` (the
        slide's top in this frame, :attr:`scenes.scenario.FramePoses.interface_z`)
        places the debris, which ride the stage; required where there are any.
        ``visitor_at`` (x, y, height above the slide's top; a row of
        :meth:`scenes.scenario.Scenario.visitor_path`) places the visitor's
        base centre; required where there is one.
        """
        R = np.asarray(R, float)
        t = np.asarray(t, float)
        normal = R @ np.array([0.0, 0.0, 1.0])
        point = t + R @ np.array([0.0, 0.0, self.base_z])
        low = np.inf          # the lowest shape: rays without a slide start below it
        if self.debris_vertices is not None:
            if interface_z is None:
                raise ValueError("set_frame: interface_z is required where the scene has debris")
            D = self.debris_vertices + np.array([0.0, 0.0, float(interface_z)])
            self.params["debris.vertex_positions"] = mi.Float(D.astype(np.float32).ravel())
            low = float(D[:, 2].min())
        if self.visitor_vertices is not None:
            if visitor_at is None or interface_z is None:
                raise ValueError("set_frame: visitor_at and interface_z are required where the scene has a visitor")
            x, y, h = (float(v) for v in visitor_at)
            P = self.visitor_vertices + np.array([x, y, float(interface_z) + h])
            self.params["visitor.vertex_positions"] = mi.Float(P.astype(np.float32).ravel())
            low = min(low, float(P[:, 2].min()))
        if self.body_vertices is not None:
            V = self.body_vertices @ R.T + t
            self.params["body.vertex_positions"] = mi.Float(V.astype(np.float32).ravel())
            self.params.update()
            start = min(float(V[:, 2].min()), low) - 1.0
        else:
            if self.debris_vertices is not None or self.visitor_vertices is not None:
                self.params.update()
            start = float(min(focal_z, point[2], low)) - 1.0
        self.sensor.set_frame(focal_z, point, normal, start if start_z is None else start_z)

    def render(self, seed: int) -> np.ndarray:
        """Mean radiance per pixel, (H, W) float32."""
        img = mi.render(self.scene, sensor=self.sensor, spp=self.spp, seed=int(seed))
        return np.asarray(img, dtype=np.float32)[..., 0]
