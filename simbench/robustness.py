"""How much an estimator loses to each fault: perturbations of a suite's scenes, scored paired.

A robustness spec is a TOML file (the bench ships ``default`` and ``quick`` in
``simbench/robustness_specs/``)::

    name = "mine"
    description = "what it asks"
    suite = "full"                         # the scenes, their runs and floors
    scenes = ["flat-triangle"]             # optional: some of the suite's scenes
    estimators = ["estimators.paper:GlobalDepthEstimator"]
    [[perturbation]]
    name = "shrinkage"
    knob = "faults.part.shrink_pct"        # a dotted key of a scenario (scenes.faults)
    values = [1.0, 3.0, 5.0]               # magnitudes, nearest the clean value first
    calibrated = true                      # the calibration scan sees it too
    clean = 0.0                            # the knob's value in the clean scene (default 0)
    fixed = {"faults.part.striation_step_um" = 0.2}   # optional: knobs set with it (a fault
                                           # of two knobs varies one, the other held)

or, instead of its own ``[[perturbation]]`` tables, ``perturbations_of =
"default"``: another spec's (a shipped name or a path), so that a smaller
look asks the same questions as the report it previews.

``calibrated`` says where the perturbation arrives, as it would in a lab: a
property of the part or a fixed misalignment is there when the user
calibrates (true); flicker, drift, creep and debris come after it (false:
the sequence alone). Every perturbed scene keeps its clean twin's
trajectory, seeds and frame count, so an estimator's per-frame errors pair
frame by frame: :func:`simbench.regression.compare` gives each metric's
change from the clean scene with its interval and a verdict, the suite's
floors are checked on the perturbed runs, and the report says, per floor,
the smallest magnitude that breaks it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scenes.errors import ConfigError

from .regression.suite import METRICS, Suite, load_suite
from .specfiles import read_spec, shipped

__all__ = ["Perturbation", "RobustnessSpec", "load_robustness", "robustness_from_dict", "perturbed_suite",
           "list_robustness", "run_robustness", "SPEC_DIR"]

SPEC_DIR = Path(__file__).resolve().parent / "robustness_specs"

_TOP = {"name", "description", "suite", "scenes", "estimators", "perturbation", "perturbations_of"}
_PERT = {"name", "knob", "values", "calibrated", "clean", "fixed"}


@dataclass(frozen=True)
class Perturbation:
    """One fault at a few magnitudes."""

    name: str
    knob: str
    values: tuple
    calibrated: bool
    clean: float = 0.0
    fixed: tuple = ()          # ((dotted knob, value), ...) set with it in every perturbed scene

    def spec(self, value) -> dict:
        """The scenario table that sets the knob to ``value`` (and the ``fixed`` knobs)."""
        return _table(((self.knob, value), *self.fixed))


@dataclass(frozen=True)
class RobustnessSpec:
    """A robustness spec (see the module's docstring for its file)."""

    name: str
    description: str
    suite: Suite
    estimators: tuple
    perturbations: tuple
    source: str = ""


def _table(pairs) -> dict:
    """The scenario table that sets each (dotted knob, value) of ``pairs``."""
    from .experiments import with_dotted
    out: dict = {}
    for knob, v in pairs:
        out = with_dotted(out, knob, v, field="perturbation.knob")
    return out


def perturbed_suite(suite: Suite, p: Perturbation, value) -> Suite:
    """``suite`` with the knob set in every scene's sequence, and its calibration where the
    perturbation is ``calibrated``."""
    from .experiments import merge_tables
    over = p.spec(value)
    scenes = tuple(replace(s, sequence=merge_tables(s.sequence, over),
                           calibration=merge_tables(s.calibration, over) if p.calibrated else s.calibration)
                   for s in suite.scenes)
    return replace(suite, scenes=scenes)


def _perturbation(d, i: int) -> Perturbation:
    where = f"perturbation[{i}]"
    if not isinstance(d, dict):
        raise ConfigError(where, d, "must be a table")
    for k in d:
        if k not in _PERT:
            raise ConfigError(f"{where}.{k}", d[k], f"unknown key; known: {', '.join(sorted(_PERT))}")
    name, knob, values = d.get("name"), d.get("knob"), d.get("values")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}.name", name, "a perturbation needs a name")
    if not isinstance(knob, str) or "." not in knob:
        raise ConfigError(f"{where}.knob", knob, "must be a dotted scenario key, e.g. faults.lamp.flicker_pct")
    if (not isinstance(values, list) or not values
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in values)):
        raise ConfigError(f"{where}.values", values, "must be a non-empty list of numbers")
    clean = d.get("clean", 0.0)
    if isinstance(clean, bool) or not isinstance(clean, (int, float)) or not math.isfinite(clean):
        raise ConfigError(f"{where}.clean", clean, "must be a number: the knob's value in the clean scene")
    dist = [abs(v - clean) for v in values]
    if dist != sorted(dist) or len(set(dist)) != len(dist) or 0.0 in dist:
        raise ConfigError(f"{where}.values", values, f"must move away from the clean value {clean:g}, "
                          "nearest first, each further than the one before")
    cal = d.get("calibrated")
    if not isinstance(cal, bool):
        raise ConfigError(f"{where}.calibrated", cal, "must be true (the calibration scan sees it) or false")
    fixed = d.get("fixed", {})
    if not isinstance(fixed, dict):
        raise ConfigError(f"{where}.fixed", fixed, "must be a table of dotted scenario keys and numbers")
    for k, v in fixed.items():
        if "." not in k or k == knob:
            raise ConfigError(f"{where}.fixed.{k}", v, "must be a dotted scenario key other than the knob, "
                              'quoted in the table: fixed = {"faults.part.striation_step_um" = 0.2}')
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}.fixed.{k}", v, "must be a number")
    return Perturbation(name=name, knob=knob, values=tuple(values), calibrated=cal, clean=float(clean),
                        fixed=tuple(sorted(fixed.items())))


