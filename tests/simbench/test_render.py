"""The engine end to end on tiny scenarios: determinism, resume, noise accounting, CLI."""

import numpy as np
import pytest

from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.dataset import Dataset  # noqa: E402
from simbench.render import FrameRenderer, frame_seed, render_dataset  # noqa: E402
from simbench.cli import main  # noqa: E402


def tiny(**kw):
    d = {"name": "tiny", "seed": 11, "frames": 3, "fps": 10.0,
         "camera": {"width": 48, "height": 40}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": -2.0, "end": 2.0, "duration_s": 0.2},
         "render": {"spp": 8}}
    d.update(kw)
    return scenario_from_dict(d)


def test_frame_seeds_are_distinct_and_stable():
    s = {frame_seed(1, i, st) for i in range(50) for st in range(3)}
    assert len(s) == 150
    assert frame_seed(1, 7, 0) == frame_seed(1, 7, 0)


def test_same_seed_same_frames_bit_for_bit_and_another_seed_differs(tmp_path):
    sc = tiny()
    a = render_dataset(sc, tmp_path / "a", workers=1, progress=False, noise_check=False)
    b = render_dataset(sc, tmp_path / "b", workers=2, progress=False, noise_check=False)
    for i in range(sc.frames):
        assert np.array_equal(a.frame(i), b.frame(i))
    c = render_dataset(tiny(seed=12), tmp_path / "c", workers=1, progress=False, noise_check=False)
    assert not np.array_equal(a.frame(1), c.frame(1))


def test_ground_truth_matches_the_scenario(tmp_path):
    sc = tiny()
    ds = render_dataset(sc, tmp_path / "d", workers=1, progress=False, noise_check=False)
    gt = ds.ground_truth
    p = sc.poses()
    assert np.allclose(gt.stage_z, p.stage_z) and np.allclose(gt.focal_z, p.focal_z)
    from scenes.camera import project
    uv = project(sc.model.feature_points, p.R[2], p.t[2], sc.microscope)
    assert np.allclose(gt.feature_uv[2], uv)
    z = (sc.model.feature_points @ p.R[2].T + p.t[2])[:, 2]
    assert np.allclose(gt.feature_depth[2], z - p.focal_z[2])
    assert np.allclose(ds.stage_log.stage_z, p.stage_z)


def test_a_killed_render_resumes_and_a_corrupt_frame_is_rerendered(tmp_path):
    sc = tiny(frames=4)
    full = render_dataset(sc, tmp_path / "ref", workers=1, progress=False, noise_check=False)
    # simulate a kill after two frames: write them with the writer, never finalize
    from simbench.dataset import DatasetWriter
    from simbench.render import dataset_manifest, frame_truth
    out = tmp_path / "part"
    w = DatasetWriter(out, dataset_manifest(sc), sc.microscope, sc.model)
    r = FrameRenderer(sc)
    for i in (0, 2):
        adu, _ = r.frame(i)
        w.write_frame(frame_truth(sc, sc.poses(), i), adu)
    # corrupt frame 2 on disk
    p = out / "frames" / "000002.png"
    data = bytearray(p.read_bytes())
    data[-20] ^= 0xFF
    p.write_bytes(bytes(data))
    ds = render_dataset(sc, out, workers=1, progress=False, noise_check=False)
    assert ds.manifest["extra"]["frames_rendered"] == 3      # 1, 2 (corrupt) and 3
    for i in range(4):
        assert np.array_equal(ds.frame(i), full.frame(i))


def test_noise_accounting_is_recorded_and_consistent(tmp_path):
    sc = tiny(frames=1, render={"spp": 4})
    ds = render_dataset(sc, tmp_path / "n", workers=1, progress=False)
    n = ds.manifest["noise"]
    cam = sc.microscope.camera
    assert n["camera_shot_noise_background"] == pytest.approx(1 / np.sqrt(cam.background_electrons))
    assert n["noise_floor_set_by"] in ("renderer", "camera")
    # more samples, less Monte Carlo noise: ~1/sqrt(spp)
    ds16 = render_dataset(tiny(frames=1, render={"spp": 64}), tmp_path / "n16", workers=1,
                          progress=False)
    ratio = n["mc_noise_object"] / ds16.manifest["noise"]["mc_noise_object"]
    assert 2.0 < ratio < 6.0          # sqrt(64 / 4) = 4


def test_cli_render_and_bad_input(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text('name = "cli"\nframes = 2\n[camera]\nwidth = 48\nheight = 40\n'
                    '[optics]\nmagnification = 15.0\n[render]\nspp = 4\n')
    assert main(["render", str(toml), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet",
                 "--no-noise-check"]) == 0
    assert Dataset(tmp_path / "o").n_frames == 2
    assert main(["render", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x")]) == 2
    assert "file not found" in capsys.readouterr().err
    toml.write_text('name = "cli"\nframes = 2\n[optics]\nna_objective = 1.45\n')
    assert main(["render", str(toml), "--out", str(tmp_path / "y")]) == 2
    assert "optics.na_objective" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()        # nothing written on bad input


def test_dask_cluster_gives_the_same_frames_as_a_local_run(tmp_path):
    """A local Dask cluster started by the test itself: frames identical to a local run."""
    distributed = pytest.importorskip("distributed")
    sc = tiny()
    local = render_dataset(sc, tmp_path / "local", workers=1, progress=False, noise_check=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = render_dataset(sc, tmp_path / "dask", progress=False, noise_check=False, dask=client)
    for i in range(sc.frames):
        assert np.array_equal(local.frame(i), remote.frame(i))
    assert remote.manifest["extra"]["frames_rendered"] == sc.frames
