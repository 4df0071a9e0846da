"""Focus-measure operators: reference formulations, analytic values, behaviour under blur."""
import re

import numpy as np
import pytest
from scipy import ndimage

from estimators.focus import codes, get, measure, measure_windows
from estimators.focus.reference import reference_measure, reference_windows
from scenes.errors import ConfigError

ALL = codes()
SIGMAS = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0]


def blur(img, s):
    return img if s == 0 else ndimage.gaussian_filter(img, s, mode="reflect")


@pytest.fixture(scope="module")
def texture():
    """Seeded random texture, slightly smoothed, intensities in [0.2, 0.8]."""
    rng = np.random.default_rng(1)
    t = ndimage.gaussian_filter(rng.random((96, 96)), 0.7)
    return 0.2 + 0.6 * (t - t.min()) / (t.max() - t.min())


@pytest.fixture(scope="module")
def gear_scene():
    """Brightfield-like gear outline: flat background and object, dark/bright rim, faint noise."""
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[:128, :128]
    r = np.hypot(xx - 64, yy - 64)
    rim = 35 + 5 * np.sign(np.sin(8 * np.arctan2(yy - 64, xx - 64)))
    im = np.full((128, 128), 0.6)
    im[r < rim] = 0.55
    im[np.abs(r - rim) < 1.5] = 0.2
    im[np.abs(r - rim - 2.5) < 1.0] = 0.9
    im += rng.normal(0, 0.005, im.shape)
    t = np.linspace(0, 2 * np.pi, 9)[:-1] + 0.2
    centers = np.stack([64 + 40 * np.cos(t), 64 + 40 * np.sin(t)], axis=1)
    return im, centers


# ------------------------------------------------------------------ reference formulations

@pytest.mark.parametrize("code", ALL)
def test_matches_reference_formulation(code):
    rng = np.random.default_rng(11)
    img = 0.3 + rng.random((37, 45))
    centers = [[8, 8], [36.2, 28.7], [22, 18]]
    assert measure(code, img) == pytest.approx(reference_measure(code, img), rel=1e-10, abs=1e-14)
    np.testing.assert_allclose(measure_windows(code, img, centers),
                               reference_windows(code, img, centers), rtol=1e-10, atol=1e-14)


# Operators whose large-image path filters in float32 (for speed), and its tolerance.
FLOAT32_LARGE_PATH = {"GDER": 1e-6}


@pytest.mark.parametrize("code", ALL)
def test_large_image_path_matches_reference(code):
    """Images above 96 x 96 px take the OpenCV filter paths; same values (GDER: to float32 rounding)."""
    rng = np.random.default_rng(13)
    img = 0.3 + rng.random((101, 130))
    rel = FLOAT32_LARGE_PATH.get(code, 1e-10)
    assert measure(code, img) == pytest.approx(reference_measure(code, img), rel=rel, abs=1e-14)


@pytest.mark.parametrize("code, params", [
    ("WAVS", {"wavelet": "db2"}), ("WAVV", {"wavelet": "db3"}), ("WAVR", {"wavelet": "db2", "levels": 2}),
    ("DCTE", {"block": 4}), ("DCTR", {"block": 5}), ("GDER", {"sigma": 2.3}),
    ("SFIL", {"sigma": 1.7, "n_angles": 16}), ("SFIL", {"n_angles": 5}), ("GLLV", {"local_size": 7}), ("HELM", {"local_size": 3}),
    ("HISE", {"bins": 16}), ("HISE", {"bins": 32, "value_range": (0.5, 1.0)}), ("LAPE", {"alpha": 0.0}),
    ("LAPV", {"alpha": 1.0}), ("GRAT", {"threshold": 0.3}), ("GLVN", {"mean_power": 2.0}),
])
def test_matches_reference_with_parameters(code, params):
    rng = np.random.default_rng(12)
    img = 0.3 + rng.random((40, 41))
    assert measure(code, img, **params) == pytest.approx(
        reference_measure(code, img, **params), rel=1e-10, abs=1e-14)
    np.testing.assert_allclose(measure_windows(code, img, [[20, 20], [9, 30]], size=17, **params),
                               reference_windows(code, img, [[20, 20], [9, 30]], size=17, **params),
                               rtol=1e-10, atol=1e-14)


