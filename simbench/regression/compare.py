"""Compare a candidate run with a baseline, metric by metric and scene by scene.

:func:`compare` pairs each scene's per-frame errors (same frames, same click
seeds) and asks :mod:`simbench.regression.paired` for the change of each
metric's summary with its interval. The intervals share the suite's
family-wise false-alarm rate by Bonferroni: with k comparisons in the table,
each interval is two-sided at level 1 - false_alarm / k, so that an unchanged
estimator gets any verdict other than "same" with at most that probability
(for errors that are exchangeable between the runs). The suite's floors are
checked on the candidate's runs (every run must meet them, as
:func:`simbench.runs.floors_met` says). :func:`exit_status` is 1 on any
regression or missed floor; :func:`to_markdown` writes the table.
"""
from __future__ import annotations

from ..runs import HEADLINES, floors_met
from .paired import BETTER, SAME, WORSE, paired_change, verdict
from .suite import METRICS, Suite

__all__ = ["compare", "exit_status", "to_markdown", "NEW", "LOST"]

#: verdicts of a metric estimated on one side only
NEW, LOST = "new", "no longer estimated"


def _statistic(metric: str) -> str:
    return "mean" if metric == "invalid_fraction" else "rmse"


def _pairs(baseline: dict, candidate: dict, suite: Suite):
    """(scene, metric, base errors or None, cand errors or None) in the suite's order, plus
    rows of scenes that fail on one side or both."""
    pairs, failures = [], []
    for s in suite.scenes:
        b, c = baseline["scenes"].get(s.name, {}), candidate["scenes"].get(s.name, {})
        if b.get("failed") or c.get("failed"):
            v = SAME if b.get("failed") and c.get("failed") else (WORSE if c.get("failed") else BETTER)
            failures.append({"scene": s.name, "metric": "runs", "verdict": v,
                             "baseline": b.get("failed"), "candidate": c.get("failed")})
            continue
        be, ce = b.get("errors") or {}, c.get("errors") or {}
        for m in METRICS:
            if m in be or m in ce:
                pairs.append((s.name, m, be.get(m), ce.get(m)))
    return pairs, failures


def compare(baseline: dict, candidate: dict, suite: Suite, *, n_boot: int = 10000) -> dict:
    """The comparison of ``candidate`` with ``baseline`` (both :func:`record`-shaped) on
    ``suite``: rows (scene, metric, summaries, change, interval, minimum effect, verdict),
    the floors the candidate misses, and the number of regressions."""
    pairs, rows = _pairs(baseline, candidate, suite)
    k = max(1, sum(1 for _, _, b, c in pairs if b is not None and c is not None))
    level = 1.0 - suite.false_alarm / k
    for scene, m, b, c in pairs:
        row = {"scene": scene, "metric": m, "unit": HEADLINES[m][2], "min_effect": suite.min_effect[m]}
        if b is None or c is None:
            row["verdict"] = NEW if b is None else LOST
        else:
            ch = paired_change(b, c, statistic=_statistic(m), level=level, n_boot=n_boot)
            row.update(ch, verdict=verdict(ch, suite.min_effect[m]))
        rows.append(row)
    floors = []
    for s in suite.scenes:
        rec = candidate["scenes"].get(s.name, {})
        heads = rec.get("headlines") or []
        scored = {key: f for key, f in s.floors.items() if any(h.get(key) is not None for h in heads)}
        for key, f in floors_met(heads, scored).items():
            floors.append({"scene": s.name, "metric": key, **f})
    regressions = sum(r["verdict"] in (WORSE, LOST) for r in rows)
    missed = sum(not f["met"] for f in floors)
    return {"suite": suite.name, "false_alarm": suite.false_alarm, "comparisons": k, "level": level,
            "baseline": {k_: baseline.get(k_) for k_ in ("estimator", "options", "recorded", "path")},
            "candidate": {k_: candidate.get(k_) for k_ in ("estimator", "options")},
            "rows": rows, "floors": floors, "regressions": regressions, "floors_missed": missed,
            "improvements": sum(r["verdict"] == BETTER for r in rows)}


def exit_status(report: dict) -> int:
    """1 where any metric got worse, stopped being estimated, or a floor is missed; else 0."""
    return 1 if report["regressions"] or report["floors_missed"] else 0


def _num(x, nd=4):
    return "-" if x is None else f"{x:.{nd}g}"


def to_markdown(report: dict) -> str:
    """The comparison as a markdown page: one table of changes, one of floors."""
    b, c = report["baseline"], report["candidate"]
    lines = [f"# Regression check on suite `{report['suite']}`", "",
             f"Baseline: `{b['estimator']}` {b.get('options') or {}} (recorded {b.get('recorded')}, "
             f"{b.get('path')}); candidate: `{c['estimator']}` {c.get('options') or {}}.",
             f"Paired per frame and click seed; intervals two-sided at {100 * report['level']:.3g} % "
             f"({report['comparisons']} comparisons sharing a false-alarm rate of "
             f"{100 * report['false_alarm']:.3g} %); a verdict needs the interval off zero and the "
             "change at least the minimum effect.", "",
             "| scene | metric | baseline | candidate | change [interval] | min effect | verdict |",
             "|---|---|---:|---:|---|---:|---|"]
    for r in report["rows"]:
        if r["metric"] == "runs":
            lines.append(f"| {r['scene']} | runs | {r['baseline'] or 'ran'} | {r['candidate'] or 'ran'} "
                         f"| | | **{r['verdict']}** |")
            continue
        unit = r["unit"]
        iv = (f"{_num(r.get('change'))} [{_num(r.get('low'))}, {_num(r.get('high'))}] {unit}"
              if r.get("change") is not None else "")
        v = r["verdict"]
        lines.append(f"| {r['scene']} | {r['metric']} | {_num(r.get('base'))} | {_num(r.get('cand'))} "
                     f"| {iv} | {r['min_effect']:g} {unit} | {'**' + v + '**' if v != SAME else v} |")
    if report["floors"]:
        lines += ["", "| scene | floor | runs meeting it | met |", "|---|---|---:|---|"]
        for f in report["floors"]:
            lines.append(f"| {f['scene']} | {f['metric']} < {f['floor']:g} | {f['runs_met']} of "
                         f"{f['runs']} | {'yes' if f['met'] else '**no**'} |")
    verdict_line = ("**worse**: " + f"{report['regressions']} regression(s), "
                    f"{report['floors_missed']} floor(s) missed" if exit_status(report)
                    else f"no regression ({report['improvements']} improvement(s))")
    lines += ["", f"Verdict: {verdict_line}.", ""]
    return "\n".join(lines)
