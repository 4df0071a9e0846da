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
           "METRICS", "Suite", "list_suites", "load_suite", "regress"]


def regress(estimator, suite, baseline, *, options=None, cache="cache", workers=None,
            progress=False) -> dict:
    """Rerun ``estimator`` on ``suite``'s frames and compare it with ``baseline``.

    ``suite``: a :class:`Suite`, a path or a shipped name; ``baseline``: a baseline
    file's path or a :func:`read_baseline` dict; ``estimator``: an import path or a
    class/factory (None: the baseline's). Refuses (one line) a baseline of another
    suite or recorded on other frames before anything renders or runs. Returns the
    :func:`compare` report (``exit_status`` of it says pass or fail).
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
    return compare(b, cand, s)
