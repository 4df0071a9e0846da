"""Scenario presets in TOML: object, optics, camera, motion, render quality, seed.

A scenario file has these tables (all optional except where noted; every
key is validated and an unknown key is an error naming it)::

    name = "global-triangle"       # required
    description = "..."
    seed = 1                       # all randomness derives from it
    frames = 120                   # number of frames
    fps = 10.0                     # frame rate (s^-1) of the programs' clock

    [gear]      GearSpec fields    # or [model] mesh = "x.stl", features = "x.json"
    [optics]    Optics fields
    [camera]    Camera fields
    [sample]
    substrate = true               # stands on a glass slide (index-matched contact)
    position_um = [0.0, 0.0]       # x, y of the object origin in the world
    orientation_deg = [0, 0, 0]    # base Rz, Ry, Rx (R = Rz Ry Rx)
    focus_offset_um = 0.0          # focal plane z minus object-origin z at stage z = 0
    stage_range_um = [-50.0, 50.0] # piezo travel; a program leaving it is an error
    [stage]     kind = ...         # piezo program (scenes.trajectory), default hold 0
    [rotation]  kind = ..., axis = "x" | "y" | "z"
    [motion]    kind = "random6dof", xy_um, z_um, tilt_deg, spin_deg, ...
    [render]    spp, max_depth, integrator, psf, camera_noise, keep_radiance, workers,
                engine = "ray" | "wave", wave_directions
    [render.integrator_options]    options of the integrator plugin (see
                                   INTEGRATOR_OPTIONS), e.g. split_min_r = 0.2
    [faults.part], [faults.lamp], [faults.stage], [faults.camera],
    [faults.condenser], [faults.sample]
                the true world's departures from the nominal one, each off by
                default (scenes.faults): the printed part, the lamp, the
                piezo and the focus, the camera, the condenser's alignment,
                the slide's tilt

World frame: z is the optical axis from the objective into the sample. The
objective is fixed; the stage moves the sample (slide and object) along z.
The object's origin sits at world z = stage z (plus [motion] offsets); the
focal plane inside the medium follows :meth:`Microscope.focal_plane_z` with
the cover-glass interface at the object's base.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, asdict, fields
from pathlib import Path

import numpy as np

from .camera import Camera, Microscope, Optics, pixel_to_world_xy, project
from .errors import ConfigError, collect, is_int, is_real, raise_all, real_in, require
from .faults import DEBRIS_GAP_UM, FAULT_GROUPS, STREAM_DEBRIS, STREAM_STAGE, Faults
from .gear import GearSpec, build_gear
from .geometry import euler_zyx_to_matrix
from .model import ObjectModel, load_model
from . import trajectory as traj

__all__ = ["RenderSettings", "SampleSettings", "Scenario", "FramePoses", "load_scenario",
           "scenario_from_dict", "preset_path", "list_presets", "INTEGRATOR_OPTIONS", "IntegratorOption"]

PRESET_DIR = Path(__file__).parent / "presets"
_TOP_KEYS = {"name", "description", "seed", "frames", "fps", "gear", "model", "optics",
             "camera", "sample", "stage", "rotation", "motion", "render", "faults"}


def _int_in(lo, hi):
    def check(v):
        if not is_int(v) or not lo <= v <= hi:
            return None, f"must be an integer in [{lo}, {hi}]"
        return int(v), None
    return check


def _real_in(lo, hi, lo_open=False, hi_open=False):
    return lambda v: real_in(v, lo, hi, lo_open, hi_open)


def _one_of(*choices):
    def check(v):
        if v not in choices or not isinstance(v, str):
            return None, f"must be one of {', '.join(repr(c) for c in choices)}"
        return v, None
    return check


def _boolean(v):
    if not isinstance(v, bool):
        return None, "must be true or false"
    return v, None


def _off_or_int_in(lo, hi):
    def check(v):
        if not is_int(v) or not (v == 0 or lo <= v <= hi):
            return None, f"must be 0 (off) or an integer in [{lo}, {hi}]"
        return int(v), None
    return check


@dataclass(frozen=True)
class IntegratorOption:
    """One option of an integrator plugin: its check (value -> (normalised value, None)
    or (None, reason)) and the plugin's default. Calling it checks a value."""

    check: object
    default: object

    def __call__(self, value):
        return self.check(value)


