"""The wave model on a scenario: frames relative to the background, the stage's focal shift,
datasets in the ray renderer's format, and the comparison functions of the cross-check."""
import numpy as np
import pytest

from scenes.errors import ConfigError
from simbench.experiments import scenario_from_spec
from simbench.wave.compare import (bright_side, focus_curves, peak_position, plane_correlation,
                                   radial_profile, spearman)
from simbench.wave.stack import WaveSettings, object_grid, wave_frames

TINY = {"camera": {"width": 96, "height": 72}, "optics": {"magnification": 20.0},
        "render": {"camera_noise": False}}
FAST = WaveSettings(directions=4, dz_um=0.4, guard_um=4.0, supersample=2)


@pytest.fixture(scope="module")
def scan():
    sc = scenario_from_spec({"preset": "calibration", "frames": 27, **TINY})
    frames = [0, 1, 13]
    imgs, info = wave_frames(sc, frames, FAST)
    return sc, frames, imgs, info


def test_frames_are_relative_to_the_background_on_the_cameras_pixels(scan):
    sc, frames, imgs, info = scan
    assert imgs.shape == (3, 72, 96)
    # the corners are 10 um from a gear of radius 9 um: background, to 2 %
    for img in imgs:
        assert abs(np.median(img[:6, :6]) - 1.0) < 0.02
    assert imgs[2].std() > imgs[0].std() * 0 and np.isfinite(imgs).all()
    assert info["slices"] == int(np.ceil((11.2 + FAST.top_margin_um) / FAST.dz_um - 1e-9))


def test_each_stage_step_moves_the_focal_plane_by_the_axial_scale(scan):
    """The object rides the stage, the focal plane in the medium moves by (1 - k) of it:
    relative to the object the focus moves by k per um of stage (k = n_medium / n_immersion,
    0.878). The wave model's distances below the exit plane step by exactly that."""
    sc, frames, imgs, info = scan
    p = sc.poses()
    k = sc.microscope.optics.axial_scale
    d = np.asarray(info["deltas_um"])
    np.testing.assert_allclose(d[1] - d[0], k * (p.stage_z[frames[1]] - p.stage_z[frames[0]]), rtol=1e-9)
    np.testing.assert_allclose(d[2] - d[0], k * (p.stage_z[frames[2]] - p.stage_z[frames[0]]), rtol=1e-9)


def test_the_grid_holds_the_camera_field_with_its_guard():
    sc = scenario_from_spec({"preset": "calibration", "frames": 27, **TINY})
    grid, crop = object_grid(sc.microscope, 4.0)
    s = sc.microscope.um_per_px
    assert grid.nx >= 96 + 2 * 4.0 / s and grid.ny >= 72 + 2 * 4.0 / s
    # the camera's pixel (u, v) sits at world x = (u - c_u) s on the grid
    cu, cv = sc.microscope.camera.center
    assert grid.x0 + crop[1].start * s == pytest.approx(-cu * s)
    assert grid.y0 + crop[0].start * s == pytest.approx(-cv * s)


def test_frames_that_rotate_the_object_are_refused():
    sc = scenario_from_spec({"preset": "rotate-and-translate", "frames": 8, **TINY})
    with pytest.raises(ConfigError, match="one pose"):
        wave_frames(sc, None, FAST)
    with pytest.raises(ConfigError, match="wave.dz_um"):
        WaveSettings(dz_um=0.0)


