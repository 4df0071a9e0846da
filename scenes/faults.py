"""The true world's departures from the nominal one: the printed part, the lamp, the stage, the camera.

A scenario's ``[faults]`` table holds one sub-table per group; every knob is
off by default, so a scenario without the table renders what it always did::

    [faults.part]    shrink_pct, axial_shrink_pct
    [faults.lamp]    flicker_pct, drift_pct_per_s, vignetting_pct
    [faults.stage]   gain_error_pct, hysteresis_um, creep_pct, creep_tau_s, jitter_um,
                     log = "commanded" | "sensed", focus_drift_um_per_s
    [faults.camera]  hot_pixel_fraction, hot_pixel_e, row_noise_e, gain_drift_pct_per_s
    [faults.condenser] tilt_deg, azimuth_deg, aperture_error_pct
    [faults.sample]  slide_tilt_deg, slide_azimuth_deg, debris_count, debris_radius_um,
                     debris_min_height_um, debris_max_height_um, debris_index

The bench renders the true world and writes its ground truth; an estimator
is given the nominal one, as a lab has: the CAD (not the printed part), the
stage log (the commanded positions unless ``log = "sensed"``), the camera's
data sheet. Each knob's law is a short method here, where the renderer and
the tests read it. The condenser's knobs change the Mitsuba scene (and the
wave model's plane waves), the slide's tilt the poses. The refractive indices of the resin and the medium are
``[optics] n_object`` and ``n_medium``: no estimator reads them, so setting
them is already a mismatch.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .camera import pixel_to_world_xy
from .errors import ConfigError, is_int, real_in, require
from .geometry import axis_angle_to_matrix

__all__ = ["PartFaults", "LampFaults", "StageFaults", "CameraFaults", "CondenserFaults", "SampleFaults",
           "Faults", "FAULT_GROUPS",
           "STREAM_STAGE", "STREAM_LAMP", "STREAM_HOT_PIXELS", "STREAM_DEBRIS", "DEBRIS_GAP_UM", "play_hysteresis", "first_order_lag"]

#: random streams of the faults (beside simbench.render's render and camera streams 0-2);
#: each is drawn only where its knob is on, so a scenario without faults draws nothing
STREAM_STAGE, STREAM_LAMP, STREAM_HOT_PIXELS, STREAM_DEBRIS = 101, 102, 103, 104

#: the least clearance (um) between a debris sphere and the slide, the object or another
DEBRIS_GAP_UM = 0.2


def _number(owner, name: str, lo: float, hi: float, lo_open=False, hi_open=False) -> None:
    v = getattr(owner, name)
    value, why = real_in(v, lo, hi, lo_open, hi_open)
    require(why is None, f"faults.{owner.GROUP}.{name}", v, why)
    object.__setattr__(owner, name, value)


class _Group:
    """What every group of knobs has: its name in ``[faults]`` and whether any knob is on."""

    GROUP = ""
    #: knob -> the knob whose being on gives it an effect (an azimuth without a tilt,
    #: a debris radius without debris change nothing)
    DEPENDS: dict = {}

    def knobs(self) -> dict:
        """The knobs that are on and act: set off their default, and where one depends
        on another (:attr:`DEPENDS`), that one on too. What a scenario records."""
        def on(name):
            f = next(f for f in fields(self) if f.name == name)
            return getattr(self, name) != f.default
        return {f.name: getattr(self, f.name) for f in fields(self)
                if on(f.name) and (f.name not in self.DEPENDS or on(self.DEPENDS[f.name]))}

    @property
    def active(self) -> bool:
        return bool(self.knobs())


@dataclass(frozen=True)
class PartFaults(_Group):
    """The printed part against its CAD.

    Attributes
    ----------
    shrink_pct : float
        Isotropic linear shrinkage of the part (%, 0-20): every length of
        the CAD times ``1 - shrink_pct / 100``.
    axial_shrink_pct : float
        Further shrinkage along the model's z, the print's stacking axis
        (%, 0-20), on top of the isotropic one.
    edge_radius_um : float
        Radius (um, 0-1) of the part's convex edges and corners: the print's
        voxel cannot make them sharp. The solid is opened by a ball of that
        radius (:meth:`scenes.model.ObjectModel.rounded`): edges become
        cylinders, corners spheres; faces, concave edges and the base plane
        stay. The part is rounded as printed, then shrinks.
    striation_step_um : float
        Layer thickness of the print's slicing (um, 0.05-1; 0 off), from the
        base up. With ``striation_depth_um`` the side walls are scalloped:
        each layer bulges at its middle and meets the next in a groove
        (:func:`scenes.striations.wall_offset`), the wall's mean position the
        CAD's. The parametric gear only, and not with ``edge_radius_um``.
    striation_depth_um : float
        Depth of the scallops (um, 0-0.3): the bulge's height over the
        groove.

    The part shrinks about its base's centre (model x = y = 0, z =
    ``base_z``), so it still stands on the slide.
    """

    GROUP = "part"
    DEPENDS = {"striation_step_um": "striation_depth_um", "striation_depth_um": "striation_step_um"}
    shrink_pct: float = 0.0
    axial_shrink_pct: float = 0.0
    edge_radius_um: float = 0.0
    striation_step_um: float = 0.0
    striation_depth_um: float = 0.0

    def __post_init__(self):
        _number(self, "shrink_pct", 0.0, 20.0, hi_open=True)
        _number(self, "axial_shrink_pct", 0.0, 20.0, hi_open=True)
        _number(self, "edge_radius_um", 0.0, 1.0)
        _number(self, "striation_step_um", 0.0, 1.0)
        _number(self, "striation_depth_um", 0.0, 0.3)
        require(self.striation_step_um == 0 or self.striation_step_um >= 0.05, "faults.part.striation_step_um",
                self.striation_step_um, "must be 0 (off) or at least 0.05 um")
        require(not (self.striated and self.edge_radius_um), "faults.part.striation_step_um",
                self.striation_step_um, "striations on rounded edges are not modelled: set edge_radius_um "
                "or the striations, not both")

    @property
    def striated(self) -> bool:
        return bool(self.striation_step_um and self.striation_depth_um)

    def printed(self, model):
        """The part printed from the CAD ``model``: rounded or striated, then shrunk."""
        if self.edge_radius_um:
            model = model.rounded(self.edge_radius_um, name="faults.part.edge_radius_um")
        if self.striated:
            from .striations import striated
            model = striated(model, self.striation_step_um, self.striation_depth_um)
        return model.scaled(self.scale())

    def scale(self) -> np.ndarray:
        """(sx, sy, sz): the factors the part's model-frame coordinates are multiplied by."""
        s = 1.0 - self.shrink_pct / 100.0
        return np.array([s, s, s * (1.0 - self.axial_shrink_pct / 100.0)])


