"""The common focus offset C of a rigid object's features (estimators.depth.focus_offset)."""
import numpy as np
import pytest

from estimators.depth import focus_offset
from estimators.depth.focus_offset import TIE_SIGMAS

C_TRUE, H = 1.3, 6.0                          # offset and face separation (um)
ZK = np.r_[np.linspace(-10, 10, 61), np.linspace(10, -10, 61)]   # up and down scan (k s, um)


def _faces(n=8, seed=0):
    """World heights of n top and n bottom features (a small tilt spreads them)."""
    rng = np.random.default_rng(seed)
    spread = rng.uniform(-0.4, 0.4, n)
    return np.r_[H / 2 + spread, -H / 2 + spread]


def _curves(zw, peaks_of, sigma, seed):
    """Window sharpness (T, F): column i peaks where the faces in ``peaks_of[i]`` are in
    focus (k s = C - z_face), 1.5 um wide, plus white noise of ``sigma``."""
    rng = np.random.default_rng(seed)
    phi = np.zeros((len(ZK), len(zw)))
    for i, faces in enumerate(peaks_of):
        for j in faces:
            phi[:, i] += np.exp(-((ZK - (C_TRUE - zw[j])) / 1.5) ** 2)
    return 0.1 + phi + sigma * rng.standard_normal(phi.shape)


def test_both_faces_visible_one_maximum():
    """Every window shows its own feature's face (and the one beneath it): the maximum
    stands out and C is found within the grid's step (26 um / 400)."""
    zw = _faces()
    n = len(zw) // 2
    own_and_beneath = [(i, (i + n) % (2 * n)) for i in range(2 * n)]
    r = focus_offset(_curves(zw, own_and_beneath, 0.01, 1), ZK, zw, fitted=np.arange(n))
    assert r.decided_by == "matched filter" and len(r.candidates) == 1
    assert abs(r.C - C_TRUE) < 0.1


@pytest.mark.parametrize("eps_seed", [0, 1, 2, 3])
def test_one_face_visible_the_fitted_features_decide_whatever_the_rounding(eps_seed):
    """Only the top face shows (a thin synthetic gear): the top and the bottom window of
    each corner hold the same curve, the all-feature score has two maxima a face
    separation apart whose scores differ by rounding alone. The fitted (top) features
    pick the right one, and a 1e-7 relative perturbation of the frames (what another
    CPU's kernels do) cannot flip it: the fitted features' scores differ by about their
    number (8), far beyond the tie band."""
    zw = _faces()
    n = len(zw) // 2
    phi_top = _curves(zw[:n], [(i,) for i in range(n)], 0.01, 2)
    phi = np.c_[phi_top, phi_top]                   # bottom windows = top windows
    phi *= 1 + 1e-7 * np.random.default_rng(eps_seed).standard_normal(phi.shape)
    r = focus_offset(phi, ZK, zw, fitted=np.arange(n))
    assert r.decided_by == "fitted features" and len(r.candidates) == 2
    assert sorted(np.round(np.abs(r.candidates - C_TRUE) / H)) == [0.0, 1.0]
    assert abs(r.C - C_TRUE) < 0.1
    gap = np.ptp(r.fitted_scores)
    assert gap > 0.5 * n and gap > 10 * TIE_SIGMAS * r.noise
    # fitting the bottom features instead takes the other maximum
    r_bot = focus_offset(phi, ZK, zw, fitted=np.arange(n, 2 * n))
    assert abs(r_bot.C - (C_TRUE - H)) < 0.1 or abs(r_bot.C - (C_TRUE + H)) < 0.1


def test_noise_is_the_scatter_of_the_samples():
    """White noise of sigma on curves of unit height: each normalised sample scatters by
    about sigma / (1 + 4 sigma) (the range grows by the extremes), the score by that
    times sqrt(F); measured to within 25 % (the MAD of 120 samples per curve scatters
    by ~10 %)."""
    zw = _faces()
    F, sigma = len(zw), 0.02
    phi = _curves(zw, [(i,) for i in range(F)], sigma, 3)
    r = focus_offset(phi, ZK, zw)
    rng_ = np.ptp(phi, axis=0).mean()
    expected = sigma / rng_ * np.sqrt(F)
    assert r.noise == pytest.approx(expected, rel=0.25)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(T, F\)"):
        focus_offset(np.zeros((5, 3)), np.zeros(4), np.zeros(3))