def robustness_from_dict(d: dict, source: str = "") -> RobustnessSpec:
    """A :class:`RobustnessSpec` from a parsed file; every perturbation's knob is tried on
    every scene (a scenario built, nothing rendered), so a bad one is named before any run."""
    from .experiments import scenario_from_spec
    if not isinstance(d, dict):
        raise ConfigError("robustness", d, "must be a table")
    for k in d:
        if k not in _TOP:
            raise ConfigError(k, d[k], f"unknown key of a robustness spec; known: {', '.join(sorted(_TOP))}")
    name = d.get("name")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise ConfigError("name", name, "must be a non-empty name without spaces or slashes")
    suite = load_suite(d.get("suite", "quick"))
    want = d.get("scenes")
    if want is not None:
        if not isinstance(want, list) or not want:
            raise ConfigError("scenes", want, "must be a non-empty list of the suite's scene names")
        suite = replace(suite, scenes=tuple(suite.scene(n) for n in want))
    ests = d.get("estimators")
    if not isinstance(ests, list) or not ests or any(not isinstance(e, str) or ":" not in e for e in ests):
        raise ConfigError("estimators", ests, "must be a non-empty list of 'package.module:Class'")
    raw, other = d.get("perturbation"), d.get("perturbations_of")
    if other is not None:
        if raw is not None:
            raise ConfigError("perturbations_of", other, "a spec takes another's perturbations or "
                              "lists its own, not both")
        if not isinstance(other, str) or not other or other == name:
            raise ConfigError("perturbations_of", other, "must name another robustness spec")
        d_other, _ = read_spec(other, SPEC_DIR, "robustness")
        raw = d_other.get("perturbation")
        if "perturbations_of" in d_other:
            raise ConfigError("perturbations_of", other, "names a spec that takes its perturbations "
                              "from another in turn")
    if not isinstance(raw, list) or not raw:
        raise ConfigError("perturbation", raw, "a robustness spec needs at least one [[perturbation]]")
    perts = tuple(_perturbation(p, i) for i, p in enumerate(raw))
    names = [p.name for p in perts]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError("perturbation.name", dup[0], "appears more than once")
    for i, p in enumerate(perts):
        if p.fixed:
            # the held knobs complete the varied one: alone they must leave each scene clean,
            # or every change would be counted against the wrong cause
            from .experiments import merge_tables
            for s in suite.scenes:
                held = merge_tables(s.sequence, _table(p.fixed))
                if scenario_from_spec(held).to_dict() != scenario_from_spec(s.sequence).to_dict():
                    raise ConfigError(f"perturbation[{i}].fixed", dict(p.fixed),
                                      f"changes scene {s.name} on its own: hold only knobs that act "
                                      f"with {p.knob}")
        for v in p.values:
            for s in perturbed_suite(suite, p, v).scenes:
                try:
                    scenario_from_spec(s.sequence)
                except ConfigError as exc:
                    raise ConfigError(f"perturbation[{i}] ({p.name} = {v}, scene {s.name})", exc.field,
                                      str(exc)) from None
    return RobustnessSpec(name=name, description=str(d.get("description", "")), suite=suite,
                          estimators=tuple(ests), perturbations=perts, source=source)


def list_robustness() -> list[str]:
    """The robustness specs shipped with the bench, by name."""
    return shipped(SPEC_DIR)