@dataclass(frozen=True)
class LampFaults(_Group):
    """The lamp: flicker, slow drift, an uneven field.

    Attributes
    ----------
    flicker_pct : float
        Frame-to-frame relative fluctuation of the lamp's intensity, the
        standard deviation of a Gaussian factor (%, 0-50), independent per
        frame.
    drift_pct_per_s : float
        Linear drift of the intensity from the first frame (% per second).
        The lamp must stay lit: 1 + drift t > 0 over the sequence.
    vignetting_pct : float
        Fall-off of the illumination at the image corners relative to the
        centre (%, 0-90), quadratic in the distance from the centre.
    field_stop_radius_um : float
        Radius of the field diaphragm's image in the specimen plane (um; 0:
        open, beyond the field). Koehler illumination images the field stop
        there: inside it the specimen is lit, outside it is dark.
    field_stop_x_um, field_stop_y_um : float
        Its centre in the specimen plane, from the optical axis (um): a
        decentred diaphragm (or condenser) darkens one side of the field.
    field_stop_edge_um : float
        The 10-90 % width of its edge (um, 0.01-100; 1 by default): the
        condenser's blur of the stop's image, an erf profile.

    Brightfield imaging is linear in the illumination's intensity, so each
    scales the image (object and background alike) before the camera. For
    the field stop that is exact for light the object does not deflect; a
    ray the object bends crossed the stop's image elsewhere, by the
    deflection times the object's height, which matters only where the
    object lies within a few um of the stop's edge.
    """

    GROUP = "lamp"
    DEPENDS = {"field_stop_x_um": "field_stop_radius_um", "field_stop_y_um": "field_stop_radius_um",
               "field_stop_edge_um": "field_stop_radius_um"}
    flicker_pct: float = 0.0
    drift_pct_per_s: float = 0.0
    vignetting_pct: float = 0.0
    field_stop_radius_um: float = 0.0
    field_stop_x_um: float = 0.0
    field_stop_y_um: float = 0.0
    field_stop_edge_um: float = 1.0

    def __post_init__(self):
        _number(self, "flicker_pct", 0.0, 50.0)
        _number(self, "drift_pct_per_s", -100.0, 100.0)
        _number(self, "vignetting_pct", 0.0, 90.0, hi_open=True)
        _number(self, "field_stop_radius_um", 0.0, 1e4)
        _number(self, "field_stop_x_um", -1e4, 1e4)
        _number(self, "field_stop_y_um", -1e4, 1e4)
        _number(self, "field_stop_edge_um", 0.01, 100.0)

    def intensity(self, time_s: float, rng: np.random.Generator | None) -> float:
        """The lamp's intensity factor at ``time_s``: (1 + drift t)(1 + flicker N(0, 1)).

        ``rng`` (the frame's lamp stream) is drawn from only where flicker is on.
        """
        f = 1.0 + self.drift_pct_per_s / 100.0 * float(time_s)
        if self.flicker_pct:
            f *= max(0.0, 1.0 + self.flicker_pct / 100.0 * float(rng.standard_normal()))
        return f

    def field(self, microscope) -> np.ndarray | None:
        """(H, W) illumination profile over ``microscope``'s camera: vignetting's (1 at the
        image centre, ``1 - vignetting`` at the corners) times the field stop's; None where
        both are off."""
        cam = microscope.camera
        width, height = cam.width, cam.height
        out = None
        if self.vignetting_pct:
            u = np.arange(width) - (width - 1) / 2.0
            v = np.arange(height) - (height - 1) / 2.0
            r2 = (u[None, :] ** 2 + v[:, None] ** 2) / (((width - 1) / 2.0) ** 2 + ((height - 1) / 2.0) ** 2)
            out = 1.0 - self.vignetting_pct / 100.0 * r2
        if self.field_stop_radius_um:
            stop = self.stop(microscope)
            out = stop if out is None else out * stop
        return out

    def stop(self, microscope) -> np.ndarray:
        """(H, W) the field stop's image at each pixel's specimen point (x = (u - c_u) s,
        y = (v - c_v) s): ``erfc((rho - R) / (sqrt(2) sigma)) / 2``, rho the distance from
        its centre, sigma = edge / 2.5631 (an erf edge's 10-90 % width is 2.5631 sigma)."""
        from scipy.special import erfc

        cam = microscope.camera
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        xy = pixel_to_world_xy(np.stack([u, v], axis=-1), microscope)
        rho = np.hypot(xy[..., 0] - self.field_stop_x_um, xy[..., 1] - self.field_stop_y_um)
        sigma = self.field_stop_edge_um / 2.5631031310892007
        return 0.5 * erfc((rho - self.field_stop_radius_um) / (np.sqrt(2.0) * sigma))


