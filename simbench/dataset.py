"""The dataset format on disk: writer (resumable, atomic) and reader.

A dataset is a directory laid out like the BOP toolkit's, split into what an
estimator may read and the ground truth kept apart::

    DIR/
      manifest.json              provenance, status, per-frame checksums
      checksums.jsonl            append-only checksum journal (while rendering)
      camera.json                Microscope.to_dict() + derived K, um_per_px, ...
      model/model.ply            ObjectModel.save()
      model/model_info.json
      frames/000000.png          16-bit grayscale PNG of the camera's DN
      radiance/000000.npy        optional float32 radiance before the camera
      stage_log.csv              frame,time_s,stage_z_um (written at finalize)
      ground_truth/frames/000000.json
      ground_truth/scene_gt.json       consolidated at finalize
      ground_truth/features_gt.npz     consolidated at finalize

The full description, with units and conventions and how to read a dataset
without this package, is ``docs/dataset-format.md``.

Crash safety. Every file is written to a temporary file in its own directory,
flushed, fsync'ed and moved into place with :func:`os.replace`, so a reader
sees either the old file or the new one, never half of one. A frame counts as
written once its checksum record is in the journal; the record is appended
after the frame's files are in place. On resume the writer rehashes every
recorded frame: a frame whose files are missing or do not match their record
is reported and rendered again, never used.

Why a journal: rewriting the manifest with every frame costs O(n) per frame
(O(n^2) for the dataset); appending one line costs O(1). :meth:`finalize`
merges the journal into ``manifest.json`` and removes it.
"""
from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from scenes.camera import Microscope
from scenes.errors import ConfigError, require
from scenes.model import ObjectModel, load_model

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "DatasetError", "ChecksumError", "FrameTruth",
           "StageLog", "GroundTruth", "DatasetWriter", "Dataset", "strip_ground_truth",
           "frame_paths", "sha256_file", "scenario_sha256", "atomic_write_bytes",
           "field_differences"]

log = logging.getLogger(__name__)

FORMAT_NAME = "microgear-bench-dataset"
FORMAT_VERSION = 1

MANIFEST = "manifest.json"
JOURNAL = "checksums.jsonl"
CAMERA = "camera.json"
MODEL_DIR = "model"
FRAMES_DIR = "frames"
RADIANCE_DIR = "radiance"
GT_DIR = "ground_truth"
STAGE_LOG = "stage_log.csv"
SCENE_GT = f"{GT_DIR}/scene_gt.json"
FEATURES_GT = f"{GT_DIR}/features_gt.npz"
INDEX_DIGITS = 6
MAX_FRAMES = 10 ** INDEX_DIGITS

#: Manifest keys the writer owns; a caller's manifest may not set them.
RESERVED_KEYS = ("format", "format_version", "status", "keep_radiance", "frames", "files",
                 "noise", "extra", "ground_truth", "sessions", "created_utc", "finalized_utc",
                 "feature_names", "image_shape", "bit_depth")
STATUS_RENDERING = "rendering"
STATUS_COMPLETE = "complete"


class DatasetError(RuntimeError):
    """The directory is not a (usable) dataset, or does not match the request."""


class ChecksumError(DatasetError):
    """A file's sha256 does not match the manifest's record."""


# --------------------------------------------------------------------------- helpers

def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


_UMASK: int | None = None


def _file_mode() -> int:
    """Permissions a plain ``open(..., 'w')`` would give (mkstemp gives 0600)."""
    global _UMASK
    if _UMASK is None:
        _UMASK = os.umask(0o022)
        os.umask(_UMASK)
    return 0o666 & ~_UMASK


def _dir_mode() -> int:
    """Permissions a plain ``mkdir`` would give (mkdtemp gives 0700)."""
    _file_mode()
    return 0o777 & ~_UMASK


def _is_temp_name(name: str) -> bool:
    return name.startswith(".") and name.endswith(".tmp")


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically.

    The bytes go to a temporary file ``.<name>.<random>.tmp`` in the same
    directory, are flushed and fsync'ed, then :func:`os.replace` moves the file
    over ``path``. On any failure the temporary file is removed and ``path``
    keeps its previous content.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _file_mode())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _dumps(obj, indent: int | None = 1) -> str:
    return json.dumps(obj, indent=indent, default=_json_default, allow_nan=False)


def _atomic_write_json(path: Path, obj, indent: int | None = 1) -> bytes:
    data = (_dumps(obj, indent) + "\n").encode()
    atomic_write_bytes(path, data)
    return data


def _normalise(value, name: str):
    """JSON round trip (tuples -> lists, numpy -> Python); ConfigError if impossible."""
    try:
        return json.loads(_dumps(value, None))
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, type(value).__name__, f"must be JSON serialisable: {exc}") from exc


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def scenario_sha256(scenario) -> str:
    """sha256 of a scenario's canonical JSON (sorted keys, no spaces).

    A stripped dataset keeps this instead of the scenario, so it can be
    matched back to the scenario that made it.
    """
    canon = json.dumps(_normalise(scenario, "scenario"), sort_keys=True, separators=(",", ":"),
                       allow_nan=False)
    return sha256_bytes(canon.encode())


def field_differences(old, new, prefix: str = "", limit: int = 6) -> list[str]:
    """Dotted names of the fields where ``old`` and ``new`` differ, as ``name: old -> new``.

    At most ``limit`` entries, then ``... (N more)``; a field present on one
    side only shows as ``absent``.
    """
    out: list[str] = []

    def walk(a, b, name):
        if isinstance(a, dict) or isinstance(b, dict):
            a = a if isinstance(a, dict) else ({} if a in (None, _ABSENT) else {"": a})
            b = b if isinstance(b, dict) else ({} if b in (None, _ABSENT) else {"": b})
            for k in sorted(set(a) | set(b), key=str):
                walk(a.get(k, _ABSENT), b.get(k, _ABSENT), f"{name}.{k}" if name else str(k))
        elif a != b:
            show = lambda v: "absent" if v is _ABSENT else json.dumps(v, default=str)[:40]
            out.append(f"{name}: {show(a)} -> {show(b)}")

    walk(old, new, prefix)
    return out[:limit] + ([f"... ({len(out) - limit} more)"] if len(out) > limit else [])