def test_a_wave_dataset_reads_like_a_rendered_one(tmp_path):
    """Format, ground truth and cache: the frames through the camera model, the ground truth
    the ray renderer's frame_truth gives, the renderer named "wave" with its settings, and a
    second call served from the cache."""
    from simbench.render import frame_truth
    from simbench.wave.dataset import cached_wave_dataset
    sc = scenario_from_spec({"preset": "calibration", "frames": 6, **TINY,
                             "stage": {"kind": "calibration", "low": -2.0, "high": 2.0, "cycles": 1,
                                       "shape": "linear"}})
    ds = cached_wave_dataset(sc, tmp_path, FAST)
    assert len(ds) == 6 and ds.frame(0).dtype == np.uint16 and not ds.verify()
    assert ds.manifest["renderer"]["engine"] == "wave" and ds.manifest["renderer"]["settings"]["directions"] == 4
    assert "-wave-" in ds.root.name
    ft = frame_truth(sc, sc.poses(), 3)
    np.testing.assert_allclose(ds.frame_truth(3).feature_uv, ft.feature_uv)
    np.testing.assert_allclose(ds.ground_truth.stage_z, sc.poses().stage_z)
    # noise off: the frame is the relative image times the background's electrons, clipped at
    # the full well, in ADU, rounded (the bright caustics saturate)
    cam = sc.microscope.camera
    img, _ = wave_frames(sc, [3], FAST)
    e = np.minimum(img[0] * cam.background_electrons, cam.full_well_e)
    np.testing.assert_allclose(ds.frame(3), np.clip(np.rint(e / cam.gain_e_per_adu), 0, cam.max_adu), atol=1.0)
    mtime = (ds.root / "manifest.json").stat().st_mtime
    again = cached_wave_dataset(sc, tmp_path, FAST)
    assert again.root == ds.root and (ds.root / "manifest.json").stat().st_mtime == mtime


def test_the_comparison_functions_on_known_cases():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 10, 12))
    np.testing.assert_allclose(plane_correlation(a, 2 * a + 1), 1.0)
    np.testing.assert_allclose(plane_correlation(a, -a, region=(2, 8, 1, 9)), -1.0)
    assert spearman(np.arange(6.0), np.arange(6.0) ** 3) == pytest.approx(1.0)
    z = np.linspace(-3, 3, 13)
    assert peak_position(z, -(z - 0.37) ** 2) == pytest.approx(0.37)
    assert peak_position(z, z) == pytest.approx(3.0)                  # at the end: the sample
    yy, xx = np.mgrid[:101, :101]
    r = np.hypot(xx - 50.0, yy - 40.0)
    prof = radial_profile(np.exp(-(r - 20.0) ** 2 / 8.0), (50.0, 40.0), [10.0, 20.0, 30.0])
    assert prof[1] > 0.95 and prof[0] < 1e-4 and prof[2] < 1e-4
    assert bright_side([1.0, 2.0, 3.0], [0.0, 0.0, 1.0], 2.5) == "outside"
    assert bright_side([1.0, 2.0, 3.0], [1.0, 0.0, 0.0], 2.5) == "inside"
    f = focus_curves(np.stack([np.ones((20, 20)), a[0, :, :10].repeat(2, 0).repeat(2, 1)]), codes=("GLVN",))
    assert f["GLVN"][0] == 0.0 and f["GLVN"][1] > 0
    with pytest.raises(ConfigError):
        plane_correlation(a, a[:2])


def test_the_cli_renders_a_wave_dataset(tmp_path, capsys):
    """simbench render --engine wave: the dataset of a scenario file (the calibration preset
    at 96x72), its summary printed."""
    from scenes.scenario import preset_path
    from simbench.cli import main
    from simbench.dataset import Dataset
    sc = tmp_path / "s.toml"
    sc.write_text(preset_path("calibration").read_text()
                  + "\n[camera]\nwidth = 96\nheight = 72\n[optics]\nmagnification = 20.0\n")
    assert main(["render", str(sc), "--out", str(tmp_path / "ds"), "--frames", "3", "--engine", "wave",
                 "--directions", "2", "--quiet"]) == 0
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 3 and ds.manifest["renderer"]["engine"] == "wave"
    assert "3 frames, 96x72 px" in capsys.readouterr().out


