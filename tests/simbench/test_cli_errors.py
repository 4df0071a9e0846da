"""The real CLI in a subprocess on bad input: one line, exit status 2, no traceback,
nothing already written lost; Ctrl-C: one line, status 130, no orphaned workers.

Each class of bad input the CLI must refuse runs ``python -m simbench.cli`` as a user
would, so that what reaches the terminal (stderr) and the exit status are what is
checked, not an exception inside the test's own process.
"""
import csv
import os
import pickle
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from estimators.synthetic import R_CAL, S_CAL, T_CAL_XY, clicks_for, render, sequence, world_t
from lab_recording import LAB_SCENARIO as LAB, write_clicks as _clicks_csv

pytest.importorskip("mitsuba")

TINY = ('name = "tiny"\nseed = 7\nframes = {frames}\n[camera]\nwidth = 40\nheight = 30\n'
        '[optics]\nmagnification = 8.0\n[render]\nspp = 4\ncamera_noise = false\n'
        '[stage]\nkind = "ramp"\nstart = -2.0\nend = 2.0\nduration_s = 4.0\n')


def cli(*args, timeout=300, **kw):
    """Run ``simbench ARGS`` in a fresh interpreter: (returncode, stdout, stderr)."""
    env = {**os.environ, "SIMBENCH_DEBUG": ""}
    r = subprocess.run([sys.executable, "-m", "simbench.cli", *map(str, args)], capture_output=True,
                       text=True, timeout=timeout, env=env, **kw)
    return r.returncode, r.stdout, r.stderr


