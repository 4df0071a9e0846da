"""Frames from a real microscope (or any other source) for the estimators: loading and tracking.

The bench's datasets carry their own camera, model and ground truth; frames
recorded on a real set-up carry none of it. What an estimator needs from the
experimenter is what the protocol (:mod:`estimators.protocol`) asks for:

- the **frames**: a ``.npy`` array (N, H, W) or (H, W), a (multi-page)
  ``.tif``/``.tiff`` stack, or a folder of single-frame images (``.png``,
  ``.tif``, ``.tiff``, ``.bmp``, ``.jpg``; sorted by name), read as grey
  levels at their own bit depth (8 or 16 bit: no gamma, no rescaling);
- the **microscope and the object model**: a scenario (TOML file or preset
  name, :mod:`scenes.scenario`) whose ``[optics]``, ``[camera]`` and
  ``[gear]``/``[model]`` tables describe them (nothing is rendered);
- the **clicks**: a CSV file ``name,u,v`` (model feature names, pixel
  positions on the first frame);
- for a calibration run, the **stage log**: a CSV file with a ``stage_z``
  column (um), one row per calibration frame.

:func:`track_frames` then calibrates (optionally), resets and estimates every
frame, returning the same :class:`simbench.harness.TrackResult` as a bench
run (``write_estimates`` writes it); ``simbench track-frames`` is the CLI.
Every file error names the file and the field.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError

__all__ = ["load_frames", "check_frames", "load_clicks", "load_stage_log", "track_frames",
           "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")


def _read_image(path: Path) -> np.ndarray:
    if path.suffix.lower() in (".tif", ".tiff"):
        import logging
        import tifffile
        log = logging.getLogger("tifffile")       # it logs a broken file's faults to stderr
        level, log.level = log.level, logging.CRITICAL
        try:
            a = tifffile.imread(str(path))
        except Exception as exc:      # TiffFileError, a truncated file's struct/OS errors
            raise ConfigError("frames", str(path), f"not a readable TIFF file ({exc})") from None
        finally:
            log.setLevel(level)
        if np.asarray(a).size == 0:
            raise ConfigError("frames", str(path), "not a readable TIFF file (no image in it)")
    else:
        import cv2
        a = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE)
        if a is None:
            raise ConfigError("frames", str(path), "not a readable image")
    return np.asarray(a)


def load_frames(path) -> np.ndarray:
    """Frames as an (N, H, W) array from a ``.npy`` file, a TIFF stack or a folder.

    Raises
    ------
    ConfigError
        No such path, no images in the folder, an unsupported suffix, a
        colour image (the estimators need grey levels), frames of different
        shapes, or not a 2-D frame / 3-D stack.
    """
    p = Path(path)
    if not p.exists():
        raise ConfigError("frames", str(p), "no such file or folder")
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ConfigError("frames", str(p), f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        imgs = []
        for f in files:
            a = _read_image(f)
            if a.ndim != 2:
                raise ConfigError("frames", str(f), f"shape {a.shape}: expected one grey-level frame")
            if imgs and a.shape != imgs[0].shape:
                raise ConfigError("frames", str(f), f"shape {a.shape} differs from the first "
                                  f"frame's {imgs[0].shape} ({files[0].name})")
            imgs.append(a)
        return check_frames(np.stack(imgs), str(p))
    suffix = p.suffix.lower()
    if suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except Exception as exc:       # truncated, not the .npy format, or pickled objects
            raise ConfigError("frames", str(p), f"not a readable .npy array: {_npy_problem(exc)}") \
                from None
    elif suffix in IMAGE_SUFFIXES:
        a = _read_image(p)
    else:
        raise ConfigError("frames", str(p), f"unsupported suffix {suffix!r}: a .npy file, a "
                          "TIFF stack or a folder of images")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise ConfigError("frames", str(p), f"shape {a.shape}: expected (N, H, W) grey-level "
                          "frames (a colour stack is not supported)")
    return check_frames(a, str(p))


def _npy_problem(exc: Exception) -> str:
    """What is wrong with a .npy file np.load refused, in the bench's words (NumPy's own
    message for pickled data advises loading it unsafely: never repeated here)."""
    text = str(exc)
    if "pickle" in text.lower() or "object arrays" in text.lower():
        return "it holds pickled Python objects, which are never loaded (save numbers: np.save)"
    if "read all data" in text or isinstance(exc, EOFError) or "not fully written" in text:
        return "the file is truncated (fewer bytes than its header announces)"
    return "not NumPy's .npy format"


def check_frames(frames, where: str = "frames") -> np.ndarray:
    """``frames`` if an estimator can use them, else a ConfigError naming ``where``.

    Grey levels are real numbers: integer or floating point, not complex,
    boolean, text or objects; at least one frame must hold a finite pixel
    (a single non-finite frame in a good stack is kept: the harness flags
    it invalid, see :data:`simbench.harness.NO_FINITE_PIXEL`).
    """
    a = np.asarray(frames)
    if a.dtype.kind not in "uif":
        raise ConfigError("frames", where, f"dtype {a.dtype}: grey levels must be real numbers "
                          "(unsigned or signed integers, or floating point)")
    if a.size == 0:
        raise ConfigError("frames", where, f"shape {a.shape}: no pixels")
    if a.dtype.kind == "f":
        finite = np.isfinite(a).reshape(len(a), -1).any(axis=1)
        if not finite.any():
            raise ConfigError("frames", where, f"all {len(a)} frames are entirely non-finite "
                              "(NaN or inf): nothing to estimate")
    return a


def _rows(path, what: str, columns) -> list[dict]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(what, str(p), "no such file")
    with open(p, newline="") as fh:
        rd = csv.DictReader(fh)
        missing = [c for c in columns if c not in (rd.fieldnames or [])]
        if missing:
            raise ConfigError(what, str(p), f"needs the columns {', '.join(columns)} (header "
                              f"{rd.fieldnames}); missing {', '.join(missing)}")
        return list(rd)


def _number(text: str, what: str, row: int, col: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}[{row}].{col}", text, "not a number") from None
    if not np.isfinite(v):
        raise ConfigError(f"{what}[{row}].{col}", text, "must be finite")
    return v


def load_clicks(path, model=None):
    """Clicked features from a CSV file ``name,u,v`` -> :class:`estimators.protocol.Clicks`.

    With ``model`` (an :class:`scenes.gear.ObjectModel`), unknown names and
    repeated names are errors.
    """
    from estimators.protocol import Clicks
    rows = _rows(path, "clicks", ("name", "u", "v"))
    if not rows:
        raise ConfigError("clicks", str(path), "no clicks in the file")
    names = [r["name"].strip() for r in rows]
    uv = np.array([[_number(r["u"], "clicks", i, "u"), _number(r["v"], "clicks", i, "v")]
                   for i, r in enumerate(rows)])
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError("clicks.name", ", ".join(dup), "clicked more than once")
    if model is not None:
        known = set(model.feature_names)
        bad = [n for n in names if n not in known]
        if bad:
            raise ConfigError("clicks.name", ", ".join(bad), "not a feature of the model (e.g. "
                              f"{', '.join(model.feature_names[:3])}, ...)")
    return Clicks(names=names, uv=uv)


def load_stage_log(path, n_frames: int | None = None) -> np.ndarray:
    """The stage position (um) per calibration frame from a CSV file with a ``stage_z`` column."""
    rows = _rows(path, "stage_log", ("stage_z",))
    z = np.array([_number(r["stage_z"], "stage_log", i, "stage_z") for i, r in enumerate(rows)])
    if n_frames is not None and len(z) != n_frames:
        raise ConfigError("stage_log", str(path), f"{len(z)} stage positions for {n_frames} "
                          "calibration frames: one row per frame")
    return z


def track_frames(estimator, frames, microscope, model, clicks, *, stage_z: float | None = None,
                 calibration=None, estimator_options: dict | None = None, progress: bool = False):
    """Calibrate (optionally), reset and estimate every frame of a recording.

    Parameters
    ----------
    estimator : object or str
        An estimator of the protocol, or its import path ``"package.module:Class"``.
    frames : (N, H, W) array
        The sequence.
    microscope, model :
        :class:`scenes.camera.Microscope` and :class:`scenes.gear.ObjectModel`.
    clicks : Clicks
        The operator's clicks on the first frame of the sequence.
    stage_z : float, optional
        The stage position at the first frame (um), if known.
    calibration : CalibrationRun, optional
        Frames, stage log and clicks of a calibration run.

    Returns
    -------
    simbench.harness.TrackResult
    """
    from estimators.protocol import InitialGuess, NotCalibrated, load_estimator
    from .harness import run_estimator
    frames = np.asarray(frames)
    if frames.ndim != 3 or len(frames) == 0:
        raise ConfigError("frames", frames.shape, "expected a non-empty (N, H, W) stack")
    frames = check_frames(frames)
    H, W = microscope.camera.shape
    if frames.shape[1:] != (H, W):
        raise ConfigError("frames", frames.shape[1:], f"differ from the camera's {(H, W)} "
                          "(rows, cols): set [camera] width and height in the scenario")
    if isinstance(estimator, str):
        estimator = load_estimator(estimator, **(estimator_options or {}))
    if calibration is not None:
        check_frames(calibration.frames, "calibration frames")
    cal_info = estimator.calibrate(calibration) if calibration is not None else {}
    guess = InitialGuess(microscope=microscope, model=model, clicks=clicks,
                         stage_z=None if stage_z is None else float(stage_z))
    try:
        return run_estimator(estimator, guess, frames, model.feature_names, cal_info or {},
                             progress=progress)
    except NotCalibrated as exc:
        raise ConfigError("--calibration-frames", None,
                          f"{type(estimator).__name__} needs a calibration run ({exc}): give "
                          "--calibration-frames and --calibration-stage (and, for a pose, "
                          "--calibration-clicks)") from None
