"""An object-space telecentric sensor with defocus, written for Mitsuba 3.

Each film sample maps to a point F on the focal plane (no perspective: x, y
come from the pixel position through the object-space pixel size). Its ray
direction is drawn from the objective's pupil; the estimator is the mean over
the NA disk (rho = n sin(theta) <= NA) with uniform weight, the
projected-solid-angle measure of a radiometric camera (the aplanatic
apodisation is not modelled). Samples are drawn from a mixture: a fraction
``condenser_fraction`` inside the condenser's NA disk (where unrefracted rays
are lit) and the rest over the whole pupil, weighted by p_uniform / p_mixture
(unbiased, the balance heuristic of the two strategies). The same
pupil coordinate gives the direction in the medium (sin = rho / n_medium) and
in the glass (sin = rho / n_glass): NA is invariant across planar interfaces.

Two ray starts:

- ``substrate``: the object stands on a glass slide (index-matched to it and
  fused with it into one body by the scene). The ray is built backwards: the
  medium-side ray through F meets the slide's top plane at X; the ray starts
  just inside the glass at X with the glass-side direction that refracts
  into the medium-side one (Snell at the slide's plane, whatever its tilt).
  The objective is thus ideal for the focus in the medium (no spherical
  aberration; the focal shift lives in the stage-to-focus factor of
  :class:`scenes.camera.Optics`). Where F lies inside the glass, the ray
  starts at F in the glass.
- no substrate: the ray starts in the medium on the plane ``start_z`` below
  the object, aimed through F.

Per-frame values (focal plane, slide plane, start plane) are opaque Dr.Jit
scalars set by :meth:`TelecentricSensor.set_frame`, so a new frame never
recompiles the kernels.
"""
from __future__ import annotations

from .backend import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402  (after the backend chose the libLLVM)

__all__ = ["TelecentricSensor", "sensor_dict"]