_ABSENT = object()


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def frame_paths(index: int, radiance: bool = False) -> dict[str, str]:
    """Paths (relative to the dataset root, '/' separated) of one frame's files.

    Keys: ``"image"``, ``"ground_truth"`` and, if ``radiance``, ``"radiance"``.
    """
    stem = f"{index:0{INDEX_DIGITS}d}"
    out = {"image": f"{FRAMES_DIR}/{stem}.png", "ground_truth": f"{GT_DIR}/frames/{stem}.json"}
    if radiance:
        out["radiance"] = f"{RADIANCE_DIR}/{stem}.npy"
    return out


def _ranges(indices) -> str:
    """'0-3, 7, 9-10' for a sorted list of ints."""
    idx = sorted(indices)
    parts, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            parts.append(str(start) if start == i else f"{start}-{i}")
            start = None
    return ", ".join(parts)


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{what} {path} cannot be read as JSON: {exc}") from exc


def _read_journal(path: Path) -> dict[int, dict]:
    """Frame records from the append-only journal; later lines override earlier ones.

    A line that does not parse (a crash in the middle of an append leaves at
    most one such line, the last) is skipped with a warning: its frame then
    counts as not written.
    """
    records: dict[int, dict] = {}
    if not path.is_file():
        return records
    for k, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            idx = int(rec["index"])
            files = rec["files"]
            if not isinstance(files, dict):
                raise ValueError("files is not an object")
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("%s line %d is damaged (%s); ignoring it", path, k + 1, exc)
            continue
        records[idx] = {"index": idx, "files": dict(files)}
    return records


def _records(root: Path, manifest: dict) -> dict[int, dict]:
    """Frame records: the manifest's ``frames`` list, overridden by the journal."""
    recs = {int(r["index"]): {"index": int(r["index"]), "files": dict(r["files"])}
            for r in manifest.get("frames", [])}
    recs.update(_read_journal(root / JOURNAL))
    return recs


def _camera_dict(microscope: Microscope) -> dict:
    d = microscope.to_dict()
    cu, cv = microscope.camera.center
    d["derived"] = {
        "um_per_px": microscope.um_per_px,
        "K_px_per_um": microscope.K.tolist(),
        "principal_point_px": [cu, cv],
        "image_shape": list(microscope.camera.shape),
        "max_adu": microscope.camera.max_adu,
        "axial_scale": microscope.optics.axial_scale,
        "field_of_view_um": list(microscope.field_of_view_um),
    }
    return _normalise(d, "microscope")


def _check_frame_record(root: Path, rec: dict) -> str | None:
    """None if every file of a record exists with the recorded sha256, else why not."""
    for rel, digest in rec["files"].items():
        p = root / rel
        if not p.is_file():
            return f"{rel} is missing"
        got = sha256_file(p)
        if got != digest:
            return f"{rel} has sha256 {got[:12]}..., manifest records {digest[:12]}..."
    return None


# --------------------------------------------------------------------------- truth

