"""Debris (scenes.faults.SampleFaults.debris_*) against ray optics: a transparent sphere in
the medium is a ball lens, and the renderer's image of it matches an exact trace of the
sphere (Snell and Fresnel at both faces, plus the first reflection of each kind) at every
focus, below, inside and above it."""
import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics
from scenes.faults import CondenserFaults, SampleFaults

mi = pytest.importorskip("mitsuba")
from simbench.scene import SceneHandle  # noqa: E402

OPT = Optics()
A, N_S, HEIGHT = 1.5, 1.59, 20.0          # a polystyrene bead 3 um across, 20 um up


def _refract(d, nrm, n1, n2):
    """Directions refracted at normals ``nrm`` (facing the incoming rays) and the
    unpolarised Fresnel transmittance."""
    cos_i = -(d * nrm).sum(1)
    cos_t = np.sqrt(np.clip(1 - (n1 / n2) ** 2 * (1 - cos_i ** 2), 0, None))
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)) ** 2
    t = (n1 / n2) * d + ((n1 / n2) * cos_i - cos_t)[:, None] * nrm
    return t / np.linalg.norm(t, axis=1)[:, None], 1 - 0.5 * (rs + rp)


def _exit(P, d, a):
    """Where a ray inside the sphere (centre 0, radius a) from P along d leaves it."""
    b = (P * d).sum(1)
    return P + (-b + np.sqrt(np.clip(b * b - ((P ** 2).sum(1) - a * a), 0, None)))[:, None] * d


def traced_brightness(dz, n=1_000_000, seed=0):
    """The image, relative to the unobstructed background, at the focal point on the
    sphere's axis dz from its centre: the mean over the objective's pupil (uniform in
    rho, as the sensor) of the light each ray, aimed at the focal point from below,
    carries from the condenser's cone."""
    nm = OPT.n_medium
    rng = np.random.default_rng(seed)
    r = OPT.na_objective * np.sqrt(rng.random(n))
    ph = rng.uniform(0, 2 * np.pi, n)
    s = np.stack([r * np.cos(ph), r * np.sin(ph)], 1) / nm
    d = np.c_[s, np.sqrt(1 - (s ** 2).sum(1))]
    S = np.array([0.0, 0.0, dz]) - 100.0 * d
    b, c = (S * d).sum(1), (S ** 2).sum(1) - A * A
    hit = b * b - c > 0
    cos_c = np.sqrt(1 - (OPT.na_condenser / nm) ** 2)
    lit = lambda v: v[:, 2] >= cos_c  # noqa: E731  (inside the condenser's cone)
    w = lit(d).astype(float)
    dh = d[hit]
    P = S[hit] + (-b[hit] - np.sqrt(b[hit] ** 2 - c[hit]))[:, None] * dh
    d1, T1 = _refract(dh, P / A, nm, N_S)
    Q = _exit(P, d1, A)
    d2, T2 = _refract(d1, -Q / A, N_S, nm)
    r1 = dh - 2 * (dh * P / A).sum(1)[:, None] * P / A                 # off the outside
    r2 = d1 - 2 * (d1 * Q / A).sum(1)[:, None] * Q / A                 # once inside
    Q2 = _exit(Q, r2, A)
    d3, T3 = _refract(r2, -Q2 / A, N_S, nm)
    w[hit] = T1 * T2 * lit(d2) + (1 - T1) * lit(r1) + T1 * (1 - T2) * T3 * lit(d3)
    return w.mean() / (OPT.na_condenser / OPT.na_objective) ** 2


@pytest.fixture(scope="module")
def bead():
    um = 0.02
    m = Microscope(optics=OPT, camera=Camera(width=4, height=4, principal_point=(1.5, 1.5),
                                             pixel_pitch_um=um * OPT.magnification))
    sf = SampleFaults(debris_count=1, debris_radius_um=A, debris_min_height_um=HEIGHT,
                      debris_max_height_um=HEIGHT, debris_index=N_S)
    return SceneHandle.build(None, m, substrate=False, spp=8192, integrator="brightfield",
                             debris=(np.array([[0.0, 0.0, HEIGHT]]), sf))


