"""The contour's offset against the stage position: a running median over a stage window."""
import numpy as np
import pytest

from scenes.errors import ConfigError
from estimators.pose import ContourOffsetCurve, fit_contour_offset


def _scan():
    """An up-and-down scan: offset (0.5 s, -0.2 s) px with 1-3 px jumps on every
    fifth frame (the contour taking the next rim) and a frame without contour."""
    s = np.r_[np.arange(-6.0, 6.01, 0.5), np.arange(6.0, -6.01, -0.5)]
    off = np.c_[0.5 * s, -0.2 * s]
    rng = np.random.default_rng(3)
    jumps = np.zeros_like(off)
    jumps[::5] = rng.choice([-3.0, -1.5, 1.5, 3.0], size=(len(s[::5]), 2))
    off = off + jumps
    off[7] = np.nan
    return s, off


def test_running_median_recovers_the_offset_through_jumps():
    s, off = _scan()
    curve = fit_contour_offset(s, off, window_um=1.0)
    assert np.all(np.diff(curve.stage_z) > 0)
    inner = np.abs(curve.stage_z) <= 5.0               # a full window either side
    truth = np.c_[0.5 * curve.stage_z, -0.2 * curve.stage_z]
    assert np.abs(curve.offset_px - truth)[inner].max() < 0.35
    # the jumps would move a mean of the same window by more
    win = np.abs(s[:, None] - curve.stage_z[None, :]) <= 1.0
    ok = np.all(np.isfinite(off), axis=1)
    mean = np.array([off[w & ok].mean(0) for w in win.T])
    assert np.abs(mean - truth)[inner].max() > 0.5
    np.testing.assert_allclose(curve(0.25), [0.125, -0.05], atol=0.3)
    # held at the ends, and the samples counted
    np.testing.assert_allclose(curve(50.0), curve.offset_px[-1])
    np.testing.assert_allclose(curve(-50.0), curve.offset_px[0])
    assert curve.n_samples.max() <= 10 and curve.n_samples.min() >= 3


def test_round_trip_and_bad_input():
    s, off = _scan()
    curve = fit_contour_offset(s, off, window_um=1.5)
    back = ContourOffsetCurve.from_dict(curve.to_dict())
    np.testing.assert_allclose(back.offset_px, curve.offset_px)
    np.testing.assert_allclose(back.stage_z, curve.stage_z)
    assert back.window_um == 1.5
    with pytest.raises(ValueError, match="stage_z"):
        curve(float("nan"))
    d = curve.to_dict()
    with pytest.raises(ConfigError, match="contour_offset"):
        ContourOffsetCurve.from_dict({**d, "offset_px": d["offset_px"][:-1]})
    with pytest.raises(ConfigError, match="increase"):
        ContourOffsetCurve.from_dict({**d, "stage_z": d["stage_z"][::-1]})
    with pytest.raises(ConfigError, match="offset_px"):
        fit_contour_offset(s, off[:, :1])
    with pytest.raises(ConfigError, match="window_um"):
        fit_contour_offset(s, off, window_um=0.0)
    with pytest.raises(ConfigError, match="offset_px"):      # no contour on most frames
        fit_contour_offset(s, np.where(np.arange(len(s))[:, None] < 48, np.nan, off))
