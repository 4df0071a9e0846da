"""Recorded frames (no bench dataset): loading and `simbench track-frames`.

The "recording" is the tracker tests' synthetic scene (estimators.synthetic),
written to disk the way a microscope's software would: 16-bit PNG files in a
folder for the calibration scan, a multi-page TIFF for the sequence, CSV
files for the clicks and the stage log.
"""

import cv2
import numpy as np
import pytest
import tifffile

from scenes.camera import project
from scenes.errors import ConfigError
from estimators.synthetic import (GEAR, MIC, R_CAL, S_CAL, T_CAL_XY, clicks_for, render,
                                  sequence, world_t)
from simbench import external, harness
from simbench.cli import main

from lab_recording import LAB_SCENARIO as SCENARIO, write_clicks as _write_clicks


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    (d / "lab.toml").write_text(SCENARIO)
    cal = d / "calibration"
    cal.mkdir()
    for i, s in enumerate(S_CAL):
        cv2.imwrite(str(cal / f"frame_{i:03d}.png"), render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i))
    with open(d / "stage.csv", "w", newline="") as fh:
        fh.write("stage_z\n" + "".join(f"{s:.4f}\n" for s in S_CAL))
    _write_clicks(d / "cal_clicks.csv", clicks_for(R_CAL, world_t(T_CAL_XY, 0.0), seed=1))
    s, poses = sequence(12)
    tifffile.imwrite(d / "sequence.tif", np.stack([render(R, t, s[i], seed=500 + i)
                                                   for i, (R, t) in enumerate(poses)]))
    _write_clicks(d / "clicks.csv", clicks_for(*poses[0], seed=2))
    with open(d / "sequence_stage.csv", "w", newline="") as fh:
        fh.write("stage_z\n" + "".join(f"{v:.4f}\n" for v in s))
    return d, s, poses


def test_frames_load_from_a_folder_a_tiff_and_npy(recording, tmp_path):
    d, s, _ = recording
    cal = external.load_frames(d / "calibration")
    assert cal.shape == (len(S_CAL), 480, 640) and cal.dtype == np.uint16
    np.testing.assert_array_equal(cal[3], render(R_CAL, world_t(T_CAL_XY, S_CAL[3]), S_CAL[3], seed=103))
    seq = external.load_frames(d / "sequence.tif")
    assert seq.shape == (len(s), 480, 640) and seq.dtype == np.uint16
    np.save(tmp_path / "one.npy", seq[0])
    assert external.load_frames(tmp_path / "one.npy").shape == (1, 480, 640)
    z = external.load_stage_log(d / "stage.csv", len(cal))
    np.testing.assert_allclose(z, S_CAL, atol=1e-4)
    c = external.load_clicks(d / "clicks.csv", GEAR)
    assert len(c.names) == 8 and c.uv.shape == (8, 2)


def test_track_frames_cli_tracks_the_recording(recording, tmp_path):
    d, s, poses = recording
    out = tmp_path / "run"
    rc = main(["track-frames", "--estimator", "estimators.tracker:PaperTracker",
               "--options", '{"contour_params": {"threshold": "otsu", "boundary": "zero_crossing"}}',
               "--scenario", str(d / "lab.toml"), "--frames", str(d / "sequence.tif"),
               "--clicks", str(d / "clicks.csv"), "--stage-log", str(d / "sequence_stage.csv"),
               "--calibration-frames", str(d / "calibration"),
               "--calibration-stage", str(d / "stage.csv"),
               "--calibration-clicks", str(d / "cal_clicks.csv"), "--out", str(out)])
    assert rc == 0 and (out / "calibration.json").is_file()
    png = cv2.imread(str(out / "estimates.png"))
    assert png is not None and png.shape[0] > 300 and png.std() > 5     # a drawn figure
    r = harness.read_estimates(out / "estimates.csv")
    assert r.valid.all() and len(r.valid) == len(s)
    uv_true = np.array([project(np.zeros((1, 3)), R, t, MIC)[0] for R, t in poses])
    assert np.linalg.norm(r.uv - uv_true, axis=1).max() < 0.6
    assert np.sqrt(np.mean((r.stage_z - s) ** 2)) < 0.3


def test_bad_recordings_say_what_is_wrong(recording, tmp_path, capsys):
    d, s, _ = recording
    with open(tmp_path / "bad_clicks.csv", "w") as fh:
        fh.write("name,u,v\nno_such_corner,10,20\nt00_tip_a_top,1,2\nt00_tip_b_top,3,4\n"
                 "t01_tip_a_top,5,6\n")
    base = ["track-frames", "--estimator", "estimators.paper:GlobalDepthEstimator",
            "--scenario", str(d / "lab.toml"), "--frames", str(d / "sequence.tif"),
            "--out", str(tmp_path / "x")]
    assert main(base + ["--clicks", str(tmp_path / "bad_clicks.csv")]) == 2
    assert "clicks.name" in capsys.readouterr().err
    (tmp_path / "short.csv").write_text("stage_z\n0.0\n1.0\n")
    assert main(base + ["--clicks", str(d / "clicks.csv"), "--calibration-frames",
                        str(d / "calibration"), "--calibration-stage", str(tmp_path / "short.csv")]) == 2
    assert "stage_log" in capsys.readouterr().err
    assert main(base + ["--clicks", str(d / "clicks.csv"), "--calibration-frames",
                        str(d / "calibration")]) == 2
    assert "needs both" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()                 # nothing written on a refused run
    # the loaders' own errors
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "a.png"), np.zeros((10, 12), np.uint16))
    cv2.imwrite(str(mixed / "b.png"), np.zeros((11, 12), np.uint16))
    with pytest.raises(ConfigError, match="differs from the first"):
        external.load_frames(mixed)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no images"):
        external.load_frames(tmp_path / "empty")
    (tmp_path / "f.txt").write_text("1")
    with pytest.raises(ConfigError, match="unsupported suffix"):
        external.load_frames(tmp_path / "f.txt")
    with pytest.raises(ConfigError, match="no such file or folder"):
        external.load_frames(tmp_path / "nothing.tif")
    for text, match in (("name,x,v\na,1,2\n", "missing u"),
                        ("name,u,v\na,one,2\n", r"clicks\[0\]\.u"),
                        ("name,u,v\na,1,2\na,3,4\n", "more than once"),
                        ("name,u,v\n", "no clicks")):
        (tmp_path / "c.csv").write_text(text)
        with pytest.raises(ConfigError, match=match):
            external.load_clicks(tmp_path / "c.csv")
    with pytest.raises(ConfigError, match="camera"):
        external.track_frames("estimators.paper:GlobalDepthEstimator", np.zeros((2, 10, 10)), MIC,
                              GEAR, external.load_clicks(d / "clicks.csv"))