#: Options of each integrator that ``[render.integrator_options]`` may set:
#: name -> IntegratorOption (check and default). The one table: the scenario
#: checks a file's options with it and simbench.integrator.BrightfieldIntegrator
#: reads its properties through it (see its docstring for their meaning);
#: ``path`` is Mitsuba's stock path tracer (its default documented here).
#: ``max_depth`` is ``render.max_depth``. This floor does not import Mitsuba;
#: tests/simbench/test_integrator_options.py checks that every option here
#: reaches the plugin.
_O = IntegratorOption
INTEGRATOR_OPTIONS = {
    "brightfield": {
        "reflection": _O(_one_of("toward", "all", "none"), "toward"),
        "split": _O(_int_in(0, 4), 1),
        "split_min_r": _O(_real_in(0.0, 1.0), 0.1),
        "condenser": _O(_one_of("cone", "disk"), "cone"),
        "pupil": _O(_one_of("strata", "sensor"), "strata"),
        "pupil_tile": _O(_int_in(1, 8), 1),
        "background_spp": _O(_off_or_int_in(2, 1 << 16), 0),
        "quiet_sd": _O(_real_in(0.0, 1.0, hi_open=True), 0.005),
        "quiet_margin": _O(_int_in(0, 1 << 16), 32),
        "pilot": _O(_boolean, True),
        "pilot_stride": _O(_int_in(1, 1024), 8),
        "pilot_samples": _O(_int_in(4, 4096), 128),
        "rings": _O(_int_in(1, 256), 64),
        "defensive": _O(_real_in(0.0, 1.0, lo_open=True), 0.05),
        "cone_fraction": _O(_real_in(0.0, 1.0, lo_open=True, hi_open=True), 0.25),
    },
    # Mitsuba's stock path tracer: Russian roulette from this path depth on.
    # (Its hide_emitters would blank the unobstructed background: the
    # condenser is the only light; not offered.)
    "path": {
        "rr_depth": _O(_int_in(1, 1 << 16), 5),
    },
}


def _check_integrator_options(integrator: str, options) -> dict:
    """Validated, normalised copy of ``render.integrator_options``."""
    field_name = "render.integrator_options"
    require(isinstance(options, dict), field_name, options, "must be a table")
    spec = INTEGRATOR_OPTIONS.get(integrator, {})
    out = {}
    for key, value in options.items():
        f = f"{field_name}.{key}"
        if key == "max_depth":
            raise ConfigError(f, value, "is set by render.max_depth, not here")
        if key not in spec:
            allowed = ", ".join(sorted(spec)) or "none"
            takers = [k for k, v in INTEGRATOR_OPTIONS.items() if key in v and k != integrator]
            hint = f" ({key} is an option of render.integrator = {takers[0]!r})" if takers else ""
            raise ConfigError(f, value, f"not an option of render.integrator = {integrator!r}; "
                                        f"allowed: {allowed}{hint}")
        norm, reason = spec[key](value)
        if reason is not None:
            raise ConfigError(f, value, reason)
        out[str(key)] = norm
    return out