# ------------------------------------------------------------------ analytic values

def test_horizontal_ramp_values():
    a, b = 0.7, 3.0
    img = b + a * np.tile(np.arange(30.0), (20, 1))          # I = b + a * col
    assert measure("GRAS", img) == pytest.approx(a * a)
    assert measure("GRAE", img) == pytest.approx(a * a)
    assert measure("GRAT", img) == pytest.approx(a)
    assert measure("SFRQ", img) == pytest.approx(a)
    assert measure("BREN", img) == pytest.approx((2 * a) ** 2)
    assert measure("TENG", img) == pytest.approx((8 * a) ** 2)   # Sobel gain 2 * (1 + 2 + 1)
    assert measure("TENV", img) == pytest.approx(0.0, abs=1e-9)
    assert measure("CURV", img) == pytest.approx(a)              # p0 = a, no curvature
    assert measure("CONT", img) == pytest.approx(6 * a)          # 3 columns each side, |offset| = a
    assert measure("VOLA", img) == pytest.approx(-a * np.mean(b + a * np.arange(28.0)))
    for code in ("LAPE", "LAPM", "LAPV", "LAPD"):
        assert measure(code, img) == pytest.approx(0.0, abs=1e-12)


def test_checkerboard_values():
    v = np.indices((24, 24)).sum(axis=0) % 2 * 2.0 - 1.0     # +-1 checkerboard
    img = 5.0 + v
    assert measure("LAPM", img) == pytest.approx(8.0)             # |2v + 2v| twice
    assert measure("LAPD", img) == pytest.approx(8.0)             # diagonals agree with the centre
    assert measure("GLVA", img) == pytest.approx(1.0)
    assert measure("ACMO", img) == pytest.approx(1.0)
    assert measure("HISR", img) == pytest.approx(2.0)
    assert measure("GLVN", img) == pytest.approx(1.0 / 5.0)
    assert measure("HISE", img) == pytest.approx(1.0)             # two equally filled levels: 1 bit
    assert measure("CONT", img) == pytest.approx(4 * 2.0)         # 4 edge neighbours differ by 2
    # Haar: every 2x2 block holds +-1 twice -> LH = HL = 0, |HH| = 2 everywhere
    assert measure("WAVS", img) == pytest.approx(2.0)
    assert measure("WAVV", img) == pytest.approx(0.0, abs=1e-24)


def test_sinusoid_statistics():
    A, B = 0.3, 2.0
    c = np.arange(64)
    img = np.tile(B + A * np.sin(2 * np.pi * c / 16), (16, 1))    # 4 full periods
    assert measure("GLVA", img) == pytest.approx(A * A / 2)
    assert measure("GLVN", img) == pytest.approx(A * A / 2 / B)
    assert measure("HISR", img) == pytest.approx(2 * A)
    # mean |sin| over the 16 samples of a period
    assert measure("ACMO", img) == pytest.approx(A * np.mean(np.abs(np.sin(2 * np.pi * c[:16] / 16))))


def test_gder_on_sinusoid_matches_gaussian_transfer():
    """mean (I * Gx)^2 of A sin(w x) is A^2 w^2 exp(-w^2 s^2) / 2 (continuous eq. 3)."""
    A, w, s = 1.0, 2 * np.pi / 16, 1.0
    img = np.tile(A * np.sin(w * np.arange(512)) + 3.0, (8, 1))
    expect = A * A * w * w * np.exp(-(w * s) ** 2) / 2
    assert measure("GDER", img, sigma=s) == pytest.approx(expect, rel=0.01)   # border columns ~1%
    core = measure_windows("GDER", img, [[256, 4]], size=7, sigma=s)          # sanity on a window
    assert core[0] > 0


def test_dcte_is_local_variance_over_mean_squared():
    rng = np.random.default_rng(5)
    blk = 1.0 + rng.random((8, 8))
    assert measure("DCTE", blk) == pytest.approx(np.var(blk) / np.mean(blk) ** 2)