@dataclass(frozen=True)
class StageFaults(_Group):
    """The piezo stage and the microscope's focus.

    Attributes
    ----------
    gain_error_pct : float
        The stage moves ``1 + gain_error_pct / 100`` times the commanded
        displacement from its zero (%, -20 to 20).
    hysteresis_um : float
        Width of the hysteresis loop (um, 0-10): a play (backlash)
        operator; after a reversal the stage stands still until the command
        has moved this far back.
    creep_pct : float
        Share of every move that arrives late (%, 0-20), approaching with
        time constant ``creep_tau_s``: after a step of d the stage is at
        d (1 - creep e^(-t / tau)).
    creep_tau_s : float
        The creep's time constant (s, > 0).
    jitter_um : float
        Standard deviation of an independent per-frame position error (um,
        0-5).
    log : str
        What the stage log records: ``"commanded"`` (an open-loop
        controller's set points, the default) or ``"sensed"`` (the true
        position, as a closed-loop sensor reads it).
    focus_drift_um_per_s : float
        The microscope's focal plane drifts along z at this rate from the
        first frame (um/s, -1 to 1), independent of the stage.
    """

    GROUP = "stage"
    DEPENDS = {"creep_tau_s": "creep_pct"}
    gain_error_pct: float = 0.0
    hysteresis_um: float = 0.0
    creep_pct: float = 0.0
    creep_tau_s: float = 1.0
    jitter_um: float = 0.0
    log: str = "commanded"
    focus_drift_um_per_s: float = 0.0

    def __post_init__(self):
        _number(self, "gain_error_pct", -20.0, 20.0)
        _number(self, "hysteresis_um", 0.0, 10.0)
        _number(self, "creep_pct", 0.0, 20.0)
        _number(self, "creep_tau_s", 0.0, 1e4, lo_open=True)
        _number(self, "jitter_um", 0.0, 5.0)
        _number(self, "focus_drift_um_per_s", -1.0, 1.0)
        require(self.log in ("commanded", "sensed"), "faults.stage.log", self.log,
                "must be 'commanded' or 'sensed'")

    def position(self, commanded: np.ndarray, time_s: np.ndarray,
                 rng: np.random.Generator | None) -> np.ndarray:
        """The stage's true z (um) at each frame for the ``commanded`` one.

        Gain, then hysteresis, then creep, then jitter; each where it is on
        (with every knob off this returns ``commanded`` itself). ``rng`` (the
        scenario's stage stream) is drawn from only for jitter.
        """
        z = np.asarray(commanded, dtype=float)
        if self.gain_error_pct:
            z = z * (1.0 + self.gain_error_pct / 100.0)
        if self.hysteresis_um:
            z = play_hysteresis(z, self.hysteresis_um)
        if self.creep_pct:
            z = z - self.creep_pct / 100.0 * (z - first_order_lag(z, time_s, self.creep_tau_s))
        if self.jitter_um:
            z = z + rng.normal(0.0, self.jitter_um, size=z.shape)
        return z

    def logged(self, commanded: np.ndarray, true_z: np.ndarray) -> np.ndarray:
        """What the stage log records: the commanded or the true position."""
        return np.asarray(true_z if self.log == "sensed" else commanded, dtype=float)

    def focus_drift(self, time_s: np.ndarray) -> np.ndarray:
        """The focal plane's drift (um) at each frame."""
        return self.focus_drift_um_per_s * np.asarray(time_s, dtype=float)


