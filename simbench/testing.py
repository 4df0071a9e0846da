"""Regression checks for a lab's own test suite (pytest).

Example, in the lab's ``tests/test_no_regression.py``::

    from simbench.testing import assert_no_regression

    def test_my_estimator_is_no_worse():
        assert_no_regression("mylab.depth:MyEstimator", "quick",
                             "baselines/quick/MyEstimator.json", cache="cache")

The baseline is recorded once (``simbench baseline quick --estimator
mylab.depth:MyEstimator --out baselines/quick/MyEstimator.json``) and committed;
the frames render into ``cache`` on the first run and are reused after.
"""
from __future__ import annotations

from .regression import exit_status, regress, to_markdown

__all__ = ["RegressionFound", "assert_no_regression"]


class RegressionFound(AssertionError):
    """A metric got worse, stopped being estimated, or a floor was missed; the message
    is the comparison's markdown table."""


def assert_no_regression(estimator, suite, baseline, *, options=None, cache="cache",
                         workers=None) -> dict:
    """Rerun ``estimator`` on ``suite`` and raise :class:`RegressionFound` (an
    AssertionError, so pytest shows the table) if it is worse than ``baseline``.

    Arguments as :func:`simbench.regression.regress`. Returns the comparison report when
    nothing got worse.
    """
    report = regress(estimator, suite, baseline, options=options, cache=cache, workers=workers)
    if exit_status(report):
        raise RegressionFound(to_markdown(report))
    return report