class TelecentricSensor(mi.Sensor):
    """Telecentric defocus sensor (see module docstring).

    Properties (from the plugin dict): ``um_per_px``, ``cu``, ``cv``
    (principal point, px), ``na``, ``n_medium``, ``n_glass``,
    ``substrate`` (bool), ``na_condenser``, ``condenser_fraction`` (0 for
    plain uniform pupil sampling), and a ``film`` child (use a box filter).
    """

    def __init__(self, props):
        mi.Sensor.__init__(self, props)
        self.m_needs_sample_3 = True
        self.um_per_px = float(props.get("um_per_px", 0.074))
        self.cu = float(props.get("cu", 0.0))
        self.cv = float(props.get("cv", 0.0))
        self.na = float(props.get("na", 1.0))
        self.n_medium = float(props.get("n_medium", 1.33))
        self.n_glass = float(props.get("n_glass", 1.52))
        self.substrate = bool(props.get("substrate", True))
        self.na_c = float(props.get("na_condenser", 0.0))
        self.alpha = float(props.get("condenser_fraction", 0.0)) if self.na_c > 0 else 0.0
        size = self.film().size()
        self.width, self.height = int(size[0]), int(size[1])
        self.set_frame(0.0, (0.0, 0.0, -10.0), (0.0, 0.0, 1.0), -20.0)

    def set_frame(self, focal_z: float, plane_point, plane_normal, start_z: float) -> None:
        """Per-frame geometry: focal plane z, slide top plane, start plane z (um)."""
        self.focal_z = dr.opaque(mi.Float, float(focal_z))
        self.plane_p = dr.opaque(mi.Vector3f, [float(v) for v in plane_point])
        self.plane_n = dr.opaque(mi.Vector3f, [float(v) for v in plane_normal])
        self.start_z = dr.opaque(mi.Float, float(start_z))

    # -------------------------------------------------------------- sampling
    def _pupil(self, sample3):
        """Pupil coordinate rho (NA units) and its weight p_uniform / p_mixture.

        The strategy is picked by the first coordinate of the aperture sample,
        which is then stretched back to [0, 1) (Mitsuba passes no usable 1-D
        sample to a sensor in mono variants).
        """
        if self.alpha <= 0.0:
            return mi.warp.square_to_uniform_disk_concentric(sample3) * self.na, mi.Float(1.0)
        in_cond = sample3.x < self.alpha
        x = dr.select(in_cond, sample3.x / self.alpha, (sample3.x - self.alpha) / (1.0 - self.alpha))
        disk = mi.warp.square_to_uniform_disk_concentric(mi.Point2f(dr.minimum(x, 0.99999994), sample3.y))
        rho = disk * dr.select(in_cond, self.na_c, self.na)
        inside = dr.squared_norm(rho) < self.na_c * self.na_c
        ratio = (self.na / self.na_c) ** 2          # p_cond / p_uniform inside the cone
        w = 1.0 / (1.0 - self.alpha + dr.select(inside, self.alpha * ratio, 0.0))
        return rho, w

    def pupil_ray(self, sample2, rho):
        """Ray of film sample ``sample2`` through pupil point ``rho`` (NA units).

        The interface :mod:`simbench.integrator` builds its own pupil samples
        on (it calls this with its stratified rho); keep its signature.
        """
        # film position (pixel centres at integer u, v) -> focal-plane point
        u = sample2.x * self.width - 0.5
        v = sample2.y * self.height - 0.5
        F = mi.Point3f((u - self.cu) * self.um_per_px, (v - self.cv) * self.um_per_px, self.focal_z)
        sw = rho / self.n_medium
        d_w = mi.Vector3f(sw.x, sw.y, dr.safe_sqrt(1.0 - dr.squared_norm(sw)))
        if not self.substrate:
            tau = (F.z - self.start_z) / d_w.z
            return mi.Ray3f(F - tau * d_w, d_w)
        n = self.plane_n
        cos_w = dr.dot(d_w, n)
        tau = dr.dot(F - self.plane_p, n) / cos_w
        above = tau > 0.0
        tau = dr.maximum(tau, 0.0)
        X = F - tau * d_w
        # glass-side direction refracting into d_w at the plane with normal n
        t_w = d_w - cos_w * n
        t_g = t_w * (self.n_medium / self.n_glass)
        d_g = dr.normalize(t_g + dr.sign(cos_w) * dr.safe_sqrt(1.0 - dr.squared_norm(t_g)) * n)
        # F inside the glass: the glass-side cone converges on F itself
        sg = rho / self.n_glass
        d_g_below = mi.Vector3f(sg.x, sg.y, dr.safe_sqrt(1.0 - dr.squared_norm(sg)))
        d = dr.select(above, d_g, d_g_below)
        eps = 2e-3
        return mi.Ray3f(X - eps * d, d)

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        rho, w = self._pupil(sample3)
        ray = self.pupil_ray(sample2, rho)
        ray.time = time
        return ray, mi.Spectrum(w)

    def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
        ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
        rd = mi.RayDifferential3f(ray)
        rd.has_differentials = False
        return rd, w

    def to_string(self):
        return (f"TelecentricSensor[{self.width}x{self.height}, {self.um_per_px:.4g} um/px, "
                f"NA {self.na}, substrate={self.substrate}]")


mi.register_sensor("telecentric", lambda props: TelecentricSensor(props))


def sensor_dict(microscope, substrate: bool, condenser_fraction: float = 0.5,
                rfilter: str = "box") -> dict:
    """Mitsuba plugin dict for the sensor of ``microscope`` (a scenes.Microscope)."""
    cam, opt = microscope.camera, microscope.optics
    cu, cv = cam.center
    return {
        "type": "telecentric",
        "um_per_px": microscope.um_per_px, "cu": cu, "cv": cv,
        "na": opt.na_objective, "n_medium": opt.n_medium, "n_glass": opt.n_substrate,
        "substrate": bool(substrate), "na_condenser": opt.na_condenser,
        "condenser_fraction": float(condenser_fraction),
        "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                 "pixel_format": "luminance", "component_format": "float32",
                 "rfilter": {"type": rfilter}, "sample_border": False},
        "sampler": {"type": "independent", "sample_count": 4},
    }