def play_hysteresis(x: np.ndarray, width: float) -> np.ndarray:
    """The play (backlash) operator of loop width ``width``, starting centred on ``x[0]``:
    y_k = clip(y_(k-1), x_k - width / 2, x_k + width / 2)."""
    h = 0.5 * float(width)
    y = np.empty(len(x))
    prev = float(x[0]) if len(x) else 0.0
    for k, xk in enumerate(np.asarray(x, dtype=float)):
        prev = min(max(prev, xk - h), xk + h)
        y[k] = prev
    return y


def first_order_lag(x: np.ndarray, time_s: np.ndarray, tau_s: float) -> np.ndarray:
    """``x`` through a first-order lag of time constant ``tau_s``, exact for an input that
    steps at the frames and holds between them; starts at ``x[0]``."""
    x = np.asarray(x, dtype=float)
    t = np.asarray(time_s, dtype=float)
    y = np.empty(len(x))
    prev = float(x[0]) if len(x) else 0.0
    for k in range(len(x)):
        if k:
            prev += (1.0 - np.exp(-(t[k] - t[k - 1]) / tau_s)) * (x[k - 1] - prev)
        # the lag has followed the previous command for one frame interval; the
        # new command starts now
        y[k] = prev
    return y


@dataclass(frozen=True)
class CameraFaults(_Group):
    """The camera against its data sheet.

    Attributes
    ----------
    hot_pixel_fraction : float
        Share of the pixels that are hot (0-0.01), at fixed places.
    hot_pixel_e : float
        A hot pixel's mean dark signal per frame (electrons, >= 0), with its
        shot noise.
    row_noise_e : float
        Standard deviation of an offset common to each row, new every frame
        (electrons, 0-1000).
    gain_drift_pct_per_s : float
        Drift of the conversion gain (electrons per ADU) from the first
        frame (% per second): ADU = electrons / (gain (1 + drift t)).
    """

    GROUP = "camera"
    DEPENDS = {"hot_pixel_e": "hot_pixel_fraction"}
    hot_pixel_fraction: float = 0.0
    hot_pixel_e: float = 2000.0
    row_noise_e: float = 0.0
    gain_drift_pct_per_s: float = 0.0

    def __post_init__(self):
        _number(self, "hot_pixel_fraction", 0.0, 0.01)
        _number(self, "hot_pixel_e", 0.0, 1e6)
        _number(self, "row_noise_e", 0.0, 1000.0)
        _number(self, "gain_drift_pct_per_s", -100.0, 100.0)

    def dark_electrons(self, width: int, height: int, rng: np.random.Generator) -> np.ndarray | None:
        """(H, W) mean dark electrons per frame: ``hot_pixel_e`` at
        round(fraction x W x H) distinct pixels (from ``rng``, the scenario's
        hot-pixel stream), 0 elsewhere; None where there are none."""
        n = int(round(self.hot_pixel_fraction * width * height))
        if n == 0 or not self.hot_pixel_e:
            return None
        dark = np.zeros(width * height)
        dark[rng.choice(width * height, size=n, replace=False)] = self.hot_pixel_e
        return dark.reshape(height, width)

    def gain_factor(self, time_s: float) -> float:
        """The conversion gain at ``time_s`` relative to the data sheet's."""
        return 1.0 + self.gain_drift_pct_per_s / 100.0 * float(time_s)


