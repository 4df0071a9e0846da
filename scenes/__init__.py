"""What stands in front of the microscope, as data (no Mitsuba here).

- :mod:`scenes.gear`: parametric micro-gear CAD with named feature points.
- :mod:`scenes.model`: any closed mesh with feature points and symmetries.
- :mod:`scenes.camera`: optics, camera, and the parallel projection (eq. 1-2).
- :mod:`scenes.geometry`: rotations (R = Rz Ry Rx at the edges).
- :mod:`scenes.scenario`: scenario presets in TOML, validated.
"""
from .errors import ConfigError
from .geometry import euler_zyx_to_matrix, matrix_to_euler_zyx
from .camera import Optics, Camera, Microscope, project, project_points, pixel_to_world_xy
from .model import ObjectModel, load_model
from .gear import GearSpec, build_gear

__all__ = ["ConfigError", "euler_zyx_to_matrix", "matrix_to_euler_zyx", "Optics", "Camera",
           "Microscope", "project", "project_points", "pixel_to_world_xy", "ObjectModel",
           "load_model", "GearSpec", "build_gear"]