@dataclass
class FrameTruth:
    """Exact ground truth of one frame.

    Attributes
    ----------
    index : int
        Frame number, 0-based.
    time_s : float
        Time of the frame since the start of the sequence (s).
    stage_z : float
        Stage position along the optical axis (um), as its controller logs it.
    focal_z : float
        World z of the focal plane inside the medium (um); see
        :meth:`scenes.camera.Microscope.focal_plane_z`.
    R : (3, 3) ndarray
        Model-to-world rotation.
    t : (3,) ndarray
        Model origin in world coordinates (um).
    feature_uv : (F, 2) ndarray
        Pixel coordinates (u, v) = (col, row) of the model's feature points,
        in model order.
    feature_depth : (F,) ndarray
        World z of each feature minus ``focal_z`` (um); positive is farther
        from the objective than the focal plane.
    feature_visible : (F,) ndarray of bool
        Whether the renderer deems each feature observable.
    stage_log_z : float or None
        What the stage log records for this frame where it is not the true
        ``stage_z`` (a scenario's stage faults: the commanded position of a
        stage that errs); None: the log records ``stage_z``.
    """

    index: int
    time_s: float
    stage_z: float
    focal_z: float
    R: np.ndarray
    t: np.ndarray
    feature_uv: np.ndarray
    feature_depth: np.ndarray
    feature_visible: np.ndarray
    stage_log_z: float | None = None

    def __post_init__(self):
        f = "truth"
        require(isinstance(self.index, (int, np.integer)) and not isinstance(self.index, bool)
                and 0 <= self.index < MAX_FRAMES, f"{f}.index", self.index,
                f"must be an integer in [0, {MAX_FRAMES})")
        self.index = int(self.index)
        for name in ("time_s", "stage_z", "focal_z"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ConfigError(f"{f}.{name}", v, "must be a number") from None
            require(np.isfinite(v), f"{f}.{name}", v, "must be finite")
            setattr(self, name, v)
        self.R = self._array("R", self.R, (3, 3))
        self.t = self._array("t", self.t, (3,))
        self.feature_uv = self._array("feature_uv", self.feature_uv, (None, 2))
        n = self.feature_uv.shape[0]
        self.feature_depth = self._array("feature_depth", self.feature_depth, (n,))
        vis = np.asarray(self.feature_visible)
        require(vis.shape == (n,), f"{f}.feature_visible", vis.shape,
                f"must have shape ({n},), one flag per feature")
        require(vis.dtype == bool or (vis.size == 0) or np.isin(vis, (0, 1)).all(),
                f"{f}.feature_visible", vis.dtype, "must be booleans")
        self.feature_visible = vis.astype(bool)
        if self.stage_log_z is not None:
            try:
                self.stage_log_z = float(self.stage_log_z)
            except (TypeError, ValueError):
                raise ConfigError(f"{f}.stage_log_z", self.stage_log_z, "must be a number") from None
            require(np.isfinite(self.stage_log_z), f"{f}.stage_log_z", self.stage_log_z, "must be finite")

    @staticmethod
    def _array(name, value, shape):
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"truth.{name}", value, "must be numeric") from None
        ok = a.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, a.shape))
        want = "(" + ", ".join("F" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        require(ok, f"truth.{name}", a.shape, f"must have shape {want}")
        require(bool(np.isfinite(a).all()), f"truth.{name}", "non-finite values", "must be finite")
        return a

    @property
    def n_features(self) -> int:
        return int(self.feature_uv.shape[0])

    def to_dict(self, feature_names: list[str] | None = None) -> dict:
        """The per-frame ground-truth JSON object (see docs/dataset-format.md)."""
        feats = {}
        if feature_names is not None:
            require(len(feature_names) == self.n_features, "feature_names", len(feature_names),
                    f"must name the {self.n_features} features")
            feats["names"] = list(feature_names)
        feats.update({"u": self.feature_uv[:, 0].tolist(), "v": self.feature_uv[:, 1].tolist(),
                      "depth": self.feature_depth.tolist(),
                      "visible": [bool(x) for x in self.feature_visible]})
        out = {"index": self.index, "time_s": self.time_s, "stage_z": self.stage_z,
               "focal_z": self.focal_z, "R": self.R.tolist(), "t": self.t.tolist(),
               "features": feats}
        if self.stage_log_z is not None:
            out["stage_log_z"] = self.stage_log_z
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "FrameTruth":
        """Inverse of :meth:`to_dict` (the ``names`` entry, if any, is not kept)."""
        try:
            feats = d["features"]
            uv = np.stack([np.asarray(feats["u"], float), np.asarray(feats["v"], float)], axis=-1)
            return cls(index=d["index"], time_s=d["time_s"], stage_z=d["stage_z"],
                       focal_z=d["focal_z"], R=d["R"], t=d["t"], feature_uv=uv.reshape(-1, 2),
                       feature_depth=feats["depth"],
                       feature_visible=np.asarray(feats["visible"], dtype=bool),
                       stage_log_z=d.get("stage_log_z"))
        except KeyError as exc:
            raise ConfigError("truth", f"missing key {exc.args[0]!r}",
                              "not a frame ground-truth object") from None


@dataclass(frozen=True)
class StageLog:
    """The stage controller's log: one row per frame.

    Attributes
    ----------
    frame : (n,) ndarray of int
    time_s : (n,) ndarray
        Seconds since the start of the sequence.
    stage_z : (n,) ndarray
        Stage position along the optical axis (um).
    """

    frame: np.ndarray
    time_s: np.ndarray
    stage_z: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)


@dataclass(frozen=True)
class GroundTruth:
    """All frames' ground truth as arrays (n frames, F features).

    Attributes
    ----------
    index : (n,) ndarray of int
        Frame numbers (0..n_frames-1 for a complete dataset).
    time_s, stage_z, focal_z : (n,) ndarray
    R : (n, 3, 3) ndarray
    t : (n, 3) ndarray
    feature_uv : (n, F, 2) ndarray
    feature_depth : (n, F) ndarray
    feature_visible : (n, F) ndarray of bool
    feature_names : list of str
    """

    index: np.ndarray
    time_s: np.ndarray
    stage_z: np.ndarray
    focal_z: np.ndarray
    R: np.ndarray
    t: np.ndarray
    feature_uv: np.ndarray
    feature_depth: np.ndarray
    feature_visible: np.ndarray
    feature_names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.index)

    def frame(self, k: int) -> FrameTruth:
        """Row ``k`` (not frame number k for a partial dataset) as a :class:`FrameTruth`."""
        return FrameTruth(index=int(self.index[k]), time_s=self.time_s[k], stage_z=self.stage_z[k],
                          focal_z=self.focal_z[k], R=self.R[k], t=self.t[k],
                          feature_uv=self.feature_uv[k], feature_depth=self.feature_depth[k],
                          feature_visible=self.feature_visible[k])

    @classmethod
    def from_frames(cls, truths: list[FrameTruth], feature_names: list[str]) -> "GroundTruth":
        F = len(feature_names)
        def stack(attr, shape, dtype=float):
            if not truths:
                return np.zeros((0,) + shape, dtype=dtype)
            return np.stack([np.asarray(getattr(x, attr), dtype=dtype) for x in truths])
        return cls(index=np.array([x.index for x in truths], dtype=np.int64),
                   time_s=np.array([x.time_s for x in truths], dtype=float),
                   stage_z=np.array([x.stage_z for x in truths], dtype=float),
                   focal_z=np.array([x.focal_z for x in truths], dtype=float),
                   R=stack("R", (3, 3)), t=stack("t", (3,)),
                   feature_uv=stack("feature_uv", (F, 2)),
                   feature_depth=stack("feature_depth", (F,)),
                   feature_visible=stack("feature_visible", (F,), bool),
                   feature_names=list(feature_names))


# --------------------------------------------------------------------------- writer