@dataclass(frozen=True)
class RenderSettings:
    """Render quality.

    Attributes
    ----------
    spp : int
        Samples per pixel (pupil and pixel-area samples).
    max_depth : int
        Longest light path (interactions) followed.
    integrator : str
        Mitsuba integrator plugin: ``path`` (stock path tracer) or
        ``brightfield`` (the bench's own, see simbench.integrator).
    psf : bool
        Convolve with the diffraction PSF of the objective.
    camera_noise : bool
        Apply shot and read noise (else only gain and quantisation).
    keep_radiance : bool
        Also store the raw radiance (float32) per frame.
    workers : int
        Render processes (0 = one per core).
    integrator_options : dict
        Plugin options of the integrator (:data:`INTEGRATOR_OPTIONS`), empty
        for its defaults. Left out of :meth:`Scenario.to_dict` when empty, so
        that scenarios without it keep their dataset cache keys.
    engine : str
        ``"ray"`` (Mitsuba, then the Airy PSF: the default) or ``"wave"`` (the
        scalar multislice reference, simbench.wave: a rigid object that only
        the stage moves; ``spp``, ``integrator`` and ``psf`` do not apply).
        The same dataset format and ground truth either way.
    wave_directions : int
        The wave engine's condenser plane waves (1-65536). Both are left out of
        :meth:`Scenario.to_dict` at their defaults, as ``integrator_options``.
    """

    spp: int = 16
    max_depth: int = 12
    integrator: str = "path"
    psf: bool = True
    camera_noise: bool = True
    keep_radiance: bool = False
    workers: int = 0
    integrator_options: dict = field(default_factory=dict, hash=False)
    engine: str = "ray"
    wave_directions: int = 64

    def __post_init__(self):
        require(isinstance(self.spp, int) and 1 <= self.spp <= 1 << 16, "render.spp", self.spp,
                "must be an integer in [1, 65536]")
        require(isinstance(self.max_depth, int) and 2 <= self.max_depth <= 64, "render.max_depth",
                self.max_depth, "must be an integer in [2, 64]")
        require(self.integrator in ("path", "brightfield"), "render.integrator", self.integrator,
                "must be 'path' or 'brightfield'")
        require(isinstance(self.workers, int) and 0 <= self.workers <= 256, "render.workers",
                self.workers, "must be an integer in [0, 256]")
        require(self.engine in ("ray", "wave"), "render.engine", self.engine, "must be 'ray' or 'wave'")
        require(isinstance(self.wave_directions, int) and not isinstance(self.wave_directions, bool)
                and 1 <= self.wave_directions <= 1 << 16, "render.wave_directions", self.wave_directions,
                "must be an integer in [1, 65536]")
        object.__setattr__(self, "integrator_options",
                           _check_integrator_options(self.integrator, self.integrator_options))


@dataclass(frozen=True)
class SampleSettings:
    """How the object stands in the sample (see module docstring)."""

    substrate: bool = True
    position_um: tuple = (0.0, 0.0)
    orientation_deg: tuple = (0.0, 0.0, 0.0)
    focus_offset_um: float = 0.0
    stage_range_um: tuple = (-50.0, 50.0)

    def __post_init__(self):
        require(len(self.position_um) == 2, "sample.position_um", self.position_um, "must be [x, y]")
        require(len(self.orientation_deg) == 3, "sample.orientation_deg", self.orientation_deg,
                "must be [rz, ry, rx] in degrees")
        require(len(self.stage_range_um) == 2 and self.stage_range_um[0] < self.stage_range_um[1],
                "sample.stage_range_um", self.stage_range_um, "must be [low, high] with low < high")


@dataclass
class FramePoses:
    """Per-frame state of the sample (all arrays over frames)."""

    time_s: np.ndarray        # (n,)
    stage_z: np.ndarray       # (n,) um
    R: np.ndarray             # (n, 3, 3) model -> world
    t: np.ndarray             # (n, 3) um
    focal_z: np.ndarray       # (n,) world z of the focal plane in the medium
    interface_z: np.ndarray   # (n,) world z of the cover-glass interface
    stage_log_z: np.ndarray | None = None   # (n,) what the stage log records, where it
    #                                         differs from stage_z (stage faults on)


