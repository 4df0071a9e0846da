"""Regression suites: the scenes an estimator is checked on, as a TOML file.

A suite names scenes (a calibration scan and a sequence each, as scenario specs:
a preset with overrides), how many runs each gets (seeds of the simulated
clicks), the estimator settings a scene needs, the floors that fail a run, and
what counts as a change: the family-wise false-alarm rate and each metric's
minimum effect. The bench ships ``quick`` and ``full`` (``simbench/suites/``);
a user's own suite is a file of the same form::

    name = "mine"
    description = "what it checks"
    click_seeds = 2              # runs per scene: click seeds 0 .. n-1
    false_alarm = 0.05           # chance that an unchanged estimator gets any verdict
    [min_effect]                 # smallest change worth a verdict, in the metric's unit
    depth_rmse_um = 0.01
    [defaults]                   # merged into every scene's calibration and sequence
    camera = { width = 320, height = 240 }
    [[scene]]
    name = "flat-triangle"
    calibration = { preset = "calibration", frames = 53 }
    sequence = { preset = "global-triangle", frames = 40, stage = { center = 8.8 } }
    floors = { depth_rmse_um = 0.5 }
    relative_feature_depth = false   # score per-feature depths as changes since the first
    [scene.options]                  # estimator options this scene needs, by estimator
    "estimators.tracker:PaperTracker" = { tilt_cue = true }

A scene's frames depend on nothing but its specs: its sequence is placed by
the suite (``stage.center``), never by an estimator's calibration, so that a
change to an estimator leaves the frames it is compared on as they were.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from scenes.errors import ConfigError

from ..runs import HEADLINES
from ..specfiles import read_spec, shipped

__all__ = ["METRICS", "Scene", "Suite", "load_suite", "suite_from_dict", "list_suites", "SUITE_DIR"]

#: the metrics a regression compares, each with its default minimum effect (its unit, as
#: runs.HEADLINES): the per-frame error series behind the headline RMSEs, and the share
#: of frames flagged invalid (a change that flags its hard frames must not look better)
METRICS = {"depth_rmse_um": 0.01, "feature_depth_rmse_um": 0.01, "xy_px": 0.02,
           "rotation_deg": 0.05, "invalid_fraction": 0.02}

SUITE_DIR = Path(__file__).resolve().parent.parent / "suites"


@dataclass(frozen=True)
class Scene:
    """One scene of a suite: its calibration and sequence specs and what it asks."""

    name: str
    calibration: dict
    sequence: dict
    floors: dict = field(default_factory=dict)
    relative_feature_depth: bool = False
    options: dict = field(default_factory=dict)       # estimator spec -> options

    def options_for(self, estimator: str) -> dict:
        """The options this scene gives ``estimator`` (an import path), or {}."""
        return dict(self.options.get(estimator, {}))


@dataclass(frozen=True)
class Suite:
    """A regression suite (see the module's docstring for its file)."""

    name: str
    description: str
    scenes: tuple
    click_seeds: int = 2
    false_alarm: float = 0.05
    min_effect: dict = field(default_factory=lambda: dict(METRICS))
    source: str = ""

    @property
    def runs_sha256(self) -> str:
        """sha256 of what decides the runs: the scenes (specs, options, scoring) and the
        click seeds. Floors, minimum effects and the false-alarm rate judge runs and may
        change without invalidating a baseline."""
        body = {"click_seeds": self.click_seeds,
                "scenes": [{"name": s.name, "calibration": s.calibration, "sequence": s.sequence,
                            "relative_feature_depth": s.relative_feature_depth, "options": s.options}
                           for s in self.scenes]}
        return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def scene(self, name: str) -> Scene:
        for s in self.scenes:
            if s.name == name:
                return s
        raise ConfigError("scene", name, f"not in suite {self.name!r} "
                          f"(its scenes: {', '.join(s.name for s in self.scenes)})")


_TOP = {"name", "description", "click_seeds", "false_alarm", "min_effect", "defaults", "scene"}
_SCENE = {"name", "calibration", "sequence", "floors", "relative_feature_depth", "options"}


def _table(d, where: str) -> dict:
    if not isinstance(d, dict):
        raise ConfigError(where, d, "must be a table")
    return d


def _metric_table(d, where: str, allowed) -> dict:
    out = {}
    for k, v in _table(d, where).items():
        if k not in allowed:
            raise ConfigError(f"{where}.{k}", v, f"unknown metric; known: {', '.join(sorted(allowed))}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"{where}.{k}", v, "must be a finite number >= 0")
        out[k] = float(v)
    return out


def _scene(d, i: int, defaults: dict) -> Scene:
    from ..experiments import merge_tables
    where = f"scene[{i}]"
    d = _table(d, where)
    for k in d:
        if k not in _SCENE:
            raise ConfigError(f"{where}.{k}", d[k], f"unknown key; known: {', '.join(sorted(_SCENE))}")
    name = d.get("name")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise ConfigError(f"{where}.name", name, "must be a non-empty name without spaces or slashes")
    specs = {}
    for part in ("calibration", "sequence"):
        if part not in d:
            raise ConfigError(f"{where}.{part}", None, "missing: a scene needs a calibration and a sequence")
        specs[part] = merge_tables(defaults, _table(d[part], f"{where}.{part}"))
    rel = d.get("relative_feature_depth", False)
    if not isinstance(rel, bool):
        raise ConfigError(f"{where}.relative_feature_depth", rel, "must be true or false")
    options = {}
    for spec, opts in _table(d.get("options", {}), f"{where}.options").items():
        if ":" not in spec:
            raise ConfigError(f"{where}.options", spec, "keys are estimators, 'package.module:Class'")
        options[spec] = dict(_table(opts, f"{where}.options.{spec}"))
    return Scene(name=name, calibration=specs["calibration"], sequence=specs["sequence"],
                 floors=_metric_table(d.get("floors", {}), f"{where}.floors", HEADLINES),
                 relative_feature_depth=rel, options=options)


def suite_from_dict(d: dict, source: str = "") -> Suite:
    """A :class:`Suite` from a parsed suite file; every bad value is named."""
    _table(d, "suite")
    for k in d:
        if k not in _TOP:
            raise ConfigError(k, d[k], f"unknown key of a suite; known: {', '.join(sorted(_TOP))}")
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError("name", name, "a suite needs a name")
    n = d.get("click_seeds", 2)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError("click_seeds", n, "must be an integer >= 1")
    fa = d.get("false_alarm", 0.05)
    if isinstance(fa, bool) or not isinstance(fa, (int, float)) or not 0.0 < fa < 1.0:
        raise ConfigError("false_alarm", fa, "must lie in (0, 1)")
    min_effect = dict(METRICS)
    min_effect.update(_metric_table(d.get("min_effect", {}), "min_effect", METRICS))
    defaults = _table(d.get("defaults", {}), "defaults")
    raw = d.get("scene")
    if not isinstance(raw, list) or not raw:
        raise ConfigError("scene", raw, "a suite needs at least one [[scene]]")
    scenes = tuple(_scene(s, i, defaults) for i, s in enumerate(raw))
    names = [s.name for s in scenes]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise ConfigError("scene.name", dup[0], "appears more than once")
    return Suite(name=name, description=str(d.get("description", "")), scenes=scenes,
                 click_seeds=n, false_alarm=float(fa), min_effect=min_effect, source=source)


def list_suites() -> list[str]:
    """The suites shipped with the bench, by name."""
    return shipped(SUITE_DIR)


def load_suite(path_or_name: str | Path) -> Suite:
    """A suite from a TOML file, or a shipped one by name (``quick``, ``full``)."""
    d, p = read_spec(path_or_name, SUITE_DIR, "suite")
    return suite_from_dict(d, source=str(p))
