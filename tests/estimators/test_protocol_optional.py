"""The optional calls the bench makes of an estimator are declared in estimators.protocol, and
the shipped estimators declare what they offer; an estimator without them is asked nothing."""
from types import SimpleNamespace

import numpy as np

from estimators.protocol import (Estimate, Estimator, FeatureRange, ResetRecord, WorkingRange,
                                 load_estimator)
from simbench.harness import estimator_range


class Minimal:
    """The three calls and nothing else."""

    def calibrate(self, run):
        return {}

    def reset(self, guess):
        pass

    def estimate(self, frame):
        return Estimate()


def test_the_shipped_estimators_declare_what_they_offer():
    glob = load_estimator("estimators.paper:GlobalDepthEstimator")
    local = load_estimator("estimators.paper:LocalDepthEstimator")
    stack = load_estimator("estimators.stack:StackEstimator")
    for est in (glob, local, stack):
        assert isinstance(est, Estimator) and isinstance(est, WorkingRange)
    assert isinstance(local, FeatureRange) and not isinstance(glob, FeatureRange)
    m = Minimal()
    assert isinstance(m, Estimator)
    assert not isinstance(m, WorkingRange) and not isinstance(m, FeatureRange) and not isinstance(m, ResetRecord)
    m.last_reset = {"global_split": 1.0}
    assert isinstance(m, ResetRecord)


def test_an_estimator_without_a_feature_range_is_scored_on_every_estimate():
    class Ranged(Minimal):
        def in_range(self, depth):
            return np.abs(depth) < 1.0
    depth = np.array([[0.5, 2.0], [-0.2, np.nan]])
    result = SimpleNamespace(feature_depth=depth)      # what estimator_range reads of a TrackResult
    assert estimator_range(Minimal(), result) is None
    np.testing.assert_array_equal(estimator_range(Ranged(), result), [[True, False], [True, False]])