@dataclass(frozen=True)
class CondenserFaults(_Group):
    """The condenser out of alignment: a tilted cone, a wrong aperture.

    Attributes
    ----------
    tilt_deg : float
        Angle in the medium between the illumination cone's axis and the
        optical axis (deg, 0-30): a tilted condenser, its circular cone
        turned as a whole. Oblique light shears the defocused image: a
        feature h above the focal plane is imaged about h tan(tilt) away
        from where it stands, opposite to the azimuth. (A decentred aperture
        diaphragm tilts the cone too; its cone is a disk in the pupil's
        sines rather than a circle of angles, the same to first order in
        the tilt.)
    azimuth_deg : float
        Direction the cone's axis leans towards, in the image plane (deg,
        -360 to 360, from +x (+u) towards +y (+v)).
    aperture_error_pct : float
        The condenser's true NA against the data sheet's (%, -50 to 50):
        NA_c (1 + aperture_error_pct / 100). It sets the background's
        blur (the cone) and the partial coherence.

    The camera's exposure is set on the true background (a user sets it on
    the live image), so these change the image's shape, not its level.
    The whole cone must stay inside the objective's pupil
    (:meth:`check_optics`): beyond it the field turns dark.
    """

    GROUP = "condenser"
    DEPENDS = {"azimuth_deg": "tilt_deg"}
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0
    aperture_error_pct: float = 0.0

    def __post_init__(self):
        _number(self, "tilt_deg", 0.0, 30.0)
        _number(self, "azimuth_deg", -360.0, 360.0)
        _number(self, "aperture_error_pct", -50.0, 50.0)

    def na(self, na_condenser: float) -> float:
        """The condenser's true NA for the nominal ``na_condenser``."""
        return float(na_condenser) * (1.0 + self.aperture_error_pct / 100.0)

    def true_optics(self, optics):
        """``optics`` (a :class:`scenes.camera.Optics`) with the condenser's true NA."""
        from dataclasses import replace
        return replace(optics, na_condenser=self.na(optics.na_condenser)) if self.aperture_error_pct else optics

    def axis(self) -> np.ndarray:
        """(3,) unit vector from the sample towards the condenser's centre (lab frame)."""
        t, a = np.radians(self.tilt_deg), np.radians(self.azimuth_deg)
        return np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])

    def check_optics(self, optics) -> None:
        """Refuse a cone that leaves the objective's pupil: n sin(tilt + theta_c') <= NA,
        theta_c' = asin(NA_c' / n) the true cone's half-angle."""
        n = optics.n_medium
        na_c = self.na(optics.na_condenser)
        reach = n * np.sin(min(np.radians(self.tilt_deg) + np.arcsin(min(na_c / n, 1.0)), np.pi / 2))
        if na_c >= n or reach > optics.na_objective + 1e-12:
            # the aperture's fault where its cone overflows on axis, else the tilt's; the
            # optics' own NA where neither is set
            alone = na_c >= n or na_c > optics.na_objective + 1e-12
            if not self.tilt_deg and not self.aperture_error_pct:
                field, value = "optics.na_condenser", optics.na_condenser
            else:
                field = "faults.condenser.aperture_error_pct" if alone or not self.tilt_deg \
                    else "faults.condenser.tilt_deg"
                value = getattr(self, field.rsplit(".", 1)[1])
            raise ConfigError(field, value,
                              f"the condenser's cone reaches NA {reach:.4g}, beyond the objective's "
                              f"{optics.na_objective:g}: n_medium sin(tilt + asin(NA_c (1 + error) / "
                              "n_medium)) must not exceed it")


