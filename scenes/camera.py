"""The microscope and the camera as data, and the parallel projection model.

Paper eq. (1)-(2): a model point P_M seen by the object-space telecentric
microscope projects to

    P_c = K P (R P_M + t),   K = diag(p_x, p_y),   P = [[1,0,0],[0,1,0]]

plus a principal point (c_u, c_v), in pixels (u = column, v = row). World z is
the optical axis, pointing from the objective into the sample; world x maps to
+u and world y to +v, so the world frame is right handed. z is unobservable by
the projection: depth comes from focus.

This module holds that model once; the renderer's ground truth and the
estimators both call :func:`project`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict

import numpy as np

from .errors import require

__all__ = ["Optics", "Camera", "Microscope", "project", "project_points",
           "pixel_to_world_xy"]


@dataclass(frozen=True)
class Optics:
    """Objective, condenser and media.

    Attributes
    ----------
    magnification : float
        Lateral magnification from object to camera.
    na_objective : float
        Objective numerical aperture (n sin theta, invariant across planar
        interfaces).
    na_condenser : float
        Condenser numerical aperture: the half-angle of the illumination cone.
        Sets the blur of the unrefracted background.
    n_immersion : float
        Index of the immersion medium the objective is designed for (oil).
    n_medium : float
        Index of the sample medium (water).
    n_object : float
        Index of the micro-object (IP-L photoresist, about 1.52).
    n_substrate : float
        Index of the glass substrate.
    wavelength_um : float
        Illumination wavelength for the diffraction PSF.
    focal_shift_factor : float or None
        How far the focal plane inside the medium moves per micrometre of
        stage travel. With an oil objective focusing into water the paraxial
        value is n_medium / n_immersion (about 0.88): ``None`` means that.
        Set 1.0 for an index-matched (water-immersion) objective.
    """

    magnification: float = 100.0
    na_objective: float = 1.25
    na_condenser: float = 0.35
    n_immersion: float = 1.515
    n_medium: float = 1.33
    n_object: float = 1.52
    n_substrate: float = 1.52
    wavelength_um: float = 0.55
    focal_shift_factor: float | None = None

    def __post_init__(self):
        f = "optics"
        require(self.magnification > 0, f"{f}.magnification", self.magnification, "must be > 0")
        for name in ("n_immersion", "n_medium", "n_object", "n_substrate"):
            v = getattr(self, name)
            require(np.isfinite(v) and v >= 1.0, f"{f}.{name}", v, "a refractive index must be >= 1")
        require(0 < self.na_objective <= self.n_immersion, f"{f}.na_objective", self.na_objective,
                f"must be in (0, n_immersion = {self.n_immersion}]")
        require(self.na_objective < self.n_medium, f"{f}.na_objective", self.na_objective,
                f"must be below the medium index n_medium = {self.n_medium}: rays beyond it are "
                "totally reflected at the cover glass and never reach the sample")
        require(0 < self.na_condenser < self.n_medium, f"{f}.na_condenser", self.na_condenser,
                f"must be in (0, n_medium = {self.n_medium})")
        require(0.2 <= self.wavelength_um <= 2.0, f"{f}.wavelength_um", self.wavelength_um,
                "must be a visible/NIR wavelength in um (0.2 .. 2.0)")
        if self.focal_shift_factor is not None:
            require(0 < self.focal_shift_factor <= 2, f"{f}.focal_shift_factor",
                    self.focal_shift_factor, "must be in (0, 2]")

    @property
    def axial_scale(self) -> float:
        """Focal-plane shift in the medium per um of stage travel."""
        if self.focal_shift_factor is not None:
            return float(self.focal_shift_factor)
        return self.n_medium / self.n_immersion

    @property
    def objective_half_angle(self) -> float:
        """Half-angle (rad) of the objective's cone inside the medium."""
        return float(np.arcsin(self.na_objective / self.n_medium))

    @property
    def condenser_half_angle(self) -> float:
        """Half-angle (rad) of the illumination cone inside the medium."""
        return float(np.arcsin(self.na_condenser / self.n_medium))


