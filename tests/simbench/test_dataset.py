"""Dataset format: round trip, resume after a kill, checksums, refusals, atomicity."""
from __future__ import annotations

import csv
import json
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from scenes.camera import Camera, Microscope, Optics, project
from scenes.errors import ConfigError
from scenes.gear import build_gear
from scenes.geometry import euler_zyx_to_matrix
from simbench import dataset as dsmod
from simbench.dataset import (ChecksumError, Dataset, DatasetError, DatasetWriter, FrameTruth,
                              strip_ground_truth)

N = 3


@pytest.fixture(scope="module")
def model():
    return build_gear()


@pytest.fixture(scope="module")
def microscope():
    return Microscope(optics=Optics(magnification=40.0),
                      camera=Camera(width=32, height=24, bit_depth=12))


def manifest(seed=7, n=N, **scenario):
    sc = {"name": "unit", "trajectory": {"kind": "ramp", "dz_um": 0.5}, **scenario}
    return {"scenario": sc, "seed": seed, "n_frames": n, "software": {"simbench": "test"}}


def make_frame(i, model, microscope, rng_seed=0):
    rng = np.random.default_rng([rng_seed, i])
    R = euler_zyx_to_matrix(10.0 * i, 2.0, -1.0)
    t = np.array([0.3 * i, -0.2, 5.0 + i])
    stage_z = 0.5 * i
    focal_z = float(microscope.focal_plane_z(stage_z))
    uv = project(model.feature_points, R, t, microscope)
    depth = (model.feature_points @ R.T + t)[:, 2] - focal_z
    vis = rng.random(len(depth)) > 0.3
    truth = FrameTruth(index=i, time_s=0.1 * i, stage_z=stage_z, focal_z=focal_z, R=R, t=t,
                       feature_uv=uv, feature_depth=depth, feature_visible=vis)
    adu = rng.integers(0, microscope.camera.max_adu + 1, microscope.camera.shape, dtype=np.uint16)
    rad = rng.random(microscope.camera.shape).astype(np.float32)
    return truth, adu, rad


def temp_files(root: Path):
    return [p for p in root.rglob("*") if p.name.endswith(".tmp")]


def write_all(root, model, microscope, frames=range(N), keep_radiance=False, **kw):
    w = DatasetWriter(root, manifest(**kw), microscope, model, keep_radiance=keep_radiance)
    for i in frames:
        truth, adu, rad = make_frame(i, model, microscope)
        w.write_frame(truth, adu, rad if keep_radiance else None)
    return w


# ----------------------------------------------------------------------------- round trip

def test_round_trip(tmp_path, model, microscope):
    root = tmp_path / "ds"
    w = write_all(root, model, microscope, keep_radiance=True)
    assert w.valid_frames() == set(range(N))
    ds = w.finalize(noise={"read_noise_e": 6.0, "snr": 12.5}, extra={"note": "unit"})
    assert temp_files(root) == []
    assert not (root / dsmod.JOURNAL).exists()

    ds = Dataset(root)
    assert ds.n_frames == N and ds.is_complete and len(ds) == N
    assert ds.manifest["status"] == "complete"
    assert ds.manifest["noise"]["snr"] == 12.5 and ds.manifest["extra"] == {"note": "unit"}
    assert ds.manifest["scenario"] == manifest()["scenario"] and ds.seed == 7
    assert ds.microscope == microscope
    assert ds.model.feature_names == model.feature_names
    np.testing.assert_allclose(ds.model.feature_points, model.feature_points)
    assert len(ds.model.symmetries) == len(model.symmetries)

    gt = ds.ground_truth
    assert gt.R.shape == (N, 3, 3) and gt.t.shape == (N, 3)
    assert gt.feature_uv.shape == (N, len(model.feature_names), 2)
    assert gt.feature_visible.dtype == bool and gt.feature_names == model.feature_names
    for i, img in enumerate(ds.frames()):
        truth, adu, rad = make_frame(i, model, microscope)
        assert img.dtype == np.uint16 and img.shape == (24, 32)
        np.testing.assert_array_equal(img, adu)
        np.testing.assert_array_equal(ds.radiance(i), rad)
        # exact, not approximate: JSON floats and npz round-trip bit for bit
        np.testing.assert_array_equal(gt.R[i], truth.R)
        np.testing.assert_array_equal(gt.t[i], truth.t)
        np.testing.assert_array_equal(gt.feature_uv[i], truth.feature_uv)
        np.testing.assert_array_equal(gt.feature_depth[i], truth.feature_depth)
        np.testing.assert_array_equal(gt.feature_visible[i], truth.feature_visible)
        assert gt.focal_z[i] == truth.focal_z and gt.stage_z[i] == truth.stage_z
        ft = ds.frame_truth(i)
        np.testing.assert_array_equal(ft.feature_uv, truth.feature_uv)
    sl = ds.stage_log
    np.testing.assert_array_equal(sl.frame, np.arange(N))
    np.testing.assert_array_equal(sl.stage_z, gt.stage_z)
    np.testing.assert_array_equal(sl.time_s, gt.time_s)
    assert ds.verify() == []

    cam = json.loads((root / "camera.json").read_text())
    assert cam["derived"]["um_per_px"] == pytest.approx(microscope.um_per_px)
    assert cam["derived"]["K_px_per_um"] == microscope.K.tolist()
    assert cam["derived"]["principal_point_px"] == [15.5, 11.5]