@dataclass(frozen=True)
class SampleFaults(_Group):
    """The sample: a tilted slide, debris in the medium.

    Attributes
    ----------
    slide_tilt_deg : float
        Tilt of the slide (and of everything on it) from the focal plane
        (deg, 0-10), about the object's base centre: across the field the
        slide's top falls by tan(tilt) per um along the azimuth against the
        focal plane, which stays level. A spinning object spins about the
        tilted normal. (The index mismatch's focal shift is taken from the
        object's base, as without a tilt: a real focal surface would tilt by
        (1 - k) tan(tilt) with the glass-water interface, k the axial
        scale, so the slope against focus is k tan(tilt) there, ~12 % less.)
        Only with a slide (``sample.substrate``).
    slide_azimuth_deg : float
        Direction the slide's normal leans towards, and its top falls
        towards, in the image plane (deg, -360 to 360, from +x towards +y).
    debris_count : int
        Transparent spheres in the medium over the camera's field (0-200):
        dust, beads, bubbles of resin. They ride the stage (the chamber
        moves, the tweezers hold the object), never touch the slide or the
        object, and sit out of focus where their heights put them.
    debris_radius_um : float
        Their radius (um, 0.1-5).
    debris_min_height_um, debris_max_height_um : float
        The heights of their centres above the slide's top (the object's
        base plane without a slide), drawn uniformly between the two (um,
        0-200; the lower at least the radius + DEBRIS_GAP_UM).
    debris_index : float
        Their refractive index (1.0-2.5; polystyrene 1.59, silica 1.46, a
        bubble 1.0); not the medium's.
    visitor_speed_um_per_s : float
        A second part, printed as the object was, floats into the field at
        this speed (um/s, 0-200; 0: none) on a straight line: at the first
        frame it lies just outside the field (its centre the field's
        half-diagonal plus its own radius from the optical axis), on the
        side ``visitor_azimuth_deg`` points to, and it moves towards the
        opposite side. It rides the stage like debris; it keeps its
        orientation.
    visitor_azimuth_deg : float
        The side it comes from (deg, -360 to 360, from +x towards +y).
    visitor_miss_um : float
        Its path's offset from the optical axis, to the left of its motion
        seen from above (+z towards the objective; in the image, v down, the
        right): um, -1000 to 1000. A path on which it would come within
        DEBRIS_GAP_UM of the object is refused.
    visitor_lift_um : float
        Its base's height above the slide's top (um, 0-200; at least
        DEBRIS_GAP_UM: a loose part does not touch the slide).

    Their centres come from the scenario's seed (:meth:`debris_centres`);
    a dataset's manifest holds the scenario, so they are part of its truth,
    as the visitor's path (:meth:`visitor_path`) is.
    """

    GROUP = "sample"
    DEPENDS = {"slide_azimuth_deg": "slide_tilt_deg", "debris_radius_um": "debris_count",
               "debris_min_height_um": "debris_count", "debris_max_height_um": "debris_count",
               "debris_index": "debris_count", "visitor_azimuth_deg": "visitor_speed_um_per_s",
               "visitor_miss_um": "visitor_speed_um_per_s", "visitor_lift_um": "visitor_speed_um_per_s"}
    slide_tilt_deg: float = 0.0
    slide_azimuth_deg: float = 0.0
    debris_count: int = 0
    debris_radius_um: float = 1.0
    debris_min_height_um: float = 15.0
    debris_max_height_um: float = 40.0
    debris_index: float = 1.59
    visitor_speed_um_per_s: float = 0.0
    visitor_azimuth_deg: float = 0.0
    visitor_miss_um: float = 25.0
    visitor_lift_um: float = 1.0

    def __post_init__(self):
        _number(self, "slide_tilt_deg", 0.0, 10.0)
        _number(self, "slide_azimuth_deg", -360.0, 360.0)
        require(is_int(self.debris_count) and 0 <= self.debris_count <= 200, "faults.sample.debris_count",
                self.debris_count, "must be an integer in [0, 200]")
        _number(self, "debris_radius_um", 0.1, 5.0)
        _number(self, "debris_min_height_um", 0.0, 200.0)
        _number(self, "debris_max_height_um", 0.0, 200.0)
        _number(self, "debris_index", 1.0, 2.5)
        require(self.debris_min_height_um >= self.debris_radius_um + DEBRIS_GAP_UM, "faults.sample.debris_min_height_um",
                self.debris_min_height_um, f"must be at least the radius + {DEBRIS_GAP_UM:g} um "
                f"({self.debris_radius_um + DEBRIS_GAP_UM:g}): a sphere may not touch the slide")
        require(self.debris_max_height_um >= self.debris_min_height_um, "faults.sample.debris_max_height_um",
                self.debris_max_height_um, f"must be at least debris_min_height_um ({self.debris_min_height_um:g})")
        require(not (self.debris_count and self.slide_tilt_deg), "faults.sample.debris_count", self.debris_count,
                "debris over a tilted slide are not modelled (their heights are above a level slide): "
                "set one of debris_count and slide_tilt_deg")
        _number(self, "visitor_speed_um_per_s", 0.0, 200.0)
        _number(self, "visitor_azimuth_deg", -360.0, 360.0)
        _number(self, "visitor_miss_um", -1000.0, 1000.0)
        _number(self, "visitor_lift_um", 0.0, 200.0)
        if self.visitor_speed_um_per_s:
            require(self.visitor_lift_um >= DEBRIS_GAP_UM, "faults.sample.visitor_lift_um", self.visitor_lift_um,
                    f"must be at least {DEBRIS_GAP_UM:g} um: a loose part does not touch the slide")
            for knob in ("slide_tilt_deg", "debris_count"):
                require(not getattr(self, knob), "faults.sample.visitor_speed_um_per_s",
                        self.visitor_speed_um_per_s, f"a visitor with {knob} is not modelled: set one")

    def visitor_path(self, time_s, field_xy: tuple, radius_um: float) -> np.ndarray:
        """(N, 2) lab x, y (um) of the visitor's axis at ``time_s``: from just outside the field
        ``field_xy`` (x0, x1, y0, y1) on the azimuth's side (the half-diagonal plus
        ``radius_um`` from the optical axis) straight across it at the speed, offset
        ``visitor_miss_um`` to the left of its motion."""
        a = np.radians(self.visitor_azimuth_deg)
        side = np.array([np.cos(a), np.sin(a)])                # where it starts, seen from the axis
        left = np.array([side[1], -side[0]])                   # left of its motion, -side
        x0, x1, y0, y1 = field_xy
        start = 0.5 * float(np.hypot(x1 - x0, y1 - y0)) + float(radius_um)
        along = start - self.visitor_speed_um_per_s * np.asarray(time_s, float)
        return along[:, None] * side[None, :] + self.visitor_miss_um * left[None, :]

    def debris_centres(self, rng: np.random.Generator, field_xy: tuple, keep_out: np.ndarray,
                       tries: int = 10_000) -> np.ndarray:
        """(debris_count, 3) centres (x, y, height above the slide's top), uniform over the
        field ``field_xy = (x0, x1, y0, y1)`` (um) and the heights, none overlapping another
        or the box ``keep_out`` ((2, 3) min and max corners, relative to the slide's top like
        the heights: where the object goes) by less than DEBRIS_GAP_UM. ``rng`` is the scenario's
        debris stream."""
        r, gap = self.debris_radius_um, DEBRIS_GAP_UM
        x0, x1, y0, y1 = field_xy
        box = np.asarray(keep_out, dtype=float)
        lo, hi = box[0] - (r + gap), box[1] + (r + gap)
        out = []
        for _ in range(int(tries)):
            if len(out) == self.debris_count:
                break
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1),
                          rng.uniform(self.debris_min_height_um, self.debris_max_height_um)])
            if np.all(c > lo) and np.all(c < hi):
                continue
            if out and np.min(np.linalg.norm(np.asarray(out) - c, axis=1)) < 2 * r + gap:
                continue
            out.append(c)
        if len(out) < self.debris_count:
            raise ConfigError("faults.sample.debris_count", self.debris_count,
                              f"only {len(out)} spheres of radius {r:g} um fit in the field beside "
                              "the object and each other")
        return np.asarray(out, dtype=float).reshape(-1, 3)

    def rotation(self) -> np.ndarray:
        """(3, 3) the tilt: it takes the lab's z to the slide's normal (sin t cos a,
        sin t sin a, cos t), about the in-plane axis perpendicular to the azimuth."""
        t, a = np.radians(self.slide_tilt_deg), np.radians(self.slide_azimuth_deg)
        return axis_angle_to_matrix(t * np.array([-np.sin(a), np.cos(a), 0.0]))

    def tilt_poses(self, R: np.ndarray, t: np.ndarray, base_z: float) -> tuple[np.ndarray, np.ndarray]:
        """Poses (R (N, 3, 3), t (N, 3)) on the tilted slide: each frame's world turned by
        :meth:`rotation` about the object's base centre, R' = T R, t' = B + T (t - B)
        with B = R (0, 0, base_z) + t. Unchanged where the tilt is 0."""
        if not self.slide_tilt_deg:
            return R, t
        T = self.rotation()
        B = R @ np.array([0.0, 0.0, float(base_z)]) + t
        return T @ R, B + (t - B) @ T.T



