"""Scripted motion: piezo-stage programs, rotation programs, 6-DoF motion.

A program is a plain dict (from a scenario's TOML) with a ``kind`` and its
parameters; :func:`stage_z`, :func:`rotation_angle` and :func:`random_6dof`
evaluate programs at frame times ``t = i / fps`` (seconds). Everything is
vectorised over frames and deterministic (random programs take a seed).

Stage kinds (um):
    hold(z)                       constant
    sine(center, amplitude, period_s, phase_deg)
    triangle(center, amplitude, period_s, phase_deg)   starts at center, rising
    ramp(start, end, duration_s)  linear, then holds ``end``
    steps(levels, dwell_s)        piecewise constant
    csv(path)                     columns time_s, z_um; linear interpolation
    calibration(low, high, cycles, shape)  the paper's calibration scan: from
                                  ``low`` up to ``high`` and back down, ``cycles``
                                  times over the run; shape "linear" or "sine"
Rotation kinds: the same waveforms of an angle in degrees about ``axis``
("x", "y" or "z", world frame): hold(angle), sine, triangle, ramp, steps.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import ConfigError, require
from .geometry import axis_angle_to_matrix

__all__ = ["waveform", "stage_z", "rotation_angle", "rotation_matrices", "random_6dof",
           "STAGE_KINDS", "ROTATION_KINDS"]

_WAVE_PARAMS = {
    "hold": {"value"},
    "sine": {"center", "amplitude", "period_s", "phase_deg"},
    "triangle": {"center", "amplitude", "period_s", "phase_deg"},
    "ramp": {"start", "end", "duration_s"},
    "steps": {"levels", "dwell_s"},
}
STAGE_KINDS = tuple(_WAVE_PARAMS) + ("csv", "calibration")
ROTATION_KINDS = tuple(_WAVE_PARAMS)


def _num(prog: dict, key: str, field: str, default=None, positive=False) -> float:
    if key not in prog:
        if default is None:
            raise ConfigError(f"{field}.{key}", None, "is required")
        return float(default)
    v = prog[key]
    require(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v),
            f"{field}.{key}", v, "must be a finite number")
    if positive:
        require(v > 0, f"{field}.{key}", v, "must be > 0")
    return float(v)


def _check_keys(prog: dict, allowed: set, field: str) -> None:
    extra = set(prog) - allowed - {"kind", "axis"}
    if extra:
        k = sorted(extra)[0]
        raise ConfigError(f"{field}.{k}", prog[k], f"unknown key for kind {prog.get('kind')!r}; "
                          f"allowed: {', '.join(sorted(allowed))}")


def waveform(prog: dict, t: np.ndarray, field: str = "program") -> np.ndarray:
    """Evaluate a hold/sine/triangle/ramp/steps program at times ``t`` (s)."""
    t = np.asarray(t, dtype=float)
    kind = prog.get("kind")
    if kind not in _WAVE_PARAMS:
        raise ConfigError(f"{field}.kind", kind, f"must be one of {', '.join(_WAVE_PARAMS)}")
    _check_keys(prog, _WAVE_PARAMS[kind], field)
    if kind == "hold":
        return np.full_like(t, _num(prog, "value", field, default=0.0))
    if kind in ("sine", "triangle"):
        c = _num(prog, "center", field, default=0.0)
        a = _num(prog, "amplitude", field)
        T = _num(prog, "period_s", field, positive=True)
        ph = np.radians(_num(prog, "phase_deg", field, default=0.0))
        x = 2 * np.pi * t / T + ph
        if kind == "sine":
            return c + a * np.sin(x)
        # triangle with the phase of a sine: 0 at x=0, +1 at pi/2, -1 at 3pi/2
        return c + a * (2 / np.pi) * np.arcsin(np.sin(x))
    if kind == "ramp":
        s, e = _num(prog, "start", field), _num(prog, "end", field)
        d = _num(prog, "duration_s", field, positive=True)
        return s + (e - s) * np.clip(t / d, 0.0, 1.0)
    # steps
    levels = prog.get("levels")
    require(isinstance(levels, (list, tuple)) and len(levels) > 0 and
            all(isinstance(v, (int, float)) and np.isfinite(v) for v in levels),
            f"{field}.levels", levels, "must be a non-empty list of numbers")
    dwell = _num(prog, "dwell_s", field, positive=True)
    idx = np.clip((t / dwell).astype(int), 0, len(levels) - 1)
    return np.asarray(levels, dtype=float)[idx]


def _csv_program(prog: dict, t: np.ndarray, field: str, base: Path | None) -> np.ndarray:
    _check_keys(prog, {"path"}, field)
    p = prog.get("path")
    require(isinstance(p, str), f"{field}.path", p, "must be a file path")
    path = Path(p)
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.is_file():
        raise ConfigError(f"{field}.path", str(path), "file not found")
    times, zs = [], []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or not {"time_s", "z_um"} <= set(reader.fieldnames):
            raise ConfigError(f"{field}.path", str(path), "CSV must have columns time_s, z_um")
        for k, row in enumerate(reader):
            try:
                times.append(float(row["time_s"]))
                zs.append(float(row["z_um"]))
            except (TypeError, ValueError):
                raise ConfigError(f"{field}.path", f"{path} line {k + 2}", "time_s, z_um must be numbers")
    times, zs = np.array(times), np.array(zs)
    require(len(times) >= 2 and np.all(np.diff(times) > 0), f"{field}.path", str(path),
            "needs at least 2 rows with strictly increasing time_s")
    require(t.min() >= times[0] - 1e-9 and t.max() <= times[-1] + 1e-9, f"{field}.path", str(path),
            f"covers {times[0]}..{times[-1]} s but frames need {t.min():.4g}..{t.max():.4g} s")
    return np.interp(t, times, zs)


def _calibration(prog: dict, t: np.ndarray, field: str, duration: float) -> np.ndarray:
    _check_keys(prog, {"low", "high", "cycles", "shape"}, field)
    lo, hi = _num(prog, "low", field), _num(prog, "high", field)
    require(hi > lo, f"{field}.high", hi, f"must exceed low = {lo}")
    cycles = _num(prog, "cycles", field, default=1.0, positive=True)
    shape = prog.get("shape", "linear")
    require(shape in ("linear", "sine"), f"{field}.shape", shape, "must be 'linear' or 'sine'")
    frac = (t / duration) * cycles % 1.0 if duration > 0 else np.zeros_like(t)
    if shape == "linear":
        w = 1.0 - np.abs(2.0 * frac - 1.0)          # 0 -> 1 -> 0
    else:
        w = 0.5 - 0.5 * np.cos(2 * np.pi * frac)     # 0 -> 1 -> 0, smooth
    return lo + (hi - lo) * w


def stage_z(prog: dict, n_frames: int, fps: float, field: str = "stage",
            base_dir: Path | None = None) -> np.ndarray:
    """Stage z (um) at each frame for a stage program."""
    t = np.arange(n_frames) / fps
    kind = prog.get("kind")
    if kind == "csv":
        return _csv_program(prog, t, field, base_dir)
    if kind == "calibration":
        # the last frame closes the scan: frame times span [0, duration]
        return _calibration(prog, t, field, (n_frames - 1) / fps if n_frames > 1 else 0.0)
    if kind not in _WAVE_PARAMS:
        raise ConfigError(f"{field}.kind", kind, f"must be one of {', '.join(STAGE_KINDS)}")
    return waveform(prog, t, field)


def rotation_angle(prog: dict, n_frames: int, fps: float, field: str = "rotation") -> np.ndarray:
    """Angle (degrees) at each frame for a rotation program."""
    return waveform(prog, np.arange(n_frames) / fps, field)


_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}


def rotation_matrices(prog: dict, n_frames: int, fps: float, field: str = "rotation") -> np.ndarray:
    """World-frame rotations (n, 3, 3) of a rotation program about its axis."""
    axis = prog.get("axis", "z")
    require(axis in _AXES, f"{field}.axis", axis, "must be 'x', 'y' or 'z'")
    ang = np.radians(rotation_angle(prog, n_frames, fps, field))
    return np.stack([axis_angle_to_matrix(_AXES[axis] * a) for a in ang])


def random_6dof(prog: dict, n_frames: int, fps: float, seed: int,
                field: str = "motion") -> tuple[np.ndarray, np.ndarray]:
    """Smooth random 6-DoF motion: (offsets (n, 3) um, rotations (n, 3, 3)).

    Each degree of freedom is a sum of ``components`` sinusoids with random
    frequencies up to ``max_frequency_hz``, random phases and amplitudes,
    scaled so its largest excursion equals the given amplitude
    (``xy_um``, ``z_um``, ``tilt_deg`` about x and y, ``spin_deg`` about z).
    Rotation offsets compose as a rotation vector (world frame).
    """
    allowed = {"xy_um", "z_um", "tilt_deg", "spin_deg", "max_frequency_hz", "components"}
    _check_keys(prog, allowed, field)
    amps = np.array([_num(prog, "xy_um", field, 0.0), _num(prog, "xy_um", field, 0.0),
                     _num(prog, "z_um", field, 0.0), _num(prog, "tilt_deg", field, 0.0),
                     _num(prog, "tilt_deg", field, 0.0), _num(prog, "spin_deg", field, 0.0)])
    require(np.all(amps >= 0), field, amps.tolist(), "amplitudes must be >= 0")
    fmax = _num(prog, "max_frequency_hz", field, 0.5, positive=True)
    require(fmax <= fps / 2, f"{field}.max_frequency_hz", fmax, f"must be <= fps/2 = {fps / 2}")
    m = int(_num(prog, "components", field, 4, positive=True))
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    freq = rng.uniform(0.05 * fmax, fmax, size=(6, m))
    phase = rng.uniform(0, 2 * np.pi, size=(6, m))
    w = rng.uniform(0.5, 1.0, size=(6, m))
    sig = (w[..., None] * np.sin(2 * np.pi * freq[..., None] * t + phase[..., None])).sum(1)
    sig -= sig[:, :1]                                  # start at the base pose
    peak = np.abs(sig).max(axis=1, keepdims=True)
    sig = np.where(peak > 0, sig / np.where(peak > 0, peak, 1.0), 0.0) * amps[:, None]
    offsets = sig[:3].T
    rotvec = np.radians(sig[3:].T)
    R = np.stack([axis_angle_to_matrix(r) for r in rotvec])
    return offsets, R