@dataclass
class Scenario:
    """A resolved, validated scenario.

    ``model`` is the object as it stands in the true world (the printed part,
    which the renderer draws and the ground truth describes); :attr:`cad` is
    the nominal one an estimator is given. They are one object unless
    ``[faults.part]`` is on.
    """

    name: str
    description: str
    seed: int
    frames: int
    fps: float
    model: ObjectModel
    microscope: Microscope
    sample: SampleSettings
    render: RenderSettings
    stage: dict
    rotation: dict | None
    motion: dict | None
    source: dict = field(default_factory=dict)
    base_dir: Path | None = None
    faults: Faults = field(default_factory=Faults)
    cad_model: ObjectModel | None = None

    def __post_init__(self):
        if self.faults.part.active and self.cad_model is None:
            # given the CAD: the part that was printed from it stands in the world
            self.cad_model = self.model
            self.model = self.faults.part.printed(self.model)

    @property
    def cad(self) -> ObjectModel:
        """The nominal model (the CAD) that a dataset gives its estimators."""
        return self.cad_model if self.cad_model is not None else self.model

    # ------------------------------------------------------------------ motion
    def poses(self) -> FramePoses:
        """Poses, stage z and focal plane for every frame."""
        n, fps = self.frames, self.fps
        t_s = np.arange(n) / fps
        z = traj.stage_z(self.stage, n, fps, "stage", self.base_dir)
        lo, hi = self.sample.stage_range_um
        bad = np.flatnonzero((z < lo - 1e-9) | (z > hi + 1e-9))
        if len(bad):
            i = int(bad[0])
            raise ConfigError("stage", self.stage.get("kind"),
                              f"frame {i} asks for stage z = {z[i]:.4g} um, outside "
                              f"sample.stage_range_um = [{lo}, {hi}]")
        sf, log = self.faults.stage, None
        if sf.active:
            # the commanded program above; the stage's true position from here on
            rng = np.random.default_rng([self.seed, STREAM_STAGE])
            z, log = sf.position(z, t_s, rng), z
            log = sf.logged(log, z)
        R0 = euler_zyx_to_matrix(*self.sample.orientation_deg)
        R = np.repeat(R0[None], n, axis=0)
        if self.rotation is not None:
            R = traj.rotation_matrices(self.rotation, n, fps, "rotation") @ R
        off = np.zeros((n, 3))
        if self.motion is not None:
            kind = self.motion.get("kind")
            require(kind == "random6dof", "motion.kind", kind, "must be 'random6dof'")
            prog = {k: v for k, v in self.motion.items() if k != "kind"}
            off, Rm = traj.random_6dof(prog, n, fps, self.seed, "motion")
            R = Rm @ R
        x0, y0 = self.sample.position_um
        t = np.stack([np.full(n, x0), np.full(n, y0), z], axis=1) + off
        base = self.model.base_z if self.model.base_z is not None else float(
            self.model.mesh.bounds[0, 2])
        R, t = self.faults.sample.tilt_poses(R, t, base)
        interface = z + base
        # nominal focus chosen so that at stage z = 0 the focal plane sits at
        # focus_offset_um above the object origin
        k = self.microscope.optics.axial_scale
        zf0, zi0 = self.sample.focus_offset_um, base
        nominal = (zf0 - zi0 * (1 - k)) / k
        focal = self.microscope.focal_plane_z(z, nominal_focus_z=nominal, interface_offset_z=base)
        focal = np.asarray(focal, float)
        if sf.focus_drift_um_per_s:
            focal = focal + sf.focus_drift(t_s)
        return FramePoses(t_s, z, R, t, focal, interface, log)

    def debris_centres(self, poses: FramePoses | None = None) -> np.ndarray:
        """(N, 3) centres of the debris (``[faults.sample] debris_count``): lab x, y (um)
        and height above the slide's top (the object's base plane), fixed to the chamber:
        in frame i a centre sits at z = ``poses.interface_z[i]`` + height. Drawn from the
        scenario's seed over the camera's field, clear of the box the object sweeps over
        the sequence. Empty without debris."""
        sf = self.faults.sample
        if not sf.debris_count:
            return np.zeros((0, 3))
        poses = poses or self.poses()
        # the corners of the model's box in every frame: a box that holds the object
        lo, hi = self.model.mesh.bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        X = (np.einsum("fij,cj->fci", poses.R, corners) + poses.t[:, None, :]).reshape(-1, 3) \
            - np.repeat(np.c_[np.zeros((len(poses.interface_z), 2)), poses.interface_z], 8, axis=0)
        rng = np.random.default_rng([self.seed, STREAM_DEBRIS])
        c = sf.debris_centres(rng, self.field_xy(), np.stack([X.min(0), X.max(0)]))
        if self.sample.substrate and len(c):
            # the slide rides the object's pose: where [motion] lifts or tilts it, every
            # sphere must stay clear of its top plane in every frame
            normal, top = self._slide_planes(poses)
            C = c[None, :, :] + np.stack([np.zeros_like(poses.interface_z)] * 2 + [poses.interface_z], 1)[:, None]
            dist = np.einsum("fnk,fk->fn", C - top[:, None, :], normal)
            f, k = np.unravel_index(int(np.argmin(dist)), dist.shape)
            need = sf.debris_radius_um + DEBRIS_GAP_UM
            if dist[f, k] < need - 1e-9:
                raise ConfigError("faults.sample.debris_min_height_um", sf.debris_min_height_um,
                                  f"too low: in frame {f} a sphere's centre is {dist[f, k]:.4g} um from the "
                                  f"slide's top (at least {need:.4g} needed), which rises and tilts with the "
                                  "object's [motion]")
        return c

    def visitor_path(self, poses: FramePoses | None = None) -> np.ndarray:
        """(N, 3) per frame the visitor's base centre (``[faults.sample] visitor_*``): lab x, y
        (um) and its base's height above ``interface_z[i]``; empty without one. The visitor
        is the printed part again, level, its base centre at the model's (0, 0, base_z).
        Over a slide (which turns with the object's pose) its lowest point floats
        ``visitor_lift_um`` above the highest point of the slide under it. Refuses a path
        on which, over any frame's step, it would come within DEBRIS_GAP_UM of the posed
        object in their common heights (its reach about its axis, its radius)."""
        sf = self.faults.sample
        if not sf.visitor_speed_um_per_s:
            return np.zeros((0, 3))
        if self.sample.substrate and self.motion:
            raise ConfigError("faults.sample.visitor_speed_um_per_s", sf.visitor_speed_um_per_s,
                              "a visitor over a slide that [motion] moves is not modelled")
        poses = poses or self.poses()
        V = np.asarray(self.model.mesh.vertices, float)
        radius = float(np.hypot(V[:, 0], V[:, 1]).max())
        height = float(V[:, 2].max()) - self._base_plane_z()
        xy = sf.visitor_path(poses.time_s, self.field_xy(), radius)
        lift = np.full(len(xy), sf.visitor_lift_um)
        if self.sample.substrate:
            n, top = self._slide_planes(poses)
            under = top[:, 2] - ((xy - top[:, :2]) * n[:, :2]).sum(1) / n[:, 2]
            lift = under - poses.interface_z + radius * np.hypot(n[:, 0], n[:, 1]) / n[:, 2] + sf.visitor_lift_um
        lo = poses.interface_z + lift
        last = len(xy) - 1
        for k in range(len(xy)):
            W = V @ poses.R[k].T + poses.t[k]                              # the object in frame k
            for i in sorted({max(k - 1, 0), k}):                           # the steps it ends and starts
                a, b = xy[i], xy[min(i + 1, last)]
                P = W[(W[:, 2] > lo[i]) & (W[:, 2] < lo[i] + height), :2]
                if not len(P):
                    continue
                ab = b - a
                u = np.clip(((P - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
                gap = float(np.hypot(*(P - (a + u[:, None] * ab)).T).min()) - radius
                if gap < DEBRIS_GAP_UM:
                    raise ConfigError("faults.sample.visitor_miss_um", sf.visitor_miss_um,
                                      f"brings the visitor within {gap:.3g} um of the object between "
                                      f"frames {i} and {i + 1} (at least {DEBRIS_GAP_UM:g} um): pass "
                                      "further off, or lift it above the object (visitor_lift_um)")
        return np.c_[xy, lift]

    def field_xy(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) lab x, y (um) of the camera's first and last pixel centres."""
        cam = self.microscope.camera
        (x0, y0), (x1, y1) = pixel_to_world_xy(np.array([[0.0, 0.0], [cam.width - 1.0, cam.height - 1.0]]),
                                               self.microscope)
        return float(x0), float(x1), float(y0), float(y1)

    def _base_plane_z(self) -> float:
        """Model z of the face the object stands on (its mesh's lowest without one)."""
        return float(self.model.base_z if self.model.base_z is not None else self.model.mesh.bounds[0, 2])

    def _slide_planes(self, poses: FramePoses) -> tuple[np.ndarray, np.ndarray]:
        """Per frame the slide's top plane, which turns with the object's pose: (F, 3) its
        normals and (F, 3) a point of it (the object's base centre)."""
        return poses.R[:, :, 2], poses.R @ np.array([0.0, 0.0, self._base_plane_z()]) + poses.t

    def check_in_view(self, poses: FramePoses | None = None) -> None:
        """Error if the object's projected bounds leave the image in a frame."""
        poses = poses or self.poses()
        verts = self.model.mesh.vertices
        W, H = self.microscope.camera.width, self.microscope.camera.height
        for i in range(0, self.frames, max(1, self.frames // 50)):
            uv = project(verts, poses.R[i], poses.t[i], self.microscope)
            if uv[:, 0].min() < 0 or uv[:, 1].min() < 0 or uv[:, 0].max() > W - 1 or uv[:, 1].max() > H - 1:
                raise ConfigError("sample.position_um", list(self.sample.position_um),
                                  f"the object leaves the {W}x{H} px image at frame {i}")

    def to_dict(self) -> dict:
        """The resolved scenario as plain data (recorded in dataset manifests)."""
        render = asdict(self.render)
        if not render["integrator_options"]:
            # absent, not {}: the dataset cache key (scenario_sha256 of this dict)
            # of every scenario without options stays what it was before the field
            del render["integrator_options"]
        for key, default in (("engine", "ray"), ("wave_directions", 64)):
            if render[key] == default:
                del render[key]         # likewise: the keys of ray scenarios stay what they were
        d = {"name": self.name, "description": self.description, "seed": self.seed,
             "frames": self.frames, "fps": self.fps,
             "model": {"info": self.model.info, "n_features": len(self.model.feature_names)},
             **self.microscope.to_dict(), "sample": asdict(self.sample),
             "render": render, "stage": self.stage, "rotation": self.rotation,
             "motion": self.motion}
        if "model" in self.source:
            d["model"]["source"] = self.source["model"]
        if self.faults.active:
            # only then: the cache key of every scenario without faults stays what it was
            d["faults"] = self.faults.to_dict()
        return _plain(d)

    def with_overrides(self, **kw) -> "Scenario":
        """A copy with frames, seed, resolution, spp, workers or the engine changed (CLI overrides)."""
        src = _deepcopy(self.source)
        for key, val in kw.items():
            if val is None:
                continue
            if key in ("frames", "seed", "fps"):
                src[key] = val
            elif key in ("spp", "workers", "max_depth", "keep_radiance", "engine", "wave_directions"):
                src.setdefault("render", {})[key] = val
            elif key == "resolution":
                w, h = val
                cam = src.setdefault("camera", {})
                cam["width"], cam["height"] = int(w), int(h)
            else:
                raise ConfigError("override", key, "unknown override")
        return scenario_from_dict(src, base_dir=self.base_dir)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def _deepcopy(d):
    import copy
    return copy.deepcopy(d)


_TYPE_WORDS = {"float": "a number", "int": "an integer", "bool": "true or false",
               "str": "a string", "tuple": "an array", "dict": "a table"}


def _type_problem(annotation: str, v) -> str | None:
    """Why ``v`` cannot be a value of a field annotated ``annotation`` (None: it can)."""
    base = annotation.replace(" | None", "").strip()
    if v is None and "None" in annotation:
        return None
    kind = base.split("[")[0]
    ok = {"float": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
          "int": is_int, "bool": lambda x: isinstance(x, bool), "str": lambda x: isinstance(x, str),
          "dict": lambda x: isinstance(x, dict),
          "tuple": lambda x: isinstance(x, (list, tuple))}.get(kind)
    if ok is None or ok(v):
        if kind == "tuple" and "float" in base and not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return "must be an array of numbers"
        return None
    return f"must be {_TYPE_WORDS[kind]} ({kind}), not {type(v).__name__}"


def _build(cls, table: dict | None, name: str):
    """``cls(**table)``, every bad key and value of the table reported at once.

    Unknown keys and values of the wrong type are found before the dataclass
    sees them; where its own checks refuse a field, the table is tried again
    without it, so that every field at fault is named, not only the first.
    """
    if table is not None and not isinstance(table, dict):
        raise ConfigError(name, table, "must be a table")
    table = dict(table or {})
    types = {f.name: str(f.type) for f in fields(cls)}
    errors: list[ConfigError] = []
    for k, v in list(table.items()):
        why = (f"unknown key; allowed: {', '.join(sorted(types))}" if k not in types
               else _type_problem(types[k], v))
        if why is not None:
            errors.append(ConfigError(f"{name}.{k}", table.pop(k), why))
        elif isinstance(v, list):
            table[k] = tuple(v)
    while True:
        try:
            obj = cls(**table)
            break
        except ConfigError as exc:
            errors.append(exc)
            at_fault = [k for k in table if exc.field == f"{name}.{k}"
                        or exc.field.startswith(f"{name}.{k}.")]
            if not at_fault:
                break
            table.pop(at_fault[0])          # and try again: the next field at fault
        except TypeError as exc:
            raise ConfigError(name, table, str(exc)) from exc
    raise_all(errors)
    return obj


def _check_top(d: dict, errors: list) -> tuple:
    """name, seed, frames, fps of a scenario dict (errors appended, defaults kept)."""
    for k in d:
        if k not in _TOP_KEYS:
            errors.append(ConfigError(k, d[k], f"unknown key; allowed: {', '.join(sorted(_TOP_KEYS))}"))
    name = d.get("name")
    collect(errors, require, isinstance(name, str) and name.strip() != "", "name", name,
            "must be a non-empty string")
    seed = d.get("seed", 0)
    collect(errors, require, is_int(seed) and 0 <= seed < 2 ** 32, "seed", seed,
            "must be an integer in [0, 2**32)")
    frames = d.get("frames", 1)
    collect(errors, require, is_int(frames) and 1 <= frames <= 1_000_000, "frames", frames,
            "must be an integer in [1, 1e6]")
    fps = d.get("fps", 10.0)
    collect(errors, require, is_real(fps) and fps > 0, "fps", fps, "must be a number > 0")
    for key in ("gear", "model", "optics", "camera", "sample", "render", "stage", "rotation",
                "motion", "faults"):
        if key in d and not isinstance(d[key], dict):
            errors.append(ConfigError(key, d[key], "must be a table"))
    return name, seed, frames, fps


def _model(d: dict, base_dir: Path | None) -> ObjectModel:
    if "gear" in d and "model" in d:
        raise ConfigError("model", d["model"], "give either [gear] or [model], not both")
    if "model" not in d:
        return build_gear(_build(GearSpec, d.get("gear"), "gear"))
    m = d["model"]
    require("mesh" in m, "model.mesh", m, "is required for [model]")
    extra = set(m) - {"mesh", "features"}
    if extra:
        k = sorted(extra)[0]
        raise ConfigError(f"model.{k}", m[k], "unknown key; allowed: features, mesh")
    mesh = Path(m["mesh"])
    if not mesh.is_absolute() and base_dir is not None:
        mesh = base_dir / mesh
    feats = m.get("features")
    if feats is not None and not Path(feats).is_absolute() and base_dir is not None:
        feats = base_dir / feats
    return load_model(mesh, feats)


def _faults(table: dict | None) -> Faults:
    """The ``[faults]`` table: one sub-table per group of scenes.faults.FAULT_GROUPS."""
    if table is None:
        return Faults()
    errors: list[ConfigError] = []
    groups = {}
    for g, sub in table.items():
        if g not in FAULT_GROUPS:
            errors.append(ConfigError(f"faults.{g}", sub, f"unknown group; allowed: {', '.join(FAULT_GROUPS)}"))
            continue
        groups[g] = collect(errors, _build, FAULT_GROUPS[g], sub, f"faults.{g}")
    raise_all(errors)
    return Faults(**groups)


def _check_fault_scene(faults: Faults, sample, render, microscope) -> None:
    """Refuse faults the scene cannot have: a slide's tilt without a slide; a field stop that
    leaves every pixel dark; a tilted slide, debris, a visitor or layer striations under the
    wave engine (its slices lie flat on the slide, it voxelises the object alone, its slices
    are as thick as the layers)."""
    lamp = faults.lamp
    require(not lamp.field_stop_radius_um or float(lamp.stop(microscope).max()) >= 0.5,
            "faults.lamp.field_stop_radius_um", lamp.field_stop_radius_um,
            f"with its centre at ({lamp.field_stop_x_um:g}, {lamp.field_stop_y_um:g}) um the stop leaves "
            "every pixel in the dark")
    sf = faults.sample
    require(not sf.slide_tilt_deg or sample.substrate, "faults.sample.slide_tilt_deg", sf.slide_tilt_deg,
            "tilts the slide, and this sample has none (sample.substrate = false): turn a trapped "
            "object with sample.orientation_deg")
    if render.engine == "wave":
        for knob in ("slide_tilt_deg", "debris_count", "visitor_speed_um_per_s"):
            require(not getattr(sf, knob), f"faults.sample.{knob}", getattr(sf, knob),
                    "the wave engine does not image a tilted slide, debris nor a visitor; render "
                    "with render.engine = 'ray'")
        # its slices (simbench.wave's WaveSettings.dz_um) would alias the layers: at equal
        # steps every slice centre falls on a layer's bulge
        require(not faults.part.striated, "faults.part.striation_step_um", faults.part.striation_step_um,
                "the wave engine's slices cannot resolve a print's layers; render with "
                "render.engine = 'ray'")


def scenario_from_dict(d: dict, base_dir: Path | None = None) -> Scenario:
    """Validate a scenario dict (as parsed from TOML) and resolve it.

    Every invalid key or value found is reported at once
    (:class:`scenes.errors.ConfigErrors`); the programs and the view are
    checked once the tables are valid.
    """
    require(isinstance(d, dict), "scenario", type(d).__name__, "must be a table")
    errors: list[ConfigError] = []
    name, seed, frames, fps = _check_top(d, errors)
    tables = lambda key: d.get(key) if isinstance(d.get(key), dict) else None
    model = collect(errors, _model, {k: v for k, v in d.items() if k in ("gear", "model")
                                     and isinstance(v, dict)}, base_dir)
    optics = collect(errors, _build, Optics, tables("optics"), "optics")
    camera = collect(errors, _build, Camera, tables("camera"), "camera")
    sample = collect(errors, _build, SampleSettings, tables("sample"), "sample")
    render = collect(errors, _build, RenderSettings, tables("render"), "render")
    faults = collect(errors, _faults, tables("faults"))
    stage = dict(tables("stage") or {"kind": "hold", "value": 0.0})
    collect(errors, require, "kind" in stage, "stage.kind", None, "is required")
    rotation, motion = tables("rotation"), tables("motion")
    for key, prog in (("rotation", rotation), ("motion", motion)):
        if prog is not None:
            collect(errors, require, "kind" in prog, f"{key}.kind", None, "is required")
    raise_all(errors)
    micro = Microscope(optics=optics, camera=camera)
    sc = Scenario(name=name, description=str(d.get("description", "")), seed=seed, frames=frames,
                  fps=float(fps), model=model, microscope=micro, sample=sample, render=render,
                  stage=stage, rotation=dict(rotation) if rotation else None,
                  motion=dict(motion) if motion else None, source=_deepcopy(d), base_dir=base_dir,
                  faults=faults)
    poses = sc.poses()        # validates the programs and the stage range
    faults.check_sequence(poses.time_s)
    faults.condenser.check_optics(optics)
    _check_fault_scene(faults, sample, render, sc.microscope)
    sc.check_in_view(poses)
    sc.debris_centres(poses)  # that they fit
    sc.visitor_path(poses)    # that it passes clear
    return sc


def preset_path(name: str) -> Path:
    """Path of a bundled preset by name (``global-triangle`` ...)."""
    p = PRESET_DIR / f"{name}.toml"
    if not p.is_file():
        raise ConfigError("scenario", name, f"no such preset; known: {', '.join(list_presets())}")
    return p


def list_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario TOML file, or a bundled preset by name."""
    p = Path(path_or_name)
    if not p.is_file():
        if p.suffix == "" and str(path_or_name) in list_presets():
            p = preset_path(str(path_or_name))
        else:
            raise ConfigError("scenario", str(path_or_name),
                              f"file not found (bundled presets: {', '.join(list_presets())})")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("scenario", str(p), f"invalid TOML: {exc}") from exc
    return scenario_from_dict(data, base_dir=p.parent.resolve())