def test_flat_images_score_no_focus():
    flat = np.full((32, 32), 0.4)
    for code in ALL:
        expect = 1.0 if code == "HELM" else 0.0
        assert measure(code, flat) == pytest.approx(expect, abs=1e-12), code


# ------------------------------------------------------------------ invariances

@pytest.mark.parametrize("gain", [0.1, 3.0, 250.0])
def test_glvn_gain(texture, gain):
    """GLVN = var/mean divides out one power of a gain: GLVN(gI) = g GLVN(I);
    with mean_power=2 (var/mean^2) it is invariant to the gain."""
    assert measure("GLVN", gain * texture) == pytest.approx(gain * measure("GLVN", texture), rel=1e-12)
    assert measure("GLVN", gain * texture, mean_power=2) == pytest.approx(
        measure("GLVN", texture, mean_power=2), rel=1e-12)
    c = [[20, 20], [70, 60]]
    np.testing.assert_allclose(measure_windows("GLVN", gain * texture, c, mean_power=2),
                               measure_windows("GLVN", texture, c, mean_power=2), rtol=1e-12)


@pytest.mark.parametrize("code", ["DCTE", "DCTR", "WAVR", "HISE"])
def test_ratio_measures_are_gain_invariant(code, texture):
    assert measure(code, 7.0 * texture) == pytest.approx(measure(code, texture), rel=1e-9)


@pytest.mark.parametrize("code", ["ACMO", "BREN", "CONT", "CURV", "GDER", "GLLV", "GLVA", "GRAE",
                                  "GRAS", "GRAT", "HISE", "HISR", "LAPD", "LAPE", "LAPM", "LAPV",
                                  "SFIL", "SFRQ", "TENG", "TENV", "WAVS", "WAVV"])
def test_offset_invariant_measures(code, texture):
    assert measure(code, texture + 40.0) == pytest.approx(measure(code, texture), rel=1e-8)


# ------------------------------------------------------------------ behaviour under blur

# Measures that do not fall strictly with every blur step on the texture, and why.
NOT_MONOTONE_ON_TEXTURE = {
    # Vollath's F4 is an autocorrelation difference; once blur has removed the
    # fine structure it tends to 0 and its sign follows the local curvature of
    # the remaining intensity, not the focus. It falls up to sigma ~ 2 px.
    "VOLA": "tends to 0 with sign noise beyond sigma = 2 px",
    # Per-image [min, max] bins: the entropy measures the shape of the
    # histogram; blur first makes it Gaussian-like (entropy drops) then the
    # shape stays put while the range shrinks. Registered sharper_is_higher=False
    # for edge scenes (tested below); on a texture with a fixed range it falls.
    "HISE": "measures histogram shape, not spread; direction scene-dependent",
}


@pytest.mark.parametrize("code", ALL)
def test_falls_monotonically_with_blur_on_texture(code, texture):
    imgs = [blur(texture, s) for s in SIGMAS]
    whole = np.array([measure(code, im) for im in imgs])
    centers = [[48, 48], [25, 70], [70, 25], [20, 20]]
    windows = np.array([measure_windows(code, im, centers, size=15) for im in imgs])   # (S, K)
    sign = 1.0 if get(code).sharper_is_higher else -1.0
    if code in NOT_MONOTONE_ON_TEXTURE:
        if code == "VOLA":
            k = SIGMAS.index(2.0) + 1
            assert np.all(np.diff(whole[:k]) < 0)
            assert np.all(np.diff(windows[:k], axis=0) < 0)
            assert np.all(np.abs(whole[k:]) < 0.05 * whole[0])
        else:   # HISE: with a fixed range the texture's entropy falls with blur
            fixed = [measure("HISE", im, value_range=(0, 1)) for im in imgs]
            assert np.all(np.diff(fixed) < 0)
            assert not np.all(np.diff(whole) < 0)   # the adaptive default does not: documented
        return
    assert np.all(np.diff(sign * whole) < 0), whole
    assert np.all(np.diff(sign * windows, axis=0) < 0), windows


