"""A faulted scenario rendered end to end: the dataset gives the estimator the nominal world
(the CAD, the commanded stage) and the ground truth the true one (the printed part, where
the stage was)."""
import numpy as np
import pytest

from scenes.camera import project
from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.render import render_dataset  # noqa: E402


def test_dataset_of_a_faulted_scenario(tmp_path):
    d = {"name": "tiny-faults", "seed": 11, "frames": 3, "fps": 10.0,
         "camera": {"width": 48, "height": 40}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": -2.0, "end": 2.0, "duration_s": 0.2},
         "render": {"spp": 4},
         "faults": {"part": {"shrink_pct": 4.0}, "stage": {"gain_error_pct": 5.0},
                    "lamp": {"flicker_pct": 2.0}}}
    sc = scenario_from_dict(d)
    ds = render_dataset(sc, tmp_path / "ds", workers=1, progress=False, noise_check=False)
    # the estimator's side: the CAD and the commanded positions
    assert np.array_equal(ds.model.feature_points, sc.cad.feature_points)
    assert not np.allclose(ds.model.feature_points, sc.model.feature_points)
    commanded = np.array([-2.0, 0.0, 2.0])
    assert np.allclose(ds.stage_log.stage_z, commanded, rtol=0, atol=1e-12)
    # the truth's: where the stage was and where the printed part's features were
    gt = ds.ground_truth
    assert np.allclose(gt.stage_z, 1.05 * commanded, rtol=0, atol=1e-12)
    uv = project(sc.model.feature_points, gt.R[2], gt.t[2], sc.microscope)
    assert np.allclose(gt.feature_uv[2], uv, rtol=0, atol=1e-9)
    assert ds.scenario["faults"] == d["faults"]


def test_a_misaligned_condenser_keeps_the_exposure_on_the_true_background(tmp_path):
    """A condenser tilted 15 deg with 20 % less aperture passes 38 % less light to an
    unobstructed pixel; the camera's exposure is set on that true background (as a user
    sets it on the live image), so the field beyond 16 um from the gear's axis (7 um
    beyond its teeth) reads the camera's background level (background electrons / gain).
    Margin 1 %: at 64 spp without camera noise its pixels scatter by 11 % (the tilted cone
    straddles the pupil strata), their mean of ~4400 by 0.2 % (one standard error); an
    exposure left on the nominal background reads 38 % low."""
    d = {"name": "tiny-condenser", "seed": 3, "frames": 1, "fps": 10.0,
         "camera": {"width": 96, "height": 80}, "optics": {"magnification": 15.0},
         "render": {"spp": 64, "camera_noise": False, "integrator": "brightfield"},
         "faults": {"condenser": {"tilt_deg": 15.0, "aperture_error_pct": -20.0}}}
    sc = scenario_from_dict(d)
    ds = render_dataset(sc, tmp_path / "ds", workers=1, progress=False, noise_check=False)
    img = ds.frame(0).astype(float)
    v, u = np.mgrid[:80, :96]
    far = np.hypot(u - 47.5, v - 39.5) * sc.microscope.um_per_px > 16.0
    cam = sc.microscope.camera
    assert far.sum() > 4000
    assert img[far].mean() == pytest.approx(cam.background_electrons / cam.gain_e_per_adu, rel=0.01)