@pytest.mark.parametrize("dz", [-4.0, -2.25, 0.0, 3.0])
def test_a_bead_is_a_ball_lens_as_ray_optics_says(bead, dz):
    """The central 0.08 um of the image with the focus dz from the bead's centre, the stage
    moved by 7 um (the bead rides it), against the exact trace. Margin 2 %: they agree
    within 0.5 % (the further internal bounces the trace leaves out are smaller; the
    renderer's standard error here ~0.3 %). The ball lens's caustic puts 5.9 times the
    background at 2.25 um below the centre and 0.42 of it 3 um above: a sphere of the
    wrong index, size or place misses by far more."""
    stage = 7.0
    bead.set_frame(np.eye(3), np.zeros(3), focal_z=stage + HEIGHT + dz, start_z=stage,
                   interface_z=stage)
    got = float(bead.render(seed=1).mean()) / (OPT.na_condenser / OPT.na_objective) ** 2
    assert got == pytest.approx(traced_brightness(dz), rel=0.02), (dz, got)


def test_a_scene_with_debris_needs_the_frames_interface(bead):
    with pytest.raises(ValueError, match="interface_z"):
        bead.set_frame(np.eye(3), np.zeros(3), focal_z=HEIGHT)


def test_under_a_tilted_condenser_the_beads_focus_lies_on_the_tilted_chief_ray():
    """A condenser tilted 10 deg towards +x: the light through the bead's centre travels
    towards -x, so its caustic 2.25 um below the centre sits 2.25 tan(10 deg) = 0.40 um
    towards -x. The bright spot's centroid (above 1.5 times the background) within
    0.05 um of it (rendered 0.39 um; aligned, 0.001 um from the axis)."""
    um = 0.02
    m = Microscope(optics=OPT, camera=Camera(width=120, height=40, principal_point=(59.5, 19.5),
                                             pixel_pitch_um=um * OPT.magnification))
    sf = SampleFaults(debris_count=1, debris_radius_um=A, debris_min_height_um=HEIGHT,
                      debris_max_height_um=HEIGHT, debris_index=N_S)
    x = (np.arange(120) - 59.5) * um
    for tilt in (0.0, 10.0):
        h = SceneHandle.build(None, m, substrate=False, spp=1024, integrator="brightfield",
                              debris=(np.array([[0.0, 0.0, HEIGHT]]), sf), condenser=CondenserFaults(tilt_deg=tilt))
        h.set_frame(np.eye(3), np.zeros(3), focal_z=HEIGHT - 2.25, start_z=0.0, interface_z=0.0)
        img = h.render(seed=1)
        prof = img[18:22].mean(0)
        w = np.clip(prof - 1.5 * np.median(img), 0, None)
        assert (w * x).sum() / w.sum() == pytest.approx(-2.25 * np.tan(np.radians(tilt)), abs=0.05), tilt


def test_a_bead_below_a_trapped_object_is_still_imaged():
    """No slide, the bead 20 um above the chamber's floor, the gear trapped with its base
    30 um above the bead and 40 um aside (out of the lit cone), focus 2.25 um below the
    bead's centre: the rays start below the lowest
    shape (the bead, not the gear), so the ball lens's caustic is there as the trace says
    (5.9 times the background; rays started under the gear alone would miss the bead and
    see the background). Margin 2 %, as the test above."""
    from scenes.gear import build_gear
    gear = build_gear()
    um = 0.02
    m = Microscope(optics=OPT, camera=Camera(width=4, height=4, principal_point=(1.5, 1.5),
                                             pixel_pitch_um=um * OPT.magnification))
    sf = SampleFaults(debris_count=1, debris_radius_um=A, debris_min_height_um=HEIGHT,
                      debris_max_height_um=HEIGHT, debris_index=N_S)
    h = SceneHandle.build(gear, m, substrate=False, spp=8192, integrator="brightfield",
                          debris=(np.array([[0.0, 0.0, HEIGHT]]), sf))
    lift = 30.0 + HEIGHT - float(gear.mesh.bounds[0, 2])
    h.set_frame(np.eye(3), np.array([40.0, 0.0, lift]), focal_z=HEIGHT - 2.25, interface_z=0.0)
    got = float(h.render(seed=1).mean()) / (OPT.na_condenser / OPT.na_objective) ** 2
    assert got == pytest.approx(traced_brightness(-2.25), rel=0.02), got