class DatasetWriter:
    """Create a dataset directory, or resume one, and write frames into it.

    Parameters
    ----------
    root : path
        Dataset directory. Created if absent. If it holds a manifest, the
        writer resumes it, provided its ``scenario``, ``seed`` and ``n_frames``
        equal the given ones (else :class:`DatasetError`: another dataset is
        never overwritten). A non-empty directory without a manifest is
        refused too.
    manifest : dict
        The caller's provenance, JSON-serialisable: must hold ``"scenario"``
        (the resolved scenario, a dict), ``"seed"`` and ``"n_frames"`` (int
        >= 1); ``"software"`` (a dict of versions) is recommended. Keys in
        :data:`RESERVED_KEYS` belong to the writer.
    microscope : scenes.camera.Microscope
    model : scenes.model.ObjectModel
    keep_radiance : bool
        Also store each frame's float32 radiance (``radiance/NNNNNN.npy``).

    Notes
    -----
    One process writes a dataset; :meth:`write_frame` is not meant to be
    called from several processes at once. Stale temporary files of a
    crashed run are removed when the writer opens the directory.
    """

    def __init__(self, root: str | Path, manifest: dict, microscope: Microscope,
                 model: ObjectModel, keep_radiance: bool = False):
        require(isinstance(manifest, dict), "manifest", type(manifest).__name__, "must be a dict")
        require(isinstance(microscope, Microscope), "microscope", type(microscope).__name__,
                "must be a scenes.camera.Microscope")
        require(isinstance(model, ObjectModel), "model", type(model).__name__,
                "must be a scenes.model.ObjectModel")
        for key in ("scenario", "seed", "n_frames"):
            require(key in manifest, f"manifest.{key}", "missing", "the caller's manifest must set it")
        bad = [k for k in manifest if k in RESERVED_KEYS]
        require(not bad, f"manifest.{bad[0] if bad else ''}", manifest.get(bad[0]) if bad else None,
                "is set by the dataset writer, not by the caller")
        require(isinstance(manifest["scenario"], dict), "manifest.scenario",
                type(manifest["scenario"]).__name__, "must be a dict (the resolved scenario)")
        n = manifest["n_frames"]
        require(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 1 <= n <= MAX_FRAMES,
                "manifest.n_frames", n, f"must be an integer in [1, {MAX_FRAMES}]")
        self.root = Path(root)
        self.microscope = microscope
        self.model = model
        self.keep_radiance = bool(keep_radiance)
        self.n_frames = int(n)
        given = {k: _normalise(v, f"manifest.{k}") for k, v in manifest.items()}
        self._camera = _camera_dict(microscope)
        self._journal_tail_checked = False  # once per writer: later appends end in a newline

        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"dataset root {self.root} exists and is not a directory")
        self.root.mkdir(parents=True, exist_ok=True)
        mpath = self.root / MANIFEST
        if mpath.is_file():
            self.manifest = self._open_existing(given)
        else:
            others = [p.name for p in self.root.iterdir() if not _is_temp_name(p.name)]
            if others:
                raise DatasetError(
                    f"{self.root} is not empty and holds no {MANIFEST} (found {sorted(others)[:5]}): "
                    "refusing to write a dataset over it; choose an empty or new directory")
            self.manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                             "status": STATUS_RENDERING, "created_utc": _utc_now(), **given,
                             "keep_radiance": self.keep_radiance,
                             "image_shape": list(microscope.camera.shape),
                             "bit_depth": microscope.camera.bit_depth,
                             "feature_names": list(model.feature_names),
                             "ground_truth": "present", "sessions": [], "frames": []}
        self._check_static_files()  # before touching anything of an existing dataset
        self.manifest["sessions"] = list(self.manifest.get("sessions", [])) + [
            {"started_utc": _utc_now(), "software": given.get("software")}]
        self._write_manifest()
        self._clean_temp_files()
        self._write_static_files()
        for d in (FRAMES_DIR, f"{GT_DIR}/frames") + ((RADIANCE_DIR,) if self.keep_radiance else ()):
            (self.root / d).mkdir(parents=True, exist_ok=True)
        self._records = _records(self.root, self.manifest)

    # -- opening -------------------------------------------------------------
    def _open_existing(self, given: dict) -> dict:
        old = _read_json(self.root / MANIFEST, "manifest")
        if not isinstance(old, dict) or old.get("format") != FORMAT_NAME:
            raise DatasetError(f"{self.root / MANIFEST} is not a {FORMAT_NAME} manifest: "
                               "refusing to write over it")
        if old.get("ground_truth") == "stripped":
            raise DatasetError(f"{self.root} is a stripped copy (no ground truth): it cannot be "
                               "resumed; resume the original dataset")
        if int(old.get("format_version", -1)) != FORMAT_VERSION:
            raise DatasetError(f"{self.root} has format version {old.get('format_version')!r}; "
                               f"this writer resumes version {FORMAT_VERSION} only")
        for key in ("scenario", "seed", "n_frames", "renderer"):
            if key not in given or old.get(key) == given[key]:
                continue
            if isinstance(given[key], dict):
                diff = field_differences(old.get(key), given[key], key)
                what = f"{key} differs in {', '.join(diff)}"
            else:
                what = f"{key} = {old.get(key)!r}, not {given[key]!r}"
            raise DatasetError(
                f"{self.root} already holds another dataset ({what}): refusing to overwrite it; "
                "use a new directory, or delete that one yourself")
        if bool(old.get("keep_radiance")) != self.keep_radiance:
            raise DatasetError(f"{self.root} was started with keep_radiance="
                               f"{bool(old.get('keep_radiance'))}; resume it with the same setting")
        if old.get("feature_names") != list(self.model.feature_names):
            raise DatasetError(f"{self.root} was written for a model with other feature names")
        for key, v in given.items():  # provenance of the latest session (e.g. software)
            old[key] = v
        return old

    def _check_static_files(self) -> None:
        """Refuse a camera or model that differs from the one already on disk."""
        cpath = self.root / CAMERA
        if cpath.is_file() and _read_json(cpath, "camera file") != self._camera:
            raise DatasetError(f"{cpath} describes another microscope than the one given: "
                               "refusing to mix microscopes in one dataset")
        mdir = self.root / MODEL_DIR
        if mdir.exists():
            info = mdir / "model_info.json"
            if not (info.is_file() and (mdir / "model.ply").is_file()):
                raise DatasetError(f"{mdir} is incomplete (needs model.ply and model_info.json)")
            pts = _read_json(info, "model info").get("features", {})
            same = (list(pts) == list(self.model.feature_names) and
                    np.allclose(np.array(list(pts.values()), float).reshape(-1, 3),
                                self.model.feature_points, rtol=0, atol=1e-9))
            if not same:
                raise DatasetError(f"{info} holds other feature points than the model given")

    def _write_static_files(self) -> None:
        """Write camera.json and model/ where absent (the model through a temp dir)."""
        cpath = self.root / CAMERA
        if not cpath.is_file():
            _atomic_write_json(cpath, self._camera)
        mdir = self.root / MODEL_DIR
        if not mdir.exists():
            tmp = Path(tempfile.mkdtemp(prefix=f".{MODEL_DIR}.", suffix=".tmp", dir=self.root))
            try:
                self.model.save(tmp)
                os.chmod(tmp, _dir_mode())
                for p in tmp.iterdir():
                    with open(p, "rb") as f:
                        os.fsync(f.fileno())
                os.replace(tmp, mdir)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise

    def _clean_temp_files(self) -> None:
        for d in (self.root, self.root / FRAMES_DIR, self.root / RADIANCE_DIR,
                  self.root / GT_DIR, self.root / GT_DIR / "frames", self.root / MODEL_DIR):
            if not d.is_dir():
                continue
            for p in d.iterdir():
                if _is_temp_name(p.name):
                    log.info("removing stale temporary %s", p)
                    if p.is_dir():
                        shutil.rmtree(p, ignore_errors=True)
                    else:
                        p.unlink(missing_ok=True)

    # -- state ---------------------------------------------------------------
    @property
    def feature_names(self) -> list[str]:
        return list(self.model.feature_names)

    def _write_manifest(self) -> None:
        _atomic_write_json(self.root / MANIFEST, self.manifest)

    def _append_journal(self, rec: dict) -> None:
        path = self.root / JOURNAL
        line = (_dumps(rec, None) + "\n").encode()
        with open(path, "ab") as f:
            if not self._journal_tail_checked and f.tell() > 0:
                with open(path, "rb") as r:  # a crash mid-append leaves no newline
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":
                        line = b"\n" + line
            try:
                f.write(line)
                f.flush()
                os.fsync(f.fileno())
            except BaseException:
                self._journal_tail_checked = False  # the tail may now be a partial line
                raise
            self._journal_tail_checked = True

    def valid_frames(self, from_disk: bool = False) -> set[int]:
        """Frames whose every file exists and matches its recorded sha256.

        A recorded frame that fails the check is logged (warning) and left out,
        so the caller renders it again. Frames whose files exist but that have
        no record (a crash before the record was appended) are left out
        silently. ``from_disk``: read the records from the manifest and the
        journal again first, as a resume will (an interrupt can land after a
        record reached the journal and before this writer noted it).
        """
        if from_disk:
            self._records = _records(self.root, self.manifest)
        valid = set()
        for idx, rec in sorted(self._records.items()):
            if not 0 <= idx < self.n_frames:
                log.warning("%s: record of frame %d is outside 0..%d; ignoring it",
                            self.root, idx, self.n_frames - 1)
                continue
            want = set(frame_paths(idx, self.keep_radiance).values())
            if set(rec["files"]) != want:
                log.warning("%s: frame %d is recorded with files %s, expected %s; rendering it again",
                            self.root, idx, sorted(rec["files"]), sorted(want))
                continue
            why = _check_frame_record(self.root, rec)
            if why is None:
                valid.add(idx)
            else:
                log.warning("%s: frame %d is damaged (%s); it will be rendered again",
                            self.root, idx, why)
        return valid

    def missing_frames(self) -> list[int]:
        """Sorted frame numbers still to be written (or rewritten)."""
        return sorted(set(range(self.n_frames)) - self.valid_frames())

    # -- writing -------------------------------------------------------------
    def _check_adu(self, adu) -> np.ndarray:
        cam = self.microscope.camera
        require(isinstance(adu, np.ndarray), "adu", type(adu).__name__, "must be a numpy array")
        require(adu.dtype == np.uint16, "adu.dtype", str(adu.dtype),
                "must be uint16 (the camera's digital numbers)")
        require(adu.shape == cam.shape, "adu.shape", adu.shape,
                f"must be (height, width) = {cam.shape} of the camera")
        m = int(adu.max()) if adu.size else 0
        require(m <= cam.max_adu, "adu", f"max {m}",
                f"exceeds 2**bit_depth - 1 = {cam.max_adu} (camera.bit_depth = {cam.bit_depth})")
        return np.ascontiguousarray(adu)

    def _check_radiance(self, radiance) -> np.ndarray | None:
        if not self.keep_radiance:
            return None
        require(radiance is not None, "radiance", None,
                "is required: this dataset keeps radiance (keep_radiance=True)")
        require(isinstance(radiance, np.ndarray), "radiance", type(radiance).__name__,
                "must be a numpy array")
        require(np.issubdtype(radiance.dtype, np.floating), "radiance.dtype", str(radiance.dtype),
                "must be a floating type (stored as float32)")
        require(radiance.shape == self.microscope.camera.shape, "radiance.shape", radiance.shape,
                f"must be (height, width) = {self.microscope.camera.shape} of the camera")
        r = np.ascontiguousarray(radiance, dtype=np.float32)
        require(bool(np.isfinite(r).all()), "radiance", "non-finite values", "must be finite")
        return r

    def write_frame(self, truth: FrameTruth, adu: np.ndarray,
                    radiance: np.ndarray | None = None) -> None:
        """Write one frame: image, optional radiance, ground truth, then its record.

        Parameters
        ----------
        truth : FrameTruth
            Its ``index`` says which frame this is; may overwrite an earlier
            version of the frame.
        adu : (H, W) ndarray of uint16
            Camera digital numbers, each <= 2**bit_depth - 1.
        radiance : (H, W) float ndarray, optional
            Radiance before the camera model; required if the dataset keeps
            radiance, ignored otherwise.

        Raises
        ------
        ConfigError
            Naming the field (``truth.index``, ``adu.dtype``, ``adu.shape``,
            ``adu``, ``radiance...``, ``truth.feature_uv``) and the value.
        """
        require(isinstance(truth, FrameTruth), "truth", type(truth).__name__,
                "must be a FrameTruth")
        require(truth.index < self.n_frames, "truth.index", truth.index,
                f"must be in [0, n_frames = {self.n_frames})")
        F = len(self.model.feature_names)
        require(truth.n_features == F, "truth.feature_uv", truth.feature_uv.shape,
                f"must have one row per model feature ({F})")
        adu = self._check_adu(adu)
        rad = self._check_radiance(radiance)

        if self.manifest.get("status") == STATUS_COMPLETE:
            # Repairing a finished dataset: it is no longer complete until finalize.
            self.manifest["status"] = STATUS_RENDERING
            self._write_manifest()

        paths = frame_paths(truth.index, self.keep_radiance)
        ok, buf = cv2.imencode(".png", adu)
        if not ok:
            raise DatasetError(f"OpenCV could not encode frame {truth.index} as PNG")
        blobs = {"image": buf.tobytes()}
        if rad is not None:
            b = io.BytesIO()
            np.save(b, rad, allow_pickle=False)
            blobs["radiance"] = b.getvalue()
        blobs["ground_truth"] = (_dumps(truth.to_dict(self.feature_names), None) + "\n").encode()
        files = {}
        for key in ("image", "radiance", "ground_truth"):
            if key in blobs:
                atomic_write_bytes(self.root / paths[key], blobs[key])
                files[paths[key]] = sha256_bytes(blobs[key])
        rec = {"index": truth.index, "files": files}
        self._append_journal(rec)
        self._records[truth.index] = rec

    # -- finishing -----------------------------------------------------------
    def finalize(self, noise: dict, extra: dict | None = None) -> "Dataset":
        """Check every frame, write the stage log and consolidated truth, mark complete.

        Parameters
        ----------
        noise : dict
            Noise accounting of the image formation (JSON-serialisable), stored
            as ``manifest["noise"]``.
        extra : dict, optional
            Anything else to record, as ``manifest["extra"]``.

        Returns
        -------
        Dataset
            The finished dataset, opened for reading.

        Raises
        ------
        DatasetError
            If any frame is missing or damaged; the message lists them.
        """
        require(isinstance(noise, dict), "noise", type(noise).__name__, "must be a dict")
        require(extra is None or isinstance(extra, dict), "extra", type(extra).__name__,
                "must be a dict or None")
        noise = _normalise(noise, "noise")
        extra = _normalise(extra, "extra") if extra is not None else None
        missing = sorted(set(range(self.n_frames)) - self.valid_frames())
        if missing:
            raise DatasetError(f"{self.root}: cannot finalize, {len(missing)} of {self.n_frames} "
                               f"frames are missing or damaged: {_ranges(missing)}")
        truths = []
        for i in range(self.n_frames):
            d = _read_json(self.root / frame_paths(i)["ground_truth"], "ground truth")
            names = d.get("features", {}).get("names")
            if names is not None and names != self.feature_names:
                raise DatasetError(f"ground truth of frame {i} names other features than the model")
            truths.append(FrameTruth.from_dict(d))
        gt = GroundTruth.from_frames(truths, self.feature_names)

        # the log records the true position unless the frame's truth says otherwise
        logged = [x.stage_z if x.stage_log_z is None else x.stage_log_z for x in truths]
        lines = ["frame,time_s,stage_z_um"]
        lines += [f"{i},{float(ts)!r},{float(z)!r}" for i, ts, z in zip(gt.index, gt.time_s, logged)]
        atomic_write_bytes(self.root / STAGE_LOG, ("\n".join(lines) + "\n").encode())
        scene_gt = {"feature_names": self.feature_names, "frames": [
            {"index": int(x.index), "time_s": x.time_s, "stage_z": x.stage_z, "focal_z": x.focal_z,
             "R": x.R.tolist(), "t": x.t.tolist()} for x in truths]}
        _atomic_write_json(self.root / SCENE_GT, scene_gt, indent=None)
        b = io.BytesIO()
        np.savez(b, index=gt.index, time_s=gt.time_s, stage_z=gt.stage_z, focal_z=gt.focal_z,
                 R=gt.R, t=gt.t, feature_uv=gt.feature_uv, feature_depth=gt.feature_depth,
                 feature_visible=gt.feature_visible, feature_names=np.array(self.feature_names))
        atomic_write_bytes(self.root / FEATURES_GT, b.getvalue())

        static = [CAMERA, f"{MODEL_DIR}/model.ply", f"{MODEL_DIR}/model_info.json", STAGE_LOG,
                  SCENE_GT, FEATURES_GT]
        self.manifest.update({
            "status": STATUS_COMPLETE, "finalized_utc": _utc_now(), "noise": noise,
            "extra": extra, "files": {p: sha256_file(self.root / p) for p in static},
            "frames": [self._records[i] for i in range(self.n_frames)]})
        self._write_manifest()
        (self.root / JOURNAL).unlink(missing_ok=True)
        self._records = _records(self.root, self.manifest)
        return Dataset(self.root)


