"""A scenario's frames from the wave model: one pose, many stage positions.

:func:`wave_frames` images a rigid object that only the stage moves (a
calibration scan, a focus series) as the ray renderer's dataset frames would
show it before the camera: the intensity relative to the unobstructed
background, on the camera's pixels. The object's world mesh at the first
frame's pose is sliced once; each frame's stage offset moves its focal plane
relative to the object instead, so that the whole scan costs one multislice
run per illumination direction. :func:`wave_camera_frames` passes them
through the ray renderer's camera model (:func:`simbench.imaging.camera_model`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from scenes.errors import ConfigError

from .condenser import condenser_carriers, tilted_carriers
from .multislice import coherent_images, exit_spectrum, pixel_integrate, screens
from .voxelise import Grid, coverage, slice_centres

__all__ = ["WaveSettings", "wave_frames", "wave_camera_frames", "object_grid"]


@dataclass(frozen=True)
class WaveSettings:
    """How finely the wave model samples (each checked where it enters).

    directions : condenser plane waves (:func:`condenser_carriers`)
    dz_um : slice thickness (the multislice's step)
    guard_um : periodic grid's margin beyond the camera's field on each side
    supersample : sub-samples per pixel side in the slices' area coverage
    top_margin_um : empty medium above the object before the first slice
    """

    directions: int = 64
    dz_um: float = 0.2
    guard_um: float = 8.0
    supersample: int = 8
    top_margin_um: float = 0.4

    def __post_init__(self):
        for name in ("dz_um", "guard_um", "top_margin_um"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0) or (name == "dz_um" and v <= 0):
                raise ConfigError(f"wave.{name}", v, "must be a finite number > 0" if name == "dz_um"
                                  else "must be a finite number >= 0")


def object_grid(microscope, guard_um: float) -> tuple[Grid, tuple]:
    """The periodic grid: the camera's pixels plus ``guard_um`` on every side, its size
    rounded up to a fast FFT length; and the (rows, cols) slices of the camera's field."""
    from scipy.fft import next_fast_len
    cam, s = microscope.camera, microscope.um_per_px
    pad = int(np.ceil(guard_um / s))
    nx, ny = next_fast_len(cam.width + 2 * pad), next_fast_len(cam.height + 2 * pad)
    px, py = (nx - cam.width) // 2, (ny - cam.height) // 2
    cu, cv = cam.center
    grid = Grid(nx=nx, ny=ny, dx=s, x0=(-px - cu) * s, y0=(-py - cv) * s)
    return grid, (slice(py, py + cam.height), slice(px, px + cam.width))


def _rigid(poses, frames) -> None:
    R, t = poses.R[frames], poses.t[frames]
    if not (np.allclose(R, R[0], atol=1e-12) and np.allclose(t[:, :2], t[0, :2], atol=1e-9)):
        raise ConfigError("frames", list(frames)[:5], "the wave model images frames of one pose that "
                          "only the stage moves (a scan or focus series); these frames rotate or "
                          "move the object sideways")


def wave_frames(scenario, frames=None, settings: WaveSettings | None = None, progress: bool = False):
    """Images (F, H, W) relative to the unobstructed background, and what made them.

    Parameters
    ----------
    scenario : scenes.scenario.Scenario
        Its model, microscope, sample (slide or not) and stage program.
    frames : sequence of int, optional
        Frame indices (default all); they must share one pose but for the stage z.
    settings : WaveSettings, optional

    Returns
    -------
    images : (F, H, W) float64
    info : dict
        The grid, the slices, the directions and the seconds each stage took.
    """
    settings = settings or WaveSettings()
    f = scenario.faults
    # the model's slices are normal to the optical axis with the slide's top as the exit plane,
    # and it voxelises the object alone: a tilted slide or debris it cannot image (the scenario
    # refuses them under render.engine = "wave"; a ray scenario handed here directly is refused)
    for field, value in (("faults.sample.slide_tilt_deg", f.sample.slide_tilt_deg),
                         ("faults.sample.debris_count", f.sample.debris_count)):
        if value:
            raise ConfigError(field, value, "the wave model does not image a tilted slide nor "
                              "debris; render it with render.engine = 'ray'")
    poses = scenario.poses()
    frames = np.arange(len(poses.stage_z)) if frames is None else np.asarray(frames, int)
    _rigid(poses, frames)
    mic, opt = scenario.microscope, scenario.microscope.optics
    grid, crop = object_grid(mic, settings.guard_um)
    f0 = int(frames[0])
    mesh = scenario.model.mesh.copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = poses.R[f0], poses.t[f0]
    mesh.apply_transform(T)
    z_top = float(mesh.bounds[1, 2]) + settings.top_margin_um
    substrate = bool(scenario.sample.substrate)
    z_exit = float(poses.interface_z[f0]) if substrate else float(mesh.bounds[0, 2]) - settings.top_margin_um
    t0 = time.perf_counter()
    zc, dz = slice_centres(z_exit, z_top, settings.dz_um)
    cov = coverage(mesh, zc, grid, settings.supersample)
    trans = screens(cov * (opt.n_object - opt.n_medium), dz, opt.wavelength_um)
    t_vox = time.perf_counter() - t0
    # frame i: the object moved by its t_z change; equivalently the focal plane moved the other way
    shift = poses.t[frames, 2] - poses.t[f0, 2]
    deltas = z_exit - (poses.focal_z[frames] - shift)
    n_after = opt.n_substrate if substrate else opt.n_medium
    # the true condenser's NA and tilt (faults.condenser; the exposure is set on the true
    # background, 1 here)
    carriers, weights = condenser_carriers(f.condenser.na(opt.na_condenser), opt.wavelength_um,
                                           settings.directions)
    if f.condenser.tilt_deg:
        carriers, weights = tilted_carriers(carriers, weights, f.condenser.axis(), opt.n_medium,
                                            opt.wavelength_um)
    acc = np.zeros((len(frames),) + grid.shape, np.float64)
    from tqdm import tqdm
    t_ms = t_img = 0.0
    for c, w in tqdm(list(zip(carriers, weights)), desc="wave", unit="direction", disable=not progress):
        ta = time.perf_counter()
        spec = exit_spectrum(trans, grid.dx, dz, opt.n_medium, opt.wavelength_um, tuple(c))
        tb = time.perf_counter()
        coherent_images(spec, grid.dx, deltas, n_after, opt.n_medium, opt.na_objective,
                        opt.wavelength_um, tuple(c), out=acc, weight=float(w))
        t_ms += tb - ta
        t_img += time.perf_counter() - tb
    images = pixel_integrate(acc, grid.dx)[(slice(None),) + crop]
    info = {"grid": [grid.ny, grid.nx], "dx_um": grid.dx, "slices": len(zc), "dz_um": dz,
            "z_exit": z_exit, "z_top": z_top, "directions": settings.directions,
            "deltas_um": deltas.tolist(), "frames": frames.tolist(),
            "seconds": {"voxelise": t_vox, "multislice": t_ms, "images": t_img,
                        "total": time.perf_counter() - t0}}
    return images, info


def wave_camera_frames(scenario, images: np.ndarray, frames=None) -> np.ndarray:
    """The camera's digital frames (uint16) of relative images, with the scenario's camera
    noise setting and a stream seeded like the ray renderer's (seed, frame)."""
    from simbench.exposure import Exposure
    frames = np.arange(len(images)) if frames is None else np.asarray(frames, int)
    noise = bool(scenario.render.camera_noise)
    expose = Exposure(scenario)
    out = []
    for img, i in zip(images, frames):
        rng = np.random.default_rng([int(scenario.seed), int(i), 1288])
        out.append(expose.digitise(int(i), img, 1.0, rng, noise=noise))
    return np.stack(out)