@dataclass(frozen=True)
class Camera:
    """The camera behind the microscope.

    Attributes
    ----------
    width, height : int
        Resolution in pixels (columns, rows).
    pixel_pitch_um : float
        Physical pixel size on the sensor (um).
    principal_point : (float, float) or None
        (c_u, c_v) in pixels; ``None`` puts the optical axis at the image
        centre ((W-1)/2, (H-1)/2), pixel centres at integer coordinates.
    gain_e_per_adu : float
        Electrons per digital number.
    full_well_e : float
        Saturation charge (e-).
    read_noise_e : float
        Read noise, rms electrons.
    bit_depth : int
        8, 10, 12, 14 or 16.
    exposure_ms : float
        Exposure time.
    background_e_per_ms : float
        Photo-electrons per ms per pixel of the unobstructed background
        (the lamp setting); with the exposure it sets the grey level.
    """

    width: int = 640
    height: int = 480
    pixel_pitch_um: float = 7.4
    principal_point: tuple[float, float] | None = None
    gain_e_per_adu: float = 2.5
    full_well_e: float = 10000.0
    read_noise_e: float = 6.0
    bit_depth: int = 12
    exposure_ms: float = 10.0
    background_e_per_ms: float = 450.0

    def __post_init__(self):
        f = "camera"
        for name in ("width", "height"):
            v = getattr(self, name)
            require(isinstance(v, (int, np.integer)) and 1 <= v <= 8192, f"{f}.{name}", v,
                    "must be an integer number of pixels in [1, 8192]")
        require(self.pixel_pitch_um > 0, f"{f}.pixel_pitch_um", self.pixel_pitch_um, "must be > 0")
        require(self.gain_e_per_adu > 0, f"{f}.gain_e_per_adu", self.gain_e_per_adu, "must be > 0")
        require(self.full_well_e > 0, f"{f}.full_well_e", self.full_well_e, "must be > 0")
        require(self.read_noise_e >= 0, f"{f}.read_noise_e", self.read_noise_e, "must be >= 0")
        require(self.bit_depth in (8, 10, 12, 14, 16), f"{f}.bit_depth", self.bit_depth,
                "must be one of 8, 10, 12, 14, 16")
        require(self.exposure_ms > 0, f"{f}.exposure_ms", self.exposure_ms, "must be > 0")
        require(self.background_e_per_ms >= 0, f"{f}.background_e_per_ms",
                self.background_e_per_ms, "must be >= 0")
        if self.principal_point is not None:
            require(len(self.principal_point) == 2, f"{f}.principal_point",
                    self.principal_point, "must be (c_u, c_v)")

    @property
    def shape(self) -> tuple[int, int]:
        """Image array shape (rows, cols)."""
        return (self.height, self.width)

    @property
    def center(self) -> tuple[float, float]:
        """Principal point (c_u, c_v) in pixels."""
        if self.principal_point is not None:
            return (float(self.principal_point[0]), float(self.principal_point[1]))
        return ((self.width - 1) / 2.0, (self.height - 1) / 2.0)

    @property
    def max_adu(self) -> int:
        return 2 ** self.bit_depth - 1

    @property
    def background_electrons(self) -> float:
        """Mean photo-electrons of the unobstructed background per frame."""
        return self.background_e_per_ms * self.exposure_ms


@dataclass(frozen=True)
class Microscope:
    """Optics plus camera: everything needed to map um to pixels and back."""

    optics: Optics = field(default_factory=Optics)
    camera: Camera = field(default_factory=Camera)

    @property
    def um_per_px(self) -> float:
        """Object-space pixel size (um per pixel)."""
        return self.camera.pixel_pitch_um / self.optics.magnification

    @property
    def K(self) -> np.ndarray:
        """K = diag(p_x, p_y) in px/um (paper eq. 2)."""
        p = 1.0 / self.um_per_px
        return np.diag([p, p])

    @property
    def field_of_view_um(self) -> tuple[float, float]:
        """(width, height) of the imaged field in um."""
        return (self.camera.width * self.um_per_px, self.camera.height * self.um_per_px)

    def focal_plane_z(self, stage_z, nominal_focus_z: float = 0.0, interface_offset_z: float = 0.0):
        """World z of the focal plane inside the medium for a stage position.

        The objective is fixed; its nominal focus (in immersion-matched glass)
        sits at world ``nominal_focus_z``. The stage carries the sample: the
        cover-glass/medium interface is at ``stage_z + interface_offset_z``.
        Beyond the interface the focus lies a factor ``optics.axial_scale``
        closer (paraxial focal shift, n_medium / n_immersion by default), so

            z_f = z_int + k (nominal_focus_z - z_int).

        A feature rigidly moving with the stage then changes its depth
        relative to the focal plane by k per um of stage travel.
        """
        k = self.optics.axial_scale
        z_int = np.asarray(stage_z, dtype=float) + interface_offset_z
        return z_int + k * (nominal_focus_z - z_int)

    def to_dict(self) -> dict:
        return {"optics": asdict(self.optics), "camera": asdict(self.camera)}

    @classmethod
    def from_dict(cls, d: dict) -> "Microscope":
        cam = dict(d.get("camera", {}))
        if cam.get("principal_point") is not None:
            cam["principal_point"] = tuple(cam["principal_point"])
        return cls(optics=Optics(**d.get("optics", {})), camera=Camera(**cam))


def project_points(points_world: np.ndarray, microscope: Microscope) -> np.ndarray:
    """Pixel coordinates (u, v) of world points (N, 3): K P X + c."""
    X = np.asarray(points_world, dtype=float)
    s = 1.0 / microscope.um_per_px
    cu, cv = microscope.camera.center
    return np.stack([X[..., 0] * s + cu, X[..., 1] * s + cv], axis=-1)


def project(points_model: np.ndarray, R: np.ndarray, t: np.ndarray,
            microscope: Microscope) -> np.ndarray:
    """Paper eq. (1): pixel coordinates (N, 2) of model points under pose (R, t).

    Parameters
    ----------
    points_model : (N, 3) ndarray
        Points in the model frame, um.
    R : (3, 3) ndarray
        Model-to-world rotation.
    t : (3,) ndarray
        Translation, um.
    microscope : Microscope
    """
    X = np.asarray(points_model, dtype=float) @ np.asarray(R, dtype=float).T + np.asarray(t, float)
    return project_points(X, microscope)


def pixel_to_world_xy(uv: np.ndarray, microscope: Microscope) -> np.ndarray:
    """World (x, y) in um of pixel coordinates (u, v) (inverse of K P)."""
    uv = np.asarray(uv, dtype=float)
    cu, cv = microscope.camera.center
    s = microscope.um_per_px
    return np.stack([(uv[..., 0] - cu) * s, (uv[..., 1] - cv) * s], axis=-1)