def test_readable_without_the_package(tmp_path, model, microscope):
    """The documented plain reading: json + csv + any 16-bit PNG reader."""
    root = tmp_path / "ds"
    write_all(root, model, microscope).finalize(noise={})
    m = json.loads((root / "manifest.json").read_text())
    rec = m["frames"][1]
    img = cv2.imread(str(root / "frames" / "000001.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(img, make_frame(1, model, microscope)[1])
    import hashlib
    for rel, digest in rec["files"].items():
        assert hashlib.sha256((root / rel).read_bytes()).hexdigest() == digest
    gt = json.loads((root / "ground_truth" / "frames" / "000001.json").read_text())
    assert gt["features"]["names"] == model.feature_names
    assert len(gt["R"]) == 3 and len(gt["R"][0]) == 3
    with open(root / "stage_log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["frame"] for r in rows] == ["0", "1", "2"]
    assert float(rows[2]["stage_z_um"]) == 1.0


def test_frame_truth_dict_round_trip(model, microscope):
    truth = make_frame(2, model, microscope)[0]
    back = FrameTruth.from_dict(json.loads(json.dumps(truth.to_dict(model.feature_names))))
    for name in ("R", "t", "feature_uv", "feature_depth", "feature_visible"):
        np.testing.assert_array_equal(getattr(back, name), getattr(truth, name))
    assert (back.index, back.time_s, back.stage_z, back.focal_z) == \
        (truth.index, truth.time_s, truth.stage_z, truth.focal_z)


# ----------------------------------------------------------------------------- resume

def test_resume_after_writer_recreated(tmp_path, model, microscope):
    root = tmp_path / "ds"
    write_all(root, model, microscope, frames=[0, 2])
    w = DatasetWriter(root, manifest(), microscope, model)
    assert w.valid_frames() == {0, 2}
    assert w.missing_frames() == [1]
    with pytest.raises(DatasetError, match="missing or damaged: 1"):
        w.finalize(noise={})
    truth, adu, _ = make_frame(1, model, microscope)
    w.write_frame(truth, adu)
    w.finalize(noise={})
    ds = Dataset(root)
    assert ds.verify() == [] and len(ds.manifest["sessions"]) == 2


def test_valid_frames_from_disk_sees_a_record_this_writer_has_not_noted(tmp_path, model, microscope):
    """An interrupt can land after a frame's record reached the journal and before the
    writer noted it: the count a stopped render reports is read from disk, as the resume
    reads it (here another writer on the same folder stands in for the lost note)."""
    root = tmp_path / "ds"
    write_all(root, model, microscope, frames=[0])
    w = DatasetWriter(root, manifest(), microscope, model)
    other = DatasetWriter(root, manifest(), microscope, model)
    truth, adu, _ = make_frame(2, model, microscope)
    other.write_frame(truth, adu)
    assert w.valid_frames() == {0}                     # its own note, stale
    assert w.valid_frames(from_disk=True) == {0, 2}    # what a resume will reuse


_CHILD = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {testdir!r})
    from test_dataset import write_all, make_frame
    from scenes.camera import Camera, Microscope, Optics
    from scenes.gear import build_gear
    mic = Microscope(optics=Optics(magnification=40.0),
                     camera=Camera(width=32, height=24, bit_depth=12))
    w = write_all({root!r}, build_gear(), mic, frames=[0, 1], keep_radiance=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_resume_after_kill(tmp_path, model, microscope):
    """A real SIGKILL after two frames; a new writer finds them and completes the set."""
    root = tmp_path / "ds"
    code = _CHILD.format(testdir=str(Path(__file__).parent), root=str(root))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -9, proc.stderr
    with pytest.raises(DatasetError, match="incomplete"):
        Dataset(root)
    part = Dataset(root, allow_incomplete=True)
    assert part.indices == [0, 1] and part.verify() == []
    assert len(part.ground_truth) == 2
    with pytest.raises(DatasetError, match="stage_log"):
        part.stage_log

    w = DatasetWriter(root, manifest(), microscope, model, keep_radiance=True)
    assert w.valid_frames() == {0, 1}
    for i in w.missing_frames():
        truth, adu, rad = make_frame(i, model, microscope)
        w.write_frame(truth, adu, rad)
    ds = w.finalize(noise={"x": 1})
    assert ds.verify() == [] and ds.n_frames == N
    np.testing.assert_array_equal(ds.frame(0), make_frame(0, model, microscope)[1])


def test_damaged_journal_tail_is_ignored(tmp_path, model, microscope, caplog):
    """A crash in the middle of an append leaves a partial last line."""
    root = tmp_path / "ds"
    write_all(root, model, microscope, frames=[0, 1])
    journal = root / dsmod.JOURNAL
    lines = journal.read_bytes().splitlines(keepends=True)
    journal.write_bytes(lines[0] + lines[1][: len(lines[1]) // 2])
    with caplog.at_level(logging.WARNING, logger="simbench.dataset"):
        w = DatasetWriter(root, manifest(), microscope, model)
        assert w.valid_frames() == {0}
    assert "damaged" in caplog.text
    for i in (1, 2):
        truth, adu, _ = make_frame(i, model, microscope)
        w.write_frame(truth, adu)
    w.finalize(noise={})
    assert Dataset(root).verify() == []


def test_stale_temp_files_are_removed(tmp_path, model, microscope):
    root = tmp_path / "ds"
    write_all(root, model, microscope, frames=[0])
    (root / "frames" / ".000001.png.abc123.tmp").write_bytes(b"half a png")
    (root / ".manifest.json.xyz.tmp").write_text("{")
    DatasetWriter(root, manifest(), microscope, model)
    assert temp_files(root) == []


# ----------------------------------------------------------------------------- checksums

def test_corrupted_frame_detected(tmp_path, model, microscope, caplog):
    root = tmp_path / "ds"
    write_all(root, model, microscope).finalize(noise={})
    png = root / "frames" / "000001.png"
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0xFF
    png.write_bytes(bytes(data))

    ds = Dataset(root)
    np.testing.assert_array_equal(ds.frame(0), make_frame(0, model, microscope)[1])
    with pytest.raises(ChecksumError, match="000001.png"):
        ds.frame(1)
    assert ds.verify() == [1]
    with pytest.raises(ChecksumError):
        strip_ground_truth(root, tmp_path / "stripped")

    with caplog.at_level(logging.WARNING, logger="simbench.dataset"):
        w = DatasetWriter(root, manifest(), microscope, model)
        assert w.valid_frames() == {0, 2}
    assert "frame 1 is damaged" in caplog.text
    truth, adu, _ = make_frame(1, model, microscope)   # repair
    w.write_frame(truth, adu)
    assert json.loads((root / "manifest.json").read_text())["status"] == "rendering"
    w.finalize(noise={})
    assert Dataset(root).verify() == []


def test_deleted_ground_truth_file_is_missing(tmp_path, model, microscope):
    root = tmp_path / "ds"
    w = write_all(root, model, microscope)
    (root / "ground_truth" / "frames" / "000002.json").unlink()
    assert w.valid_frames() == {0, 1}


# ----------------------------------------------------------------------------- refusals

def test_other_dataset_in_same_dir_raises(tmp_path, model, microscope):
    root = tmp_path / "ds"
    write_all(root, model, microscope, frames=[0])
    before = (root / "manifest.json").read_bytes()
    with pytest.raises(DatasetError, match="another dataset.*scenario"):
        DatasetWriter(root, manifest(trajectory={"kind": "sine"}), microscope, model)
    with pytest.raises(DatasetError, match="seed = 7, not 8"):
        DatasetWriter(root, manifest(seed=8), microscope, model)
    with pytest.raises(DatasetError, match="n_frames"):
        DatasetWriter(root, manifest(n=5), microscope, model)
    other = Microscope(camera=Camera(width=32, height=24, bit_depth=12))
    with pytest.raises(DatasetError, match="another microscope"):
        DatasetWriter(root, manifest(), other, model)
    with pytest.raises(DatasetError, match="keep_radiance"):
        DatasetWriter(root, manifest(), microscope, model, keep_radiance=True)
    assert (root / "manifest.json").read_bytes() == before
    assert DatasetWriter(root, manifest(), microscope, model).valid_frames() == {0}


def test_non_dataset_directory_is_refused(tmp_path, model, microscope):
    root = tmp_path / "notes"
    root.mkdir()
    (root / "thesis.tex").write_text("precious")
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(root, manifest(), microscope, model)
    assert (root / "thesis.tex").read_text() == "precious"
    assert sorted(p.name for p in root.iterdir()) == ["thesis.tex"]


@pytest.mark.parametrize("bad, field", [
    ({"seed": 1, "n_frames": 3}, "manifest.scenario"),
    ({"scenario": {}, "seed": 1, "n_frames": 0}, "manifest.n_frames"),
    ({"scenario": {}, "seed": 1, "n_frames": 3, "status": "complete"}, "manifest.status"),
    ({"scenario": {"f": object()}, "seed": 1, "n_frames": 3}, "manifest.scenario"),
])
def test_bad_manifest_names_field(tmp_path, model, microscope, bad, field):
    with pytest.raises(ConfigError) as exc:
        DatasetWriter(tmp_path / "ds", bad, microscope, model)
    assert exc.value.field == field


@pytest.mark.parametrize("mutate, field", [
    (lambda a: a.astype(np.float32), "adu.dtype"),
    (lambda a: a.astype(np.uint8), "adu.dtype"),
    (lambda a: a.T.copy(), "adu.shape"),
    (lambda a: a[:-1], "adu.shape"),
    (lambda a: np.full_like(a, 4096), "adu"),
    (lambda a: a.tolist(), "adu"),
])
def test_bad_image_names_field(tmp_path, model, microscope, mutate, field):
    w = DatasetWriter(tmp_path / "ds", manifest(), microscope, model)
    truth, adu, _ = make_frame(0, model, microscope)
    with pytest.raises(ConfigError) as exc:
        w.write_frame(truth, mutate(adu))
    assert exc.value.field == field
    if field == "adu" and isinstance(mutate(adu), np.ndarray):
        assert "4095" in str(exc.value) and "bit_depth" in str(exc.value)
    assert w.valid_frames() == set()
    assert list((tmp_path / "ds" / "frames").iterdir()) == []


def test_bad_radiance_and_truth_name_field(tmp_path, model, microscope):
    w = DatasetWriter(tmp_path / "ds", manifest(), microscope, model, keep_radiance=True)
    truth, adu, rad = make_frame(0, model, microscope)
    cases = [((truth, adu, None), "radiance"),
             ((truth, adu, rad.astype(np.int32)), "radiance.dtype"),
             ((truth, adu, rad[:, :-1]), "radiance.shape"),
             ((truth, adu, np.full_like(rad, np.nan)), "radiance")]
    for args, field in cases:
        with pytest.raises(ConfigError) as exc:
            w.write_frame(*args)
        assert exc.value.field == field
    late = make_frame(0, model, microscope)[0]
    late.index = N
    with pytest.raises(ConfigError) as exc:
        w.write_frame(late, adu, rad)
    assert exc.value.field == "truth.index"
    few = FrameTruth(0, 0.0, 0.0, 0.0, np.eye(3), np.zeros(3), np.zeros((2, 2)), np.zeros(2),
                     np.ones(2, bool))
    with pytest.raises(ConfigError) as exc:
        w.write_frame(few, adu, rad)
    assert exc.value.field == "truth.feature_uv"
    with pytest.raises(ConfigError) as exc:
        FrameTruth(0, 0.0, 0.0, 0.0, np.eye(2), np.zeros(3), np.zeros((2, 2)), np.zeros(2),
                   np.ones(2, bool))
    assert exc.value.field == "truth.R"
    with pytest.raises(ConfigError) as exc:
        FrameTruth(0, float("nan"), 0.0, 0.0, np.eye(3), np.zeros(3), np.zeros((2, 2)),
                   np.zeros(2), np.ones(2, bool))
    assert exc.value.field == "truth.time_s"


# ----------------------------------------------------------------------------- atomicity

def test_manifest_never_half_written(tmp_path, model, microscope, monkeypatch):
    """A crash while the manifest is replaced keeps the old one whole, and no temp file."""
    root = tmp_path / "ds"
    w = write_all(root, model, microscope)
    before = (root / "manifest.json").read_bytes()
    real_replace = os.replace

    def crash(src, dst):
        if str(dst).endswith("manifest.json"):
            raise OSError("simulated power cut")
        return real_replace(src, dst)

    monkeypatch.setattr(dsmod.os, "replace", crash)
    with pytest.raises(OSError, match="power cut"):
        w.finalize(noise={})
    monkeypatch.undo()
    assert (root / "manifest.json").read_bytes() == before
    assert json.loads(before)["status"] == "rendering"
    assert temp_files(root) == []
    # the journal survived; a new writer finishes the job
    w2 = DatasetWriter(root, manifest(), microscope, model)
    assert w2.valid_frames() == set(range(N))
    w2.finalize(noise={})
    assert Dataset(root).is_complete and temp_files(root) == []


def test_atomic_write_failure_keeps_old_content(tmp_path, monkeypatch):
    p = tmp_path / "f.bin"
    dsmod.atomic_write_bytes(p, b"old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(dsmod.os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        dsmod.atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["f.bin"]


# ----------------------------------------------------------------------------- reader errors, strip

def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        Dataset(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="not a dataset"):
        Dataset(tmp_path)
    (tmp_path / "manifest.json").write_text('{"hello": 1}')
    with pytest.raises(DatasetError, match="not a dataset"):
        Dataset(tmp_path)


def test_strip_ground_truth(tmp_path, model, microscope):
    root = tmp_path / "ds"
    write_all(root, model, microscope, keep_radiance=True).finalize(noise={"n": 1})
    out = strip_ground_truth(root, tmp_path / "blind")
    assert not (tmp_path / "blind" / "ground_truth").exists()
    assert out.has_ground_truth is False and Dataset(root).has_ground_truth
    with pytest.raises(DatasetError, match="no ground truth"):
        out.ground_truth
    with pytest.raises(DatasetError, match="no ground truth"):
        out.frame_truth(0)
    assert out.scenario is None
    assert out.manifest["scenario_sha256"] == dsmod.scenario_sha256(manifest()["scenario"])
    text = (tmp_path / "blind" / "manifest.json").read_text()
    assert "ground_truth/" not in text and "ramp" not in text
    assert out.verify() == []
    np.testing.assert_array_equal(out.frame(2), make_frame(2, model, microscope)[1])
    np.testing.assert_array_equal(out.radiance(1), make_frame(1, model, microscope)[2])
    np.testing.assert_array_equal(out.stage_log.stage_z, Dataset(root).ground_truth.stage_z)
    assert out.model.feature_names == model.feature_names
    with pytest.raises(DatasetError, match="not an empty directory"):
        strip_ground_truth(root, tmp_path / "blind")
    with pytest.raises(DatasetError, match="stripped"):
        DatasetWriter(tmp_path / "blind", manifest(), microscope, model, keep_radiance=True)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