@dataclass(frozen=True)
class Faults:
    """Every group of faults of a scenario (each off by default)."""

    part: PartFaults = PartFaults()
    lamp: LampFaults = LampFaults()
    stage: StageFaults = StageFaults()
    camera: CameraFaults = CameraFaults()
    condenser: CondenserFaults = CondenserFaults()
    sample: SampleFaults = SampleFaults()

    @property
    def active(self) -> bool:
        """Whether any knob is on."""
        return any(getattr(self, g).active for g in FAULT_GROUPS)

    def to_dict(self) -> dict:
        """The knobs that are on, by group (empty where none is)."""
        out = {}
        for g in FAULT_GROUPS:
            on = getattr(self, g).knobs()
            if on:
                out[g] = on
        return out

    def check_sequence(self, time_s: np.ndarray) -> None:
        """Refuse knobs whose law leaves physics over the frames' times (a lamp
        that goes dark, a gain that reaches zero)."""
        t_end = float(np.max(time_s)) if len(time_s) else 0.0
        for name, obj, knob in (("lamp", self.lamp, "drift_pct_per_s"),
                                ("camera", self.camera, "gain_drift_pct_per_s")):
            rate = getattr(obj, knob)
            if 1.0 + rate / 100.0 * t_end <= 0.0:
                raise ConfigError(f"faults.{name}.{knob}", rate,
                                  f"reaches zero before the last frame (t = {t_end:.4g} s)")


#: the groups of the [faults] table, each with its dataclass (a scenario reads them so)
FAULT_GROUPS = {"part": PartFaults, "lamp": LampFaults, "stage": StageFaults, "camera": CameraFaults,
                "condenser": CondenserFaults, "sample": SampleFaults}