# --------------------------------------------------------------------------- reader

class Dataset:
    """Read a dataset directory.

    Parameters
    ----------
    root : path
    allow_incomplete : bool
        Open a dataset whose status is not ``"complete"`` (still rendering or
        crashed). Only recorded frames are readable; :attr:`indices` lists them.

    Raises
    ------
    DatasetError
        ``"not a dataset: ..."`` for a missing directory or manifest; an
        incomplete dataset without ``allow_incomplete``; an unknown format
        version.
    ChecksumError
        If ``camera.json`` does not match its recorded checksum.
    """

    def __init__(self, root: str | Path, allow_incomplete: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"not a dataset: {self.root} is not a directory")
        mpath = self.root / MANIFEST
        if not mpath.is_file():
            raise DatasetError(f"not a dataset: {self.root} has no {MANIFEST}")
        m = _read_json(mpath, "manifest")
        if not isinstance(m, dict) or m.get("format") != FORMAT_NAME:
            raise DatasetError(f"not a dataset: {mpath} is not a {FORMAT_NAME} manifest")
        if int(m.get("format_version", -1)) > FORMAT_VERSION:
            raise DatasetError(f"{self.root} has format version {m.get('format_version')}; this "
                               f"reader knows up to {FORMAT_VERSION}: update the package")
        self.manifest: dict = m
        self.status: str = m.get("status", "?")
        if self.status != STATUS_COMPLETE and not allow_incomplete:
            raise DatasetError(f"{self.root} is incomplete (status {self.status!r}): finish "
                               "rendering it, or open it with allow_incomplete=True")
        try:
            self.n_frames: int = int(m["n_frames"])
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{mpath} has no valid n_frames ({m.get('n_frames')!r})") from None
        self.keep_radiance: bool = bool(m.get("keep_radiance"))
        self._records = _records(self.root, m)
        self.indices: list[int] = sorted(i for i in self._records if 0 <= i < self.n_frames)
        cam = self.root / CAMERA
        if not cam.is_file():
            raise DatasetError(f"{self.root} has no {CAMERA}")
        self._check_static(CAMERA)
        self.microscope: Microscope = Microscope.from_dict(_read_json(cam, "camera file"))
        self._model = None
        self._stage_log = None
        self._ground_truth = None

    def __len__(self) -> int:
        return len(self.indices)

    def __repr__(self) -> str:
        return (f"Dataset({str(self.root)!r}, status={self.status!r}, frames={len(self)}/"
                f"{self.n_frames}, ground_truth={self.has_ground_truth})")

    @property
    def is_complete(self) -> bool:
        return self.status == STATUS_COMPLETE

    @property
    def scenario(self) -> dict | None:
        """The resolved scenario (None in a stripped dataset)."""
        return self.manifest.get("scenario")

    @property
    def seed(self):
        return self.manifest.get("seed")

    @property
    def feature_names(self) -> list[str]:
        return list(self.manifest.get("feature_names") or self.model.feature_names)

    def _check_static(self, rel: str) -> None:
        want = self.manifest.get("files", {}).get(rel)
        if want is not None and sha256_file(self.root / rel) != want:
            raise ChecksumError(f"{self.root / rel} does not match its sha256 in {MANIFEST}")

    # -- what an estimator may read ------------------------------------------
    @property
    def model(self) -> ObjectModel:
        """The object model (mesh, features, symmetries) from ``model/``."""
        if self._model is None:
            for rel in (f"{MODEL_DIR}/model.ply", f"{MODEL_DIR}/model_info.json"):
                if not (self.root / rel).is_file():
                    raise DatasetError(f"{self.root} has no {rel}")
                self._check_static(rel)
            self._model = load_model(self.root / MODEL_DIR / "model.ply")
        return self._model

    @property
    def stage_log(self) -> StageLog:
        """The stage controller's log (``stage_log.csv``), written at finalize."""
        if self._stage_log is None:
            p = self.root / STAGE_LOG
            if not p.is_file():
                raise DatasetError(f"{self.root} has no {STAGE_LOG} (it is written at finalize; "
                                   f"status is {self.status!r})")
            self._check_static(STAGE_LOG)
            with open(p, newline="") as f:
                rows = list(csv.DictReader(f))
            try:
                self._stage_log = StageLog(
                    frame=np.array([int(r["frame"]) for r in rows], dtype=np.int64),
                    time_s=np.array([float(r["time_s"]) for r in rows]),
                    stage_z=np.array([float(r["stage_z_um"]) for r in rows]))
            except (KeyError, ValueError) as exc:
                raise DatasetError(f"{p} is malformed: {exc}") from exc
        return self._stage_log

    def _record(self, i: int) -> dict:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an int, not {type(i).__name__}")
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range [0, {self.n_frames})")
        if i not in self._records:
            raise DatasetError(f"{self.root}: frame {i} has not been written")
        return self._records[i]

    def _read_verified(self, i: int, key: str) -> bytes:
        rel = frame_paths(i, radiance=True)[key]
        rec = self._record(i)
        if rel not in rec["files"]:
            raise DatasetError(f"{self.root}: frame {i} has no {key} file recorded")
        p = self.root / rel
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise DatasetError(f"{self.root}: {rel} is missing") from None
        if sha256_bytes(data) != rec["files"][rel]:
            raise ChecksumError(f"{p} does not match its sha256 in {MANIFEST}: the file is "
                                "damaged; re-render the frame")
        return data

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as an (H, W) uint16 array of digital numbers (checksum verified)."""
        data = self._read_verified(i, "image")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        shape = self.microscope.camera.shape
        if img is None or img.dtype != np.uint16 or img.shape != shape:
            got = None if img is None else f"{img.dtype} {img.shape}"
            raise DatasetError(f"{self.root}: frame {i} decodes as {got}, expected uint16 {shape}")
        return img

    def frames(self) -> Iterator[np.ndarray]:
        """The frames in :attr:`indices` order."""
        for i in self.indices:
            yield self.frame(i)

    @property
    def has_radiance(self) -> bool:
        return self.keep_radiance

    def radiance(self, i: int) -> np.ndarray:
        """Radiance of frame ``i`` before the camera model, (H, W) float32."""
        if not self.keep_radiance:
            raise DatasetError(f"{self.root} keeps no radiance (written with keep_radiance=False)")
        data = self._read_verified(i, "radiance")
        a = np.load(io.BytesIO(data), allow_pickle=False)
        if a.dtype != np.float32 or a.shape != self.microscope.camera.shape:
            raise DatasetError(f"{self.root}: radiance {i} is {a.dtype} {a.shape}")
        return a

    def verify(self) -> list[int]:
        """Frame numbers whose files are missing or do not match their checksums.

        For an incomplete dataset, frames not yet written are not listed.
        Frames' ground-truth files are checked only where they exist in the
        record (a stripped dataset has none).
        """
        bad = []
        for i in self.indices:
            why = _check_frame_record(self.root, self._records[i])
            if why is not None:
                log.warning("%s: frame %d: %s", self.root, i, why)
                bad.append(i)
        return bad

    # -- ground truth ----------------------------------------------------------
    @property
    def has_ground_truth(self) -> bool:
        return (self.manifest.get("ground_truth") != "stripped"
                and (self.root / GT_DIR).is_dir())

    def _require_gt(self) -> None:
        if not self.has_ground_truth:
            raise DatasetError(f"{self.root} carries no ground truth (it was stripped for "
                               "handing to an estimator); score it against the original dataset")

    def frame_truth(self, i: int) -> FrameTruth:
        """Ground truth of frame ``i`` from its per-frame JSON (checksum verified)."""
        self._require_gt()
        return FrameTruth.from_dict(json.loads(self._read_verified(i, "ground_truth")))

    @property
    def ground_truth(self) -> GroundTruth:
        """All frames' truth as arrays; from ``features_gt.npz`` when complete."""
        self._require_gt()
        if self._ground_truth is None:
            p = self.root / FEATURES_GT
            if self.is_complete and p.is_file():
                self._check_static(FEATURES_GT)
                with np.load(p, allow_pickle=False) as z:
                    self._ground_truth = GroundTruth(
                        index=z["index"], time_s=z["time_s"], stage_z=z["stage_z"],
                        focal_z=z["focal_z"], R=z["R"], t=z["t"], feature_uv=z["feature_uv"],
                        feature_depth=z["feature_depth"], feature_visible=z["feature_visible"],
                        feature_names=[str(s) for s in z["feature_names"]])
            else:
                self._ground_truth = GroundTruth.from_frames(
                    [self.frame_truth(i) for i in self.indices], self.feature_names)
        return self._ground_truth


