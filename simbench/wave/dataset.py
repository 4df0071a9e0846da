"""A scenario's dataset from the wave model: the ray renderer's format and ground truth.

:func:`render_wave_dataset` writes frames that :class:`simbench.dataset.Dataset`
reads like any rendered dataset (the same manifest, stage log, ground truth
and camera), from :func:`simbench.wave.stack.wave_frames` through the ray
renderer's camera model. Its manifest's ``renderer`` names the wave engine,
its settings and the fingerprint of its code (the wave modules and the scene
modules that place the object), so that :func:`cached_wave_dataset` keys the
cache by it and never mixes its frames with a ray render of the same
scenario. Only a rigid object that the stage alone moves (a calibration
scan, a focus series, a pure stage trajectory) is supported.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..provenance import SCENE_CODE
from .stack import WaveSettings, wave_camera_frames, wave_frames

__all__ = ["WAVE_CODE", "wave_renderer", "render_wave_dataset", "cached_wave_dataset", "wave_dataset_name",
           "scenario_settings"]

#: the code that shapes a wave frame or its ground truth (as provenance.FRAME_CODE)
WAVE_CODE = {
    "simbench.wave.propagate": None, "simbench.wave.condenser": None, "simbench.wave.voxelise": None,
    "simbench.wave.multislice": None, "simbench.wave.stack": None, "simbench.imaging": ("camera_model",),
    "simbench.exposure": None, "simbench.render": ("frame_truth",), **SCENE_CODE,
}


def wave_renderer(settings: WaveSettings) -> dict:
    """The wave engine's fingerprint: its code, its settings, ``variant`` "wave"."""
    from ..provenance import renderer_fingerprint
    r = renderer_fingerprint(variant="wave", code=WAVE_CODE)
    r.update(engine="wave", settings=asdict(settings))
    return r


def render_wave_dataset(scenario, root, settings: WaveSettings | None = None, progress: bool = False):
    """Write ``scenario``'s frames from the wave model into dataset directory ``root``."""
    from ..dataset import DatasetWriter
    from ..render import frame_truth, software_versions
    settings = settings or WaveSettings()
    manifest = {"scenario": scenario.to_dict(), "seed": scenario.seed, "n_frames": scenario.frames,
                "renderer": wave_renderer(settings), "software": software_versions()}
    writer = DatasetWriter(Path(root), manifest, scenario.microscope, scenario.cad)
    images, info = wave_frames(scenario, None, settings, progress=progress)
    adu = wave_camera_frames(scenario, images)
    poses = scenario.poses()
    for i in range(scenario.frames):
        if i not in writer.valid_frames():
            writer.write_frame(frame_truth(scenario, poses, i), adu[i])
    cam = scenario.microscope.camera
    e = cam.background_electrons
    noise = {"engine": "wave", "mc_noise_object": 0.0, "mc_noise_background": 0.0,
             "camera_shot_noise_background": float(1.0 / np.sqrt(e)),
             "camera_read_noise": float(cam.read_noise_e / e), "noise_floor_set_by": "camera"}
    return writer.finalize(noise, extra={"wave": {k: v for k, v in info.items() if k != "deltas_um"}})


def scenario_settings(scenario) -> WaveSettings:
    """The wave settings a scenario asks for (``render.wave_directions``)."""
    return WaveSettings(directions=scenario.render.wave_directions)


def wave_dataset_name(scenario, settings: WaveSettings | None = None) -> str:
    """The cache folder name of ``scenario``'s wave dataset: its name, ``wave`` and its key."""
    from ..provenance import dataset_key
    settings = settings or WaveSettings()
    return f"{scenario.name}-wave-{dataset_key(scenario.to_dict(), wave_renderer(settings))}"


def cached_wave_dataset(scenario, cache, settings: WaveSettings | None = None, progress: bool = False):
    """The wave dataset of ``scenario`` from ``cache``, rendered if absent; an incomplete or
    damaged one is resumed (its good frames kept, the rest written anew)."""
    from ..dataset import Dataset
    settings = settings or WaveSettings()
    root = Path(cache) / "datasets" / wave_dataset_name(scenario, settings)
    if (root / "manifest.json").is_file():
        try:
            ds = Dataset(root)
        except Exception:
            ds = None          # unreadable: the writer resumes it (or refuses another dataset)
        if ds is not None and ds.is_complete and not ds.verify():
            return ds
    return render_wave_dataset(scenario, root, settings, progress)