def load_robustness(path_or_name: str | Path) -> RobustnessSpec:
    """A robustness spec from a TOML file, or a shipped one by name."""
    d, p = read_spec(path_or_name, SPEC_DIR, "robustness")
    suite = d.get("suite")
    if isinstance(suite, str) and (p.parent / suite).is_file():
        d["suite"] = str(p.parent / suite)      # a suite file beside the spec
    return robustness_from_dict(d, source=str(p))


def _median_headline(rec: dict, scene: str, key: str):
    heads = (rec["scenes"].get(scene) or {}).get("headlines") or []
    v = [h.get(key) for h in heads if h.get(key) is not None]
    return float(np.median(v)) if v else None


def _breaks(spec: RobustnessSpec, floors: dict) -> list[dict]:
    """Per estimator, scene, floor and perturbation: the smallest magnitude that breaks the
    floor (None where every magnitude tried holds it), and whether the clean scene met it."""
    out = []
    for est in spec.estimators:
        for s in spec.suite.scenes:
            for key in s.floors:
                clean = floors.get((est, "clean", None, s.name, key))
                if clean is None:
                    continue
                for p in spec.perturbations:
                    broken = next((v for v in p.values
                                   if not floors.get((est, p.name, v, s.name, key), {}).get("met", True)), None)
                    out.append({"estimator": est, "scene": s.name, "floor": key, "value": s.floors[key],
                                "perturbation": p.name, "clean_met": clean["met"], "breaks_at": broken,
                                "largest_tried": p.values[-1]})
    return out


def run_robustness(spec: RobustnessSpec, *, estimators=None, out: str | Path = "results/robustness",
                   cache: str | Path = "cache", workers: int | None = None, progress: bool = True) -> Path:
    """Run every estimator of ``spec`` (or ``estimators``) on the clean and every perturbed
    scene; write ``robustness.json``, ``robustness.md`` and ``robustness.png`` into
    ``out/<name>/``; return the markdown's path.

    Renders are cached (``cache``): a stopped run resumes where its frames stopped.
    """
    from .regression import compare
    from .regression.record import record
    from .runs import floors_met
    ests = tuple(estimators) if estimators else spec.estimators
    rows, floors, scores = [], {}, {}

    def keep(est, pname, v, rec, rep=None):
        for s in spec.suite.scenes:
            for key in METRICS:
                scores[(est, pname, v, s.name, key)] = _median_headline(rec, s.name, key)
            heads = (rec["scenes"].get(s.name) or {}).get("headlines") or []
            for key, f in floors_met(heads, s.floors).items():
                floors[(est, pname, v, s.name, key)] = f
        for r in (rep or {}).get("rows", []):
            rows.append({"estimator": est, "perturbation": pname, "value": v, **r})

    for est in ests:
        clean = record(est, spec.suite, cache=cache, workers=workers, progress=progress)
        keep(est, "clean", None, clean)
        for p in spec.perturbations:
            for v in p.values:
                rec = record(est, perturbed_suite(spec.suite, p, v), cache=cache, workers=workers,
                             progress=progress)
                keep(est, p.name, v, rec, compare(clean, rec, spec.suite))
    spec_run = replace(spec, estimators=ests)
    breaks = _breaks(spec_run, floors)
    outdir = Path(out) / spec.name
    outdir.mkdir(parents=True, exist_ok=True)
    body = {"name": spec.name, "description": spec.description, "suite": spec.suite.name,
            "scenes": [s.name for s in spec.suite.scenes], "estimators": list(ests),
            "perturbations": [{"name": p.name, "knob": p.knob, "values": list(p.values),
                               "calibrated": p.calibrated, "clean": p.clean, "fixed": dict(p.fixed)}
                              for p in spec.perturbations],
            "scores": [{"estimator": k[0], "perturbation": k[1], "value": k[2], "scene": k[3], "metric": k[4],
                        "median": v} for k, v in scores.items()],
            "changes": rows, "floor_breaks": breaks}
    (outdir / "robustness.json").write_text(json.dumps(body, indent=1, default=_json_default) + "\n")
    figs = _figures(outdir, body, spec_run)
    md = outdir / "robustness.md"
    md.write_text(_markdown(body, figs))
    return md