def strip_ground_truth(src: str | Path, dst: str | Path, keep_scenario: bool = False) -> Dataset:
    """Copy a complete dataset without its ground truth, for third-party estimators.

    ``ground_truth/`` is left out, its checksums are removed from the manifest
    and ``manifest["ground_truth"]`` becomes ``"stripped"``. The resolved
    scenario (whose trajectory program would give the truth away) is replaced
    by its sha256 (``scenario_sha256``) unless ``keep_scenario``. Every copied
    frame is verified against its checksum. The copy is assembled in a
    temporary directory beside ``dst`` and moved into place at the end.

    Parameters
    ----------
    src : path
        A complete dataset.
    dst : path
        Must not exist yet (or be an empty directory).
    keep_scenario : bool
        Keep ``manifest["scenario"]`` in the copy.

    Returns
    -------
    Dataset
        The stripped copy.
    """
    ds = Dataset(src)
    dst = Path(dst)
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise DatasetError(f"{dst} exists and is not an empty directory: refusing to overwrite it")
    bad = ds.verify()
    if bad:
        raise ChecksumError(f"{ds.root}: frames {_ranges(bad)} are damaged; not copying them")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent))
    try:
        os.chmod(tmp, _dir_mode())
        m = json.loads(json.dumps(ds.manifest))
        for rel in [CAMERA, STAGE_LOG, f"{MODEL_DIR}/model.ply", f"{MODEL_DIR}/model_info.json"]:
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ds.root / rel, tmp / rel)
        frames = []
        for rec in m["frames"]:
            files = {rel: d for rel, d in rec["files"].items() if not rel.startswith(GT_DIR + "/")}
            for rel, digest in files.items():
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ds.root / rel, tmp / rel)
                if sha256_file(tmp / rel) != digest:
                    raise ChecksumError(f"copy of {rel} does not match its checksum")
            frames.append({"index": rec["index"], "files": files})
        m["frames"] = frames
        m["files"] = {k: v for k, v in m.get("files", {}).items() if not k.startswith(GT_DIR + "/")}
        m["ground_truth"] = "stripped"
        if not keep_scenario and "scenario" in m:
            m["scenario_sha256"] = scenario_sha256(m.pop("scenario"))
            m["scenario"] = None
        _atomic_write_json(tmp / MANIFEST, m)
        if dst.exists():
            dst.rmdir()
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Dataset(dst)