def one_line_refusal(rc, err, *words):
    """Status 2, one line on stderr naming every word, no traceback, no pickle advice."""
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip() and "it/s" not in ln and "%|" not in ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "allow_pickle" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A recording of the synthetic scene: calibration scan (.npy + stage log), clicks, and
    the frames of a short sequence."""
    d = tmp_path_factory.mktemp("lab")
    (d / "lab.toml").write_text(LAB)
    np.save(d / "cal.npy", np.stack([render(R_CAL, world_t(T_CAL_XY, s), s, seed=100 + i)
                                     for i, s in enumerate(S_CAL)]))
    (d / "stage.csv").write_text("stage_z\n" + "".join(f"{s:.4f}\n" for s in S_CAL))
    s, poses = sequence(6)
    seq = np.stack([render(R, t, s[i], seed=500 + i) for i, (R, t) in enumerate(poses)])
    np.save(d / "seq.npy", seq)
    _clicks_csv(d / "clicks.csv", clicks_for(*poses[0], seed=2))
    return d, seq


def _bad_frames(d, seq, kind):
    """A frames path of the given kind of badness, written into d."""
    good = d / "seq.npy"
    p = d / f"bad_{kind}.npy"
    if kind == "truncated":
        b = good.read_bytes()
        p.write_bytes(b[: len(b) // 2])
    elif kind == "garbage":
        p.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "pickled":
        p.write_bytes(pickle.dumps(seq))
    elif kind == "object-array":
        np.save(p, np.array([seq[0], "x"], dtype=object), allow_pickle=True)
    elif kind == "complex":
        np.save(p, seq.astype(np.complex64))
    elif kind == "all-nan":
        np.save(p, np.full(seq.shape, np.nan, np.float32))
    elif kind == "not-a-tiff":
        p = d / "bad.tif"
        p.write_bytes(b"II*\x00 this is no TIFF " * 20)
    elif kind == "mixed-sizes":
        p = d / "mixed"
        p.mkdir(exist_ok=True)
        cv2.imwrite(str(p / "a.png"), seq[0])
        cv2.imwrite(str(p / "b.png"), seq[1][:-8])
    return p


@pytest.mark.parametrize("kind", ["truncated", "garbage", "pickled", "object-array", "complex",
                                  "all-nan", "not-a-tiff", "mixed-sizes"])
def test_bad_frame_files_are_refused_in_one_line(lab, kind):
    d, seq = lab
    path = _bad_frames(d, seq, kind)
    out = d / f"out_{kind}"
    rc, _, err = cli("track-frames", "--estimator", "estimators.paper:GlobalDepthEstimator",
                     "--scenario", d / "lab.toml", "--frames", path, "--clicks", d / "clicks.csv",
                     "--calibration-frames", d / "cal.npy", "--calibration-stage", d / "stage.csv",
                     "--out", out)
    one_line_refusal(rc, err, "frames", str(path.name))
    assert not out.exists()                       # refused before anything is written


def test_an_estimator_without_its_calibration_says_which_options_give_one(lab):
    d, _ = lab
    rc, _, err = cli("track-frames", "--estimator", "estimators.paper:GlobalDepthEstimator",
                     "--scenario", d / "lab.toml", "--frames", d / "seq.npy",
                     "--clicks", d / "clicks.csv", "--out", d / "out_nocal")
    one_line_refusal(rc, err, "--calibration-frames", "--calibration-stage", "GlobalDepthEstimator")


def test_one_nan_frame_is_an_invalid_frame_and_the_summary_counts_it(lab):
    """A dropped frame (all NaN) in a good stack: tracked, flagged invalid with its reason,
    and the summary line says how many frames were invalid and why."""
    d, seq = lab
    frames = seq.astype(np.float32)
    frames[2] = np.nan
    np.save(d / "one_nan.npy", frames)
    rc, out, err = cli("track-frames", "--estimator", "estimators.paper:GlobalDepthEstimator",
                       "--scenario", d / "lab.toml", "--frames", d / "one_nan.npy",
                       "--clicks", d / "clicks.csv", "--calibration-frames", d / "cal.npy",
                       "--calibration-stage", d / "stage.csv", "--out", d / "out_nan")
    assert rc == 0 and "Traceback" not in err, err
    assert "5 of 6 frames valid; 1 invalid: frame has no finite pixel" in out, out
    with open(d / "out_nan" / "estimates.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["valid"] for r in rows] == ["1", "1", "0", "1", "1", "1"]
    assert "no finite pixel" in rows[2]["reason"]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """A rendered 4-frame dataset and a good estimates.csv for it (from its ground truth)."""
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY.format(frames=4))
    rc, _, err = cli("render", d / "tiny.toml", "--out", d / "ds", "--no-noise-check", "--quiet")
    assert rc == 0, err
    from simbench.dataset import Dataset
    from simbench.harness import TrackResult, write_estimates
    gt = Dataset(d / "ds").ground_truth
    n = len(gt.stage_z)
    r = TrackResult(stage_z=gt.stage_z, uv=np.zeros((n, 2)), R=gt.R, t=gt.t,
                    feature_depth=np.zeros((n, 0)), valid=np.ones(n, bool), reason=[""] * n,
                    seconds=np.full(n, 1e-3), feature_names=[], calibration={})
    write_estimates(r, d / "good.csv")
    return d


@pytest.mark.parametrize("damage,words", [
    ("half-row", ["line 5", "half-written"]),
    ("duplicate", ["frames 1", "more than once", "lines 3-4"]),
    ("missing", ["frames 2", "missing"]),
])
def test_score_names_the_file_the_row_and_the_frames(tiny_dataset, damage, words):
    d = tiny_dataset
    lines = (d / "good.csv").read_text().splitlines(keepends=True)
    if damage == "half-row":
        lines[-1] = lines[-1][: len(lines[-1]) // 2]
    elif damage == "duplicate":
        lines[3] = lines[2]                    # frame 1 twice, frame 2 gone: duplicates first
    elif damage == "missing":
        del lines[3]
    bad = d / f"{damage}.csv"
    bad.write_text("".join(lines))
    rc, _, err = cli("score", "--estimates", bad, "--dataset", d / "ds", "--out", d / f"s_{damage}")
    one_line_refusal(rc, err, bad.name, *words)
    rc, out, err = cli("score", "--estimates", d / "good.csv", "--dataset", d / "ds",
                       "--out", d / "s_good")
    assert rc == 0 and "depth RMSE 0.0 um" in out, (out, err)


def test_a_scenario_file_reports_every_bad_value_at_once(tmp_path):
    (tmp_path / "bad.toml").write_text('name = "x"\nframes = "ten"\n[optics]\nmagnification = "fifty"\n'
                                       'na_objective = 7.0\n[camera]\nwidth = 64.5\n')
    rc, _, err = cli("render", tmp_path / "bad.toml", "--out", tmp_path / "ds")
    line = one_line_refusal(rc, err, "4 errors", "optics.magnification = 'fifty'", "number",
                            "frames = 'ten'", "optics.na_objective = 7.0", "camera.width = 64.5",
                            "integer")
    assert "not supported between" not in line
    assert not (tmp_path / "ds").exists()


def test_a_dataset_folder_of_another_scenario_is_kept_and_the_fields_named(tiny_dataset):
    d = tiny_dataset
    before = sorted(p.name for p in (d / "ds" / "frames").iterdir())
    rc, _, err = cli("render", d / "tiny.toml", "--out", d / "ds", "--seed", "8", "--frames", "5")
    one_line_refusal(rc, err, "another dataset", "scenario.seed: 7 -> 8", "scenario.frames: 4 -> 5")
    assert sorted(p.name for p in (d / "ds" / "frames").iterdir()) == before


def _children(pid):
    import psutil
    try:
        return [c for c in psutil.Process(pid).children(recursive=True) if c.is_running()]
    except psutil.NoSuchProcess:
        return []


@pytest.mark.slow
def test_ctrl_c_in_a_render_stops_in_one_line_ends_its_workers_and_resumes(tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C sends) after the first
    frame is on disk: exit 130, one line saying how many frames are done and that a rerun
    resumes, no traceback from the parent or its two worker processes, no worker left;
    the rerun renders only what is missing."""
    import psutil
    (tmp_path / "t.toml").write_text(TINY.format(frames=40))
    out = tmp_path / "ds"
    args = [sys.executable, "-m", "simbench.cli", "render", str(tmp_path / "t.toml"), "--out",
            str(out), "--workers", "2", "--no-noise-check", "--quiet"]
    # the command as a terminal starts it: SIGINT at its default. A shell without job
    # control starts background jobs with SIGINT ignored, and a Python started so never
    # raises KeyboardInterrupt (a CI run launched in the background ended 0 here)
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    while time.time() < deadline and p.poll() is None:
        if (out / "frames").is_dir() and len(list((out / "frames").glob("*.png"))) >= 1:
            break
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()
    workers = _children(p.pid)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "stopped after" in lines[0] and "of 40 frames" in lines[0] and "rerun" in lines[0]
    done = int(lines[0].split("stopped after ")[1].split()[0])
    time.sleep(1.0)
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    rc, stdout, err = cli("render", tmp_path / "t.toml", "--out", out, "--workers", "2",
                          "--no-noise-check", "--quiet")
    assert rc == 0, err
    from simbench.dataset import Dataset
    ds = Dataset(out)
    assert ds.is_complete and len(ds) == 40
    assert ds.manifest["extra"]["frames_rendered"] == 40 - done


def test_every_option_says_its_default_and_the_lists_say_what_they_list():
    from simbench.cli import build_parser
    import argparse
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sp in sub.choices.items():
        text = sp.format_help()
        for action in sp._actions:
            if not action.option_strings or action.dest == "help":
                continue
            assert action.help, (name, action.option_strings)
            if not action.required:
                assert "default" in sp._get_formatter()._get_help_string(action), \
                    (name, action.option_strings, action.help)
        assert "usage:" in text
    rc, out, _ = cli("--version")
    assert rc == 0 and out.startswith("simbench ")
    rc, out, _ = cli("presets")
    assert rc == 0 and out.splitlines()[0].startswith("bundled scenario presets")
    assert any(ln.startswith("calibration ") for ln in out.splitlines())
    rc, out, _ = cli("experiments")
    assert rc == 0 and out.splitlines()[0].startswith("named experiments")