def _figures(outdir: Path, body: dict, spec: RobustnessSpec) -> dict:
    """Per scene, its first floor's metric (or the stage z RMSE) against each
    perturbation's magnitude, a line per estimator: robustness_<scene>.png."""
    from .plots import magnitude_figure
    from .runs import HEADLINES
    score = {(r["estimator"], r["perturbation"], r["value"], r["scene"], r["metric"]): r["median"]
             for r in body["scores"]}
    out = {}
    for s in spec.suite.scenes:
        m = next(iter(s.floors), "depth_rmse_um")
        panels = []
        for p in spec.perturbations:
            x = np.array([p.clean] + [float(v) for v in p.values])
            lines = {}
            for e in spec.estimators:
                y = [score.get((e, "clean", None, s.name, m))] + [score.get((e, p.name, v, s.name, m))
                                                                   for v in p.values]
                lines[e.split(":")[-1]] = (x, np.array([np.nan if v is None else v for v in y], float))
            panels.append({"label": p.name + (" (calibrated)" if p.calibrated else ""),
                           "xlabel": p.knob.split(".")[-1], "unit": f"{m} ({HEADLINES[m][2]})",
                           "floor": s.floors.get(m), "lines": lines})
        path = magnitude_figure(outdir / f"robustness_{s.name}.png", panels,
                                title=f"{s.name}: {HEADLINES[m][1]} against each perturbation's magnitude")
        out[s.name] = path.name
    return out


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x).__name__)


def _f(x, nd=3):
    return "-" if x is None else f"{x:.{nd}g}"


def _markdown(body: dict, figures: dict) -> str:
    """One table per scene and metric (perturbation x magnitude against estimators, each
    cell the median score and its paired change), then the floors' breaking magnitudes."""
    ests, scenes = body["estimators"], body["scenes"]
    score = {(r["estimator"], r["perturbation"], r["value"], r["scene"], r["metric"]): r["median"]
             for r in body["scores"]}
    change = {(r["estimator"], r["perturbation"], r["value"], r["scene"], r["metric"]): r
              for r in body["changes"]}
    short = {e: e.split(":")[-1] for e in ests}
    L = [f"# Robustness `{body['name']}`", "", body["description"], "",
         f"Suite `{body['suite']}`, scenes {', '.join(scenes)}. Each cell: the median over the "
         "runs (click seeds) of the perturbed scene's score, and in brackets its change from the "
         "clean scene, paired frame by frame, with its interval; **bold** where the interval "
         "excludes zero and the change is at least the suite's minimum effect ('worse' or "
         "'better'). The perturbation arrives before the calibration where it says *calibrated*, "
         "after it otherwise.", ""]
    for s, fig in figures.items():
        L += [f"![{s}]({fig})", ""]
    metrics = [m for m in METRICS if m != "invalid_fraction"]
    for s in scenes:
        for m in metrics:
            if all(score.get((e, "clean", None, s, m)) is None for e in ests):
                continue
            L += [f"## {s}: {m}", "", "| perturbation | " + " | ".join(short[e] for e in ests) + " |",
                  "|---|" + "---:|" * len(ests)]
            L.append("| clean | " + " | ".join(_f(score.get((e, "clean", None, s, m))) for e in ests) + " |")
            for p in body["perturbations"]:
                for v in p["values"]:
                    cells = []
                    for e in ests:
                        c = change.get((e, p["name"], v, s, m), {})
                        sc = _f(score.get((e, p["name"], v, s, m)))
                        if c.get("change") is None:
                            cells.append(sc)
                            continue
                        txt = f"{_f(c['change'], 2)} [{_f(c['low'], 2)}, {_f(c['high'], 2)}]"
                        if c["verdict"] in ("worse", "better"):
                            txt = f"**{txt}**"
                        cells.append(f"{sc} ({txt})")
                    cal = ", calibrated" if p["calibrated"] else ""
                    L.append(f"| {p['name']} = {v:g}{cal} | " + " | ".join(cells) + " |")
            L.append("")
    if body["floor_breaks"]:
        L += ["## Where each paper floor breaks", "",
              "The smallest magnitude tried at which not every run meets the floor; 'holds' where "
              "every magnitude up to the largest tried keeps it; 'missed clean' where the clean "
              "scene already misses it.", "",
              "| estimator | scene | floor | " + " | ".join(p["name"] for p in body["perturbations"]) + " |",
              "|---|---|---|" + "---|" * len(body["perturbations"])]
        groups = {}
        for b in body["floor_breaks"]:
            groups.setdefault((b["estimator"], b["scene"], b["floor"], b["value"], b["clean_met"]), {})[
                b["perturbation"]] = b
        for (e, s, f, val, met), by in groups.items():
            cells = []
            for p in body["perturbations"]:
                b = by.get(p["name"])
                if not met:
                    cells.append("missed clean")
                elif b is None or b["breaks_at"] is None:
                    cells.append(f"holds to {b['largest_tried']:g}" if b else "-")
                else:
                    cells.append(f"breaks at {b['breaks_at']:g}")
            L.append(f"| {short[e]} | {s} | {f} < {val:g} | " + " | ".join(cells) + " |")
        L.append("")
    return "\n".join(L)