def test_debris_are_rendered_where_the_scenario_puts_them():
    """One bead (radius 1 um, 6 um up) beside the gear, two frames 4 um of stage apart: the
    image's change from the same frame without it is centred on the bead's projected
    centre in both (it rides the stage; the tweezers' gear does not carry it), within 1 px
    (0.5 um at this magnification: the change's centroid over a 16 px window)."""
    from simbench.render import FrameRenderer
    d = {"name": "tiny-debris", "seed": 5, "frames": 2, "fps": 10.0,
         "camera": {"width": 96, "height": 80}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": -2.0, "end": 2.0, "duration_s": 0.1},
         "render": {"spp": 32, "camera_noise": False, "integrator": "brightfield"}}
    knobs = {"debris_count": 1, "debris_radius_um": 1.0, "debris_min_height_um": 6.0,
             "debris_max_height_um": 6.0}
    s = 0.4933                                   # um per px: 7.4 um pixels at 15x
    for seed in range(5, 50):                    # the first seed whose bead's window is whole
        d["seed"] = seed
        sc = scenario_from_dict({**d, "faults": {"sample": knobs}})
        (x, y, h), = sc.debris_centres()
        cu, cv = sc.microscope.camera.center
        u0, v0 = x / sc.microscope.um_per_px + cu, y / sc.microscope.um_per_px + cv
        if 17 <= u0 <= 96 - 18 and 17 <= v0 <= 80 - 18:
            break
    assert sc.microscope.um_per_px == pytest.approx(s, abs=1e-3)
    with_bead, without = FrameRenderer(sc), FrameRenderer(scenario_from_dict(d))
    for i in (0, 1):
        diff = np.abs(with_bead.radiance(i) - without.radiance(i))
        # in depth too: the sphere's mesh centred h above this frame's slide (float32
        # vertices: 1e-3 um is far above their rounding, far below the 4 um the stage moves)
        V = np.asarray(with_bead.handle.params["debris.vertex_positions"], float).reshape(-1, 3)
        assert V[:, 2].mean() == pytest.approx(sc.poses().interface_z[i] + h, abs=1e-3), i
        r0, c0 = int(round(v0)), int(round(u0))
        rows = slice(max(r0 - 16, 0), min(r0 + 17, diff.shape[0]))
        cols = slice(max(c0 - 16, 0), min(c0 + 17, diff.shape[1]))
        win = diff[rows, cols]
        vv, uu = np.mgrid[rows, cols]
        assert win.max() > 0.2 * with_bead.background       # the bead is seen
        win = np.where(win > 0.5 * win.max(), win, 0.0)
        uc, vc = (win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()
        assert abs(uc - u0) < 1.0 and abs(vc - v0) < 1.0, (i, uc, vc, u0, v0)


def test_lamp_and_camera_faults_are_exposed_from_the_clean_radiance_bit_for_bit(tmp_path):
    """A scenario whose faults are the lamp's and the camera's alone: the cache exposes its
    clean twin's kept radiance (rendered once) instead of rendering; every frame, truth and
    the noise record equal a render's bit for bit (the same radiance, the same lamp and
    camera streams). Other faults, or none, render."""
    from simbench.experiments import cached_dataset
    from simbench.render import radiance_source
    d = {"name": "tiny-exposure", "seed": 4, "frames": 3, "fps": 10.0,
         "camera": {"width": 48, "height": 40}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": -2.0, "end": 2.0, "duration_s": 0.2},
         "render": {"spp": 4},
         "faults": {"lamp": {"flicker_pct": 5.0, "vignetting_pct": 20.0},
                    "camera": {"row_noise_e": 30.0, "hot_pixel_fraction": 0.005}}}
    sc = scenario_from_dict(d)
    src = radiance_source(sc)
    assert src.render.keep_radiance and not src.faults.active and src.seed == sc.seed
    assert radiance_source(scenario_from_dict({**d, "faults": {"stage": {"jitter_um": 0.1}}})) is None
    assert radiance_source(scenario_from_dict({**d, "faults": {**d["faults"], "part": {"shrink_pct": 1.0}}})) is None
    assert radiance_source(scenario_from_dict({k: v for k, v in d.items() if k != "faults"})) is None
    exposed = cached_dataset(sc, tmp_path / "cache", workers=1, progress=False)
    clean = cached_dataset(src, tmp_path / "cache", progress=False)        # cached: no render
    assert exposed.manifest["extra"]["exposed_from"] == clean.root.name
    rendered = render_dataset(sc, tmp_path / "rendered", workers=1, progress=False)
    for i in range(3):
        assert np.array_equal(exposed.frame(i), rendered.frame(i)), i
        assert exposed.frame_truth(i).to_dict() == rendered.frame_truth(i).to_dict()
    assert exposed.manifest["noise"] == rendered.manifest["noise"]
    assert exposed.manifest["renderer"] == rendered.manifest["renderer"]
    assert exposed.manifest["scenario"] == rendered.manifest["scenario"]
    assert not np.array_equal(exposed.frame(1), clean.frame(1))          # the faults did act


@pytest.mark.parametrize("part", [{"edge_radius_um": 0.5},
                                  {"striation_step_um": 0.2, "striation_depth_um": 0.1}])
def test_a_printed_parts_edges_change_the_image_only_near_the_outline(part):
    """The gear with its edges rounded by 0.5 um (or its walls striated, 0.2 um layers
    0.1 um deep) against the sharp one, the focus at its mid-height, the same samples: a
    pixel whose rays never meet a changed surface is equal to float rounding, so the
    change lies at the projected outline (in a view along the axis every edge and wall
    projects onto it). Nothing changes (under 1e-4 of the background) beyond 32 px
    (15.8 um), the reach of the objective's cone (NA 1.25 in water, 70 deg) from an edge
    or a wall at most 5.6 um off focus, plus 0.5 um; 99.9 % of the change lies within
    10 px (99.998 % measured for the rounding: the lit cone is far narrower), under 1 %
    inside the silhouette more than 4 px from it (the flat faces' interior is as it was;
    0.1 % measured); and it is seen (over 10 % of the background somewhere)."""
    from scipy import ndimage

    from estimators.pose import render_silhouette
    from simbench.render import FrameRenderer
    d = {"name": "tiny-round", "seed": 3, "frames": 1, "fps": 10.0,
         "camera": {"width": 96, "height": 80}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": 0.0, "end": 0.0, "duration_s": 0.1},
         "render": {"spp": 16, "camera_noise": False, "integrator": "brightfield"}}
    sharp = scenario_from_dict(d)
    rounded = scenario_from_dict({**d, "faults": {"part": part}})
    a, b = FrameRenderer(sharp), FrameRenderer(rounded)
    diff = np.abs(a.radiance(0) - b.radiance(0))
    p = sharp.poses()
    assert abs(p.focal_z[0] - p.t[0, 2]) < 1e-9                  # focus at mid-height
    opt, s = sharp.microscope.optics, sharp.microscope.um_per_px
    half = float(sharp.model.mesh.bounds[1, 2] - p.focal_z[0])     # 5.6 um: the top's height over focus
    reach = (half * np.tan(np.arcsin(opt.na_objective / opt.n_medium)) + 0.5) / s
    sil = render_silhouette(sharp.model, p.R[0], np.r_[p.t[0, :2], 0.0], sharp.microscope)
    dist = ndimage.distance_transform_edt(~(sil ^ ndimage.binary_erosion(sil)))
    assert 30 < reach < 34 and (dist > reach).sum() > 100
    assert diff[dist > reach].max() < 1e-4 * a.background
    assert diff[dist <= 10].sum() >= 0.999 * diff.sum(), diff[dist <= 10].sum() / diff.sum()
    assert diff[sil & (dist > 4)].sum() < 0.01 * diff.sum()
    assert diff.max() > 0.1 * a.background


def test_a_visitor_is_rendered_where_its_path_puts_it():
    """A second gear entering from +x at 100 um/s, 25 um to the side of the object: in
    frames 4 and 5 the image's change from the same frames without it is centred on its
    path's projected centre (within 1.5 px: the light between the two parts, which each
    bends, pulls the centroid towards the object) and moves between them by the speed
    over a frame, 10 um = 20.3 px (within 1.5 px; 21.3 rendered); a speed off by 20 %
    or a flipped side misses by 4 px or by the field. Its base floats 1 um (the default
    lift) above the frame's slide (its float32 vertices within 1e-3 um)."""
    from simbench.render import FrameRenderer
    d = {"name": "tiny-visitor", "seed": 4, "frames": 6, "fps": 10.0,
         "camera": {"width": 200, "height": 160}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": 0.0, "end": 0.0, "duration_s": 0.6},
         "render": {"spp": 16, "camera_noise": False, "integrator": "brightfield"}}
    sc = scenario_from_dict({**d, "faults": {"sample": {"visitor_speed_um_per_s": 100.0, "visitor_miss_um": 25.0}}})
    m = sc.microscope
    cu, cv = m.camera.center
    path = sc.visitor_path()
    a, b = FrameRenderer(sc), FrameRenderer(scenario_from_dict(d))
    centres = []
    for i in (4, 5):
        diff = np.abs(a.radiance(i) - b.radiance(i))
        P = np.asarray(a.handle.params["visitor.vertex_positions"], float).reshape(-1, 3)
        assert P[:, 2].min() == pytest.approx(sc.poses().interface_z[i] + 1.0, abs=1e-3)
        u0, v0 = path[i, 0] / m.um_per_px + cu, path[i, 1] / m.um_per_px + cv
        rows = slice(max(int(v0) - 25, 0), min(int(v0) + 26, diff.shape[0]))
        cols = slice(max(int(u0) - 25, 0), min(int(u0) + 26, diff.shape[1]))
        win = diff[rows, cols]
        assert win.max() > 0.2 * a.background                   # it is seen
        vv, uu = np.mgrid[rows, cols]
        win = np.where(win > 0.5 * win.max(), win, 0.0)
        uc, vc = (win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()
        assert abs(uc - u0) < 1.5 and abs(vc - v0) < 1.5, (i, uc, vc, u0, v0)
        centres.append((uc, vc))
    assert centres[0][0] - centres[1][0] == pytest.approx(10.0 / m.um_per_px, abs=1.5)
    assert abs(centres[0][1] - centres[1][1]) < 0.5
