"""Regression testing without hardware: did a change make an estimator worse?

- :mod:`.suite`: the scenes to check on, from a TOML file (``quick``, ``full``);
- :mod:`.record`: run an estimator on a suite, keep its per-frame errors; baselines;
- :mod:`.paired`: the paired block-bootstrap change of a metric and its verdict;
- :mod:`.compare`: the table of changes, the floors, the exit status.

``simbench baseline`` and ``simbench regress`` are the command line;
:func:`simbench.testing.assert_no_regression` is the entry point for pytest.
"""
from .compare import compare, exit_status, to_markdown
from .record import read_baseline, record, write_baseline
from .suite import METRICS, Suite, list_suites, load_suite

__all__ = ["compare", "exit_status", "to_markdown", "read_baseline", "record", "write_baseline",
           "METRICS", "Suite", "list_suites", "load_suite", "regress", "run_regression",
           "errors_figure"]


def regress(estimator, suite, baseline, *, options=None, cache="cache", workers=None,
            progress=False) -> dict:
    """Rerun ``estimator`` on ``suite``'s frames and compare it with ``baseline``: the
    :func:`compare` report of :func:`run_regression`."""
    return run_regression(estimator, suite, baseline, options=options, cache=cache, workers=workers,
                          progress=progress)[2]


def run_regression(estimator, suite, baseline, *, options=None, cache="cache", workers=None,
                   progress=False):
    """Rerun ``estimator`` on ``suite``'s frames and compare it with ``baseline``; returns
    ``(baseline record, candidate record, report)``.

    ``suite``: a :class:`Suite`, a path or a shipped name; ``baseline``: a baseline
    file's path or a :func:`read_baseline` dict; ``estimator``: an import path or a
    class/factory (None: the baseline's). Refuses (one line) a baseline of another
    suite or recorded on other frames before anything renders or runs. Returns the
    :func:`compare` report (``exit_status`` of it says pass or fail) with both records.
    """
    s = suite if isinstance(suite, Suite) else load_suite(suite)
    b = baseline if isinstance(baseline, dict) else read_baseline(baseline, s)
    if b.get("suite") != s.name or b.get("suite_runs_sha256") != s.runs_sha256:
        from scenes.errors import ConfigError
        raise ConfigError("baseline", b.get("path", "?"), f"was recorded on another suite or suite "
                          f"version than {s.name!r}: record a new baseline")
    est = b["estimator"] if estimator is None else estimator
    opts = b.get("options") if (estimator is None and options is None) else options
    cand = record(est, s, options=opts, cache=cache, workers=workers, progress=progress, expect=b)
    return b, cand, compare(b, cand, s)


def errors_figure(path, baseline: dict, candidate: dict, report: dict):
    """The per-frame errors behind each row of ``report`` that has both sides
    (:func:`simbench.plots.paired_errors_figure`), titled with the row's verdict."""
    from ..plots import paired_errors_figure
    panels = []
    for r in report["rows"]:
        b = baseline["scenes"].get(r["scene"], {}).get("errors", {}).get(r["metric"])
        c = candidate["scenes"].get(r["scene"], {}).get("errors", {}).get(r["metric"])
        if b is not None and c is not None:
            panels.append({"label": f"{r['scene']}: {r['metric']} ({r['verdict']})", "unit": r["unit"],
                           "base": b, "cand": c})
    return paired_errors_figure(path, panels, title=f"suite {report['suite']}: per-frame errors, "
                                "baseline against candidate, each click seed")
