"""The lamp and the camera of a scenario, frame by frame: an optical image to digital numbers.

Both engines (the ray renderer and simbench.wave) expose their images here,
so the lamp's flicker, drift, uneven field and field stop and the camera's hot pixels,
row noise and gain drift (scenes.faults) act alike on either's frames. With
every fault off this is :func:`simbench.imaging.camera_model` alone.
"""
from __future__ import annotations

import numpy as np

from scenes.faults import STREAM_HOT_PIXELS, STREAM_LAMP

from .imaging import camera_model

__all__ = ["Exposure"]


class Exposure:
    """A scenario's lamp and camera (the fixed parts, a hot-pixel map and the field
    profile, made once).

    Parameters
    ----------
    scenario : scenes.scenario.Scenario
    time_s : (N,) ndarray, optional
        Its frames' times (``scenario.poses().time_s``, which a renderer has
        already made; computed here where not given).
    """

    def __init__(self, scenario, time_s=None):
        self.scenario = scenario
        self.time_s = np.asarray(scenario.poses().time_s if time_s is None else time_s, dtype=float)
        cam, f = scenario.microscope.camera, scenario.faults
        self.field = f.lamp.field(scenario.microscope)
        self.dark = f.camera.dark_electrons(
            cam.width, cam.height, np.random.default_rng([scenario.seed, STREAM_HOT_PIXELS])) \
            if f.camera.hot_pixel_fraction else None

    def lamp(self, i: int) -> float:
        """The lamp's intensity factor in frame ``i`` (its own stream per frame)."""
        lamp = self.scenario.faults.lamp
        rng = np.random.default_rng([self.scenario.seed, int(i), STREAM_LAMP]) if lamp.flicker_pct else None
        return lamp.intensity(self.time_s[i], rng)

    def digitise(self, i: int, image: np.ndarray, background: float, rng: np.random.Generator,
                 noise: bool = True) -> np.ndarray:
        """Digital numbers (uint16) of frame ``i`` from its optical ``image`` (after the
        PSF; ``background`` is the unobstructed background's value under a steady, even
        lamp). ``rng`` is the frame's camera stream."""
        f = self.scenario.faults
        if f.lamp.active:
            image = np.asarray(image, dtype=np.float64) * self.lamp(i)
            if self.field is not None:
                image = image * self.field
        return camera_model(image, background, self.scenario.microscope.camera, rng, noise=noise,
                            dark_e=self.dark, row_noise_e=f.camera.row_noise_e,
                            gain_factor=f.camera.gain_factor(self.time_s[i]))