def test_render_engine_wave_in_a_scenario(tmp_path):
    """render.engine = "wave" in a scenario: the cache (experiments.cached_dataset) and the
    renderer (render.render_dataset) hand it to the wave model, under the wave dataset's name;
    a ray scenario's resolved dict, and so its cache key, does not name the engine."""
    from simbench.experiments import cached_dataset, dataset_name
    from simbench.render import render_dataset
    spec = {"preset": "calibration", "frames": 3, **TINY,
            "stage": {"kind": "calibration", "low": -1.0, "high": 1.0, "cycles": 1, "shape": "linear"}}
    ray = scenario_from_spec(spec)
    assert "engine" not in ray.to_dict()["render"] and "wave_directions" not in ray.to_dict()["render"]
    sc = scenario_from_spec({**spec, "render": {**spec.get("render", {}), "engine": "wave", "wave_directions": 4}})
    ds = cached_dataset(sc, tmp_path, progress=False)
    assert ds.root.name == dataset_name(sc) and "-wave-" in ds.root.name
    assert ds.manifest["renderer"]["settings"]["directions"] == 4
    assert ds.manifest["scenario"]["render"]["engine"] == "wave"
    mtime = (ds.root / "manifest.json").stat().st_mtime
    cached = cached_dataset(sc, tmp_path, progress=False)            # served from the cache
    assert cached.root == ds.root and (ds.root / "manifest.json").stat().st_mtime == mtime
    again = render_dataset(sc, tmp_path / "direct", progress=False)
    assert np.array_equal(again.frame(2), ds.frame(2))
    with pytest.raises(ConfigError, match="render.engine"):
        scenario_from_spec({**spec, "render": {"engine": "optics"}})


def test_a_tilted_slide_or_debris_is_refused_and_a_narrower_aperture_is_more_coherent(scan, monkeypatch):
    """The wave model's slices lie flat on the slide and it voxelises the object alone: a
    tilted slide or debris are refused by name. A condenser aperture 40 % short of the
    data sheet's: the plane waves fill the true, smaller disk (its NA reaches the carriers
    exactly), the light is more coherent, so the phase object's image carries more
    contrast (+4 % at this fast setting's 4 directions: the sign is the law's, the size
    depends on the directions), and the background stays at 1 (the exposure is set on the
    true background)."""
    for group, knob, value in (("sample", "slide_tilt_deg", 2.0), ("sample", "debris_count", 2)):
        sc = scenario_from_spec({"preset": "calibration", "frames": 27, **TINY,
                                 "faults": {group: {knob: value}}})
        with pytest.raises(ConfigError) as e:
            wave_frames(sc, [0], FAST)
        assert e.value.field == f"faults.{group}.{knob}"
    sc0, frames, imgs, _ = scan
    sc = scenario_from_spec({"preset": "calibration", "frames": 27, **TINY,
                             "faults": {"condenser": {"aperture_error_pct": -40.0}}})
    import simbench.wave.stack as stack
    seen = []
    real = stack.condenser_carriers
    monkeypatch.setattr(stack, "condenser_carriers", lambda na, *a: seen.append(na) or real(na, *a))
    narrow, _ = wave_frames(sc, [frames[2]], FAST)
    assert seen == [pytest.approx(0.6 * sc0.microscope.optics.na_condenser, rel=1e-12)]
    assert abs(np.median(narrow[0][:6, :6]) - 1.0) < 0.02
    assert narrow[0].std() > imgs[2].std(), (narrow[0].std(), imgs[2].std())


def test_the_tilted_cones_plane_waves_fill_the_turned_cone():
    """tilted_carriers: every wave's direction (towards the condenser, the light's reversed)
    lies within the cone's half-angle of the tilted axis, and the pupil share the turned
    cone covers (the weights before normalising) is the ray model's analytic one
    (simbench.imaging.background_radiance without a slide, tilted over aligned): 4096
    sunflower waves, margin 0.5 % (their quadrature error ~0.1 %)."""
    from scenes.camera import Optics
    from scenes.faults import CondenserFaults
    from simbench.imaging import background_radiance
    from simbench.wave.condenser import condenser_carriers, tilted_carriers
    opt, lam = Optics(), 0.55
    cond = CondenserFaults(tilt_deg=20.0, azimuth_deg=35.0)
    c0, w0 = condenser_carriers(opt.na_condenser, lam, 4096)
    c, w = tilted_carriers(c0, w0, cond.axis(), opt.n_medium, lam)
    s = -c * lam / opt.n_medium
    u = np.c_[s, np.sqrt(1 - (s ** 2).sum(1))]
    cos_c = np.sqrt(1 - (opt.na_condenser / opt.n_medium) ** 2)
    assert np.all(u @ cond.axis() >= cos_c - 1e-9)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    s0 = -c0 * lam / opt.n_medium
    u0z = np.sqrt(1 - (s0 ** 2).sum(1))
    share = (w0 * u[:, 2] / u0z).sum()          # the turned cone's pupil share over the aligned one's
    expect = background_radiance(opt, False, cone_tilt_deg=20.0) / background_radiance(opt, False)
    assert share == pytest.approx(expect, rel=0.005) and expect < 0.95
    # and the weights spread the light as the pupil's measure does: the weighted mean pupil
    # point of the waves is the lit region's centroid, from 2e6 uniform pupil samples
    # (standard error 0.0004 NA, margin 0.002; equal weights miss by 0.0066 NA)
    rng = np.random.default_rng(0)
    r = opt.na_objective * np.sqrt(rng.random(2_000_000))
    ph = rng.uniform(0, 2 * np.pi, len(r))
    rho = np.stack([r * np.cos(ph), r * np.sin(ph)], 1)
    sd = rho / opt.n_medium
    lit = np.c_[sd, np.sqrt(1 - (sd ** 2).sum(1))] @ cond.axis() >= cos_c
    assert np.allclose((w[:, None] * -c * lam).sum(0), rho[lit].mean(0), rtol=0, atol=0.002)