@pytest.mark.parametrize("code", [c for c in ALL if c != "VOLA"])
def test_falls_monotonically_with_blur_on_gear_edges(code, gear_scene):
    """15 px windows on the rim of a gear-like brightfield outline (the local method's setting)."""
    im, centers = gear_scene
    vals = np.array([measure_windows(code, blur(im, s), centers, size=15).mean() for s in SIGMAS])
    sign = 1.0 if get(code).sharper_is_higher else -1.0   # HISE rises with blur here
    if code == "HISE":
        # the entropy rises while the blurred edge spreads over the window; once
        # it fills the 15 px window (sigma > 2 px) the histogram stops changing
        # shape and the entropy plateaus near its maximum, log2(225) = 7.8 bits
        k = SIGMAS.index(2.0) + 1
        assert np.all(np.diff(sign * vals[:k]) < 0), vals
        assert np.all(np.abs(np.diff(vals[k - 1:])) < 0.1), vals
        return
    assert np.all(np.diff(sign * vals) < 0), vals


def test_vola_window_sign_is_not_focus(gear_scene):
    """VOLA on edge windows falls, then crosses 0 with blur: why it is excluded above."""
    im, centers = gear_scene
    vals = np.array([measure_windows("VOLA", blur(im, s), centers, size=15).mean() for s in SIGMAS])
    assert np.all(np.diff(vals[:4]) < 0) and vals[-1] < 0 < vals[0]


@pytest.mark.parametrize("code", ALL)
def test_in_focus_frame_scores_best_in_a_stack(code, gear_scene):
    """Through-focus stack: the unblurred frame is the best by the registered direction."""
    im, centers = gear_scene
    stack = [blur(im, s) for s in (2.0, 1.0, 0.0, 1.0, 2.0)]
    fm = get(code)
    v = np.array([measure(code, x, region=(20, 108, 20, 108)) for x in stack])
    best = np.argmax(v) if fm.sharper_is_higher else np.argmin(v)
    if code == "HISE":  # on the whole region the adaptive-range entropy dips first (documented)
        v = np.array([measure_windows(code, x, centers).mean() for x in stack])
        best = np.argmin(v)
    assert best == 2, v


# the smallest image each fixed-stencil operator takes, and the error one pixel short of it
_MINIMUM = [("GRAS", 1, 2, "a horizontal difference"), ("TENG", 3, 3, "a 3x3 Sobel stencil"),
            ("TENV", 3, 3, "a 3x3 Sobel stencil"), ("LAPE", 3, 3, "a 3x3 Laplacian"),
            ("LAPV", 3, 3, "a 3x3 Laplacian"), ("LAPM", 3, 3, "a 3-px second difference"),
            ("LAPD", 3, 3, "a 3x3 diagonal stencil"), ("BREN", 3, 3, "a 2-px step in both directions"),
            ("CONT", 3, 3, "a 3x3 neighbourhood"), ("CURV", 3, 3, "a 3x3 neighbourhood"),
            ("SFRQ", 2, 2, "forward differences"), ("VOLA", 1, 3, "a 2-px horizontal lag"),
            ("DCTR", 8, 8, "one 8x8 DCT block"), ("DCTE", 8, 8, "one 8x8 DCT block")]


@pytest.mark.parametrize("code,rows,cols,why", _MINIMUM)
def test_each_operator_takes_its_smallest_image_and_names_what_is_short(code, rows, cols, why):

    img = np.random.default_rng(1).normal(100.0, 10.0, (rows + 2, cols + 2))
    assert np.isfinite(measure(code, img[:rows, :cols]))
    for r, c in ((rows - 1, cols), (rows, cols - 1)):
        if r < 1 or c < 1:
            continue
        with pytest.raises(ValueError, match=re.escape(f"image: {code} needs at least {rows}x{cols} px "
                                                       f"({why}); got {r}x{c} px")):
            measure(code, img[:r, :c])


def test_hise_checks_its_bins_and_range_naming_the_value():

    img = np.random.default_rng(2).normal(100.0, 10.0, (20, 20))
    assert np.isfinite(measure("HISE", img, bins=2))                  # the fewest bins allowed
    with pytest.raises(ConfigError, match=r"bins.*\b1\b.*must be an integer >= 2"):
        measure("HISE", img, bins=1)
    with pytest.raises(ConfigError, match=r"value_range.*\(5, 5\).*hi > lo"):
        measure("HISE", img, value_range=(5, 5))