def _shift(a, b):
    """The shift (du, dv) in px that carries image a onto b: the peak of their
    cross-correlation, refined along each axis by a parabola through it and its neighbours."""
    r = np.fft.ifft2(np.fft.fft2(b - b.mean()) * np.conj(np.fft.fft2(a - a.mean()))).real
    i, j = np.unravel_index(np.argmax(r), r.shape)
    h, w = r.shape
    out = []
    for k, n, lo, hi in ((j, w, r[i, (j - 1) % w], r[i, (j + 1) % w]),
                         (i, h, r[(i - 1) % h, j], r[(i + 1) % h, j])):
        out.append((k if k < n // 2 else k - n) + 0.5 * (lo - hi) / (lo - 2 * r[i, j] + hi))
    return tuple(out)


def test_a_tilted_condenser_shears_the_defocused_wave_image():
    """The gear wholly above the focal plane (its base 6.7 um, its top 17.9 um above it)
    under a cone tilted 6 deg: a tilted plane wave carries its Fresnel pattern sideways
    by z tan(tilt) over a distance z, so the defocused image moves opposite to the
    azimuth by between 1.9 and 5.1 px (its slices' heights times tan 6 deg over 0.37 um
    px), and back as far for the opposite azimuth, along -v as far for azimuth 90 deg; across
    the azimuth it does not move (under 0.5 px). The wave images move 3.7-3.8 px. (The ray renderer's shear is held
    to the exact ray optics in test_physics_condenser and test_physics_debris.)"""
    ws = WaveSettings(directions=16, dz_um=0.4, guard_um=4.0, supersample=2)
    frame = 26
    base = scenario_from_spec({"preset": "calibration", "frames": 53, **TINY})
    p, top = base.poses(), base.model.feature_points[:, 2].max()
    h_top = top + p.t[frame, 2] - p.focal_z[frame]
    h_base = h_top - (top - base.model.mesh.bounds[0, 2])
    s = base.microscope.um_per_px
    lo, hi = h_base * np.tan(np.radians(6.0)) / s, h_top * np.tan(np.radians(6.0)) / s
    assert 1.5 < lo < hi < 5.5
    img0 = wave_frames(base, [frame], ws)[0][0]
    # azimuth -> the expected move's sign along u and along v (+v is +y, the image's rows)
    for az, su, sv in ((0.0, -1, 0), (180.0, 1, 0), (90.0, 0, -1)):
        sc = scenario_from_spec({"preset": "calibration", "frames": 53, **TINY,
                                 "faults": {"condenser": {"tilt_deg": 6.0, "azimuth_deg": az}}})
        d = _shift(img0, wave_frames(sc, [frame], ws)[0][0])
        for sign, moved in ((su, d[0]), (sv, d[1])):
            if sign:
                assert lo <= sign * moved <= hi, (az, d, lo, hi)
            else:
                assert abs(moved) < 0.5, (az, d)
