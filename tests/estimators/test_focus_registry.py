"""The focus-measure registry: codes, metadata, input checks, dtypes, single vs batched."""
import numpy as np
import pytest

import estimators.focus as focus
from estimators.focus import codes, get, measure, measure_windows
from estimators.focus.registry import window_stack
from scenes.errors import ConfigError

PERTUZ_CODES = sorted("ACMO BREN CONT CURV DCTE DCTR GDER GLVA GLLV GLVN GRAE GRAT GRAS HELM "
                      "HISE HISR LAPE LAPM LAPV LAPD SFIL SFRQ TENG TENV VOLA WAVS WAVV WAVR".split())
FAMILIES = {"gradient", "laplacian", "statistics", "transform", "misc"}


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(7)
    return 0.25 + 0.5 * rng.random((48, 64))


@pytest.fixture(scope="module")
def centers():
    # (u, v) = (col, row); 15 px windows wholly inside a 64 x 48 image
    return np.array([[7, 7], [56, 40], [31.6, 23.4], [20, 30], [45, 12]])


def test_all_toolbox_codes_registered():
    assert codes() == PERTUZ_CODES


@pytest.mark.parametrize("code", PERTUZ_CODES)
def test_metadata(code):
    fm = get(code)
    assert fm.code == code and fm.name
    assert "Pertuz" in fm.reference and len(fm.reference) > 40
    assert fm.family in FAMILIES
    assert fm.batched is not None
    assert fm.func.__doc__ and fm.batched.__doc__
    assert fm.sharper_is_higher is (code != "HISE")


def test_get_is_case_insensitive_and_unknown_code_is_clear():
    assert get("glvn") is get("GLVN")
    with pytest.raises(KeyError, match="unknown focus measure 'XXXX'.*GDER"):
        get("XXXX")
    with pytest.raises(KeyError):
        measure("NOPE", np.ones((8, 8)))
    with pytest.raises(KeyError):
        measure_windows("NOPE", np.ones((20, 20)), [[10, 10]])


@pytest.mark.parametrize("code", PERTUZ_CODES)
def test_batched_agrees_with_single(code, image, centers):
    batched = measure_windows(code, image, centers, size=15)
    assert batched.shape == (len(centers),)
    single = []
    for u, v in centers:
        c0, r0 = int(np.rint(u)) - 7, int(np.rint(v)) - 7
        single.append(measure(code, image, region=(r0, r0 + 15, c0, c0 + 15)))
    np.testing.assert_allclose(batched, single, rtol=1e-10, atol=1e-300)
    # the batched form called directly on the stack, too
    stack = window_stack(image, centers, 15)
    fm = get(code)
    np.testing.assert_allclose(fm.batched(stack, **fm.defaults), single, rtol=1e-10)


@pytest.mark.parametrize("code", PERTUZ_CODES)
def test_integer_images_are_not_clipped(code):
    rng = np.random.default_rng(3)
    # a falling ramp plus texture: negative differences everywhere (uint8 arithmetic would wrap)
    ramp = np.linspace(250, 5, 40)[None, :] + rng.integers(0, 5, (32, 40))
    u8 = ramp.astype(np.uint8)
    u16 = (ramp * 200).astype(np.uint16)
    for img in (u8, u16):
        ref = measure(code, img.astype(np.float64))
        assert measure(code, img) == ref
        np.testing.assert_array_equal(measure_windows(code, img, [[20, 16], [10, 9]]),
                                      measure_windows(code, img.astype(np.float64), [[20, 16], [10, 9]]))


def test_uint8_falling_ramp_has_true_gradient():
    img = np.tile(np.arange(200, 0, -3, dtype=np.uint8), (10, 1))   # I(c) = 200 - 3c
    assert measure("GRAS", img) == pytest.approx(9.0)
    assert measure("GRAE", img) == pytest.approx(9.0)
    assert measure("SFRQ", img) == pytest.approx(3.0)


@pytest.mark.parametrize("code", PERTUZ_CODES)
def test_bad_images_raise(code):
    good = np.ones((20, 20))
    bad = good.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        measure(code, bad)
    with pytest.raises(ValueError, match="NaN"):
        measure_windows(code, bad, [[10, 10]])
    inf = good.copy()
    inf[0, 0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        measure(code, inf)
    with pytest.raises(ValueError, match="2-D"):
        measure(code, np.ones((4, 20, 20)))
    with pytest.raises(ValueError, match="2-D"):
        measure(code, np.ones(20))
    with pytest.raises(ValueError, match="empty"):
        measure(code, np.ones((0, 5)))
    with pytest.raises(ValueError, match="dtype"):
        measure(code, np.ones((10, 10), dtype=complex))


def test_window_off_the_image_raises(image):
    with pytest.raises(ValueError, match=r"centers\[1\].*falls off"):
        measure_windows("GLVN", image, [[30, 20], [60, 20]], size=15)
    with pytest.raises(ValueError, match="falls off"):
        measure_windows("GDER", image, [[3, 3]], size=15)
    with pytest.raises(ValueError, match="centers"):
        measure_windows("GDER", image, [[np.nan, 3]], size=15)
    with pytest.raises(ValueError, match="size"):
        measure_windows("GDER", image, [[30, 20]], size=1)


def test_region_outside_raises(image):
    with pytest.raises(ValueError, match="region"):
        measure("TENG", image, region=(0, 100, 0, 10))
    with pytest.raises(ValueError, match="region"):
        measure("TENG", image, region=(10, 5, 0, 10))


@pytest.mark.parametrize("code, shape, what", [
    ("DCTE", (7, 20), "8x8"), ("DCTR", (20, 7), "8x8"), ("TENG", (2, 9), "3x3"),
    ("GLLV", (4, 30), "5x5"), ("HELM", (30, 4), "5x5"), ("WAVR", (7, 7), "3 level"),
    ("GRAE", (1, 9), "2x2"), ("BREN", (2, 2), "3x3"),
])
def test_too_small_image_for_operator_raises(code, shape, what):
    with pytest.raises(ValueError, match=f"{code} needs.*{what}"):
        measure(code, np.ones(shape))


@pytest.mark.parametrize("code, params, field", [
    ("GDER", {"sigma": -1.0}, "sigma"), ("SFIL", {"sigma": 0.0}, "sigma"),
    ("SFIL", {"n_angles": 0}, "n_angles"), ("GLLV", {"local_size": 4}, "local_size"),
    ("HELM", {"local_size": 1}, "local_size"), ("DCTE", {"block": 1}, "block"),
    ("WAVS", {"wavelet": "sym4"}, "wavelet"), ("WAVR", {"wavelet": "db11"}, "wavelet"),
    ("WAVR", {"levels": 0}, "levels"), ("HISE", {"bins": 1}, "bins"),
    ("HISE", {"value_range": (1.0, 0.0)}, "value_range"), ("LAPE", {"alpha": 2.0}, "alpha"),
    ("GRAT", {"threshold": -1.0}, "threshold"), ("GLVN", {"mean_power": -1}, "mean_power"),
])
def test_bad_parameters_raise_config_error(code, params, field):
    with pytest.raises(ConfigError, match=field) as info:
        measure(code, np.ones((40, 40)), **params)
    assert info.value.field == field


def test_batched_rejects_non_stack():
    with pytest.raises(ValueError, match=r"\(K, S, S\)"):
        get("TENG").batched(np.ones((15, 15)))


def test_public_api_kept():
    for name in ("measure", "measure_windows", "measure_frames", "get", "codes", "register", "FocusMeasure",
                 "FOCUS_MEASURES"):
        assert hasattr(focus, name)
    with pytest.raises(ValueError, match="registered twice"):
        focus.register(get("GDER"))


def test_only_scored_pixels_are_checked(image):
    img = image.copy()
    img[0, 0] = np.nan                                # outside both the windows and the region
    np.testing.assert_array_equal(measure_windows("GLVN", img, [[30, 20]]),
                                  measure_windows("GLVN", image, [[30, 20]]))
    assert measure("TENG", img, region=(10, 40, 10, 50)) == measure("TENG", image, region=(10, 40, 10, 50))
    with pytest.raises(ValueError, match="NaN"):
        measure("TENG", img)


@pytest.mark.parametrize("code", PERTUZ_CODES)
def test_measure_frames_equals_per_frame(code):
    rng = np.random.default_rng(9)
    frames = (rng.random((5, 30, 34)) * 200).astype(np.uint8)
    per = [measure(code, f, region=(2, 28, 3, 33)) for f in frames]
    np.testing.assert_allclose(focus.measure_frames(code, frames, region=(2, 28, 3, 33), chunk=2),
                               per, rtol=1e-10)


def test_measure_frames_large_frames_and_bad_input():
    rng = np.random.default_rng(10)
    frames = rng.random((3, 100, 120))
    np.testing.assert_allclose(focus.measure_frames("DCTR", frames), [measure("DCTR", f) for f in frames],
                               rtol=1e-12)
    with pytest.raises(ValueError, match="frames"):
        focus.measure_frames("GDER", frames[0])
    with pytest.raises(ValueError, match="empty"):
        focus.measure_frames("GDER", np.ones((0, 5, 5)))
    bad = frames.copy()
    bad[2, 5, 5] = np.nan
    with pytest.raises(ValueError, match=r"frames\[2:3\].*NaN"):
        focus.measure_frames("GDER", bad, chunk=1)
    with pytest.raises(ValueError, match="region"):
        focus.measure_frames("GDER", frames, region=(0, 200, 0, 5))
    with pytest.raises(ConfigError, match="chunk"):
        focus.measure_frames("GDER", frames, chunk=0)


# -- what the registry checks and names, and its loop for operators without a batched form --

def _user_measure(monkeypatch):
    """A user's operator registered with ``func`` only (no batched or frame form): the
    registry's loop over ``func`` is its only path. Mean squared deviation, scaled by 1 + p."""
    fm = focus.FocusMeasure(code="TSTVAR", name="test variance",
                            func=lambda img, p=0.0: float(np.var(img)) * (1.0 + p), defaults={"p": 0.0})
    monkeypatch.setitem(focus.FOCUS_MEASURES, "TSTVAR", fm)
    return fm


def test_an_operator_without_a_batched_form_runs_by_its_func(monkeypatch):
    _user_measure(monkeypatch)
    rng = np.random.default_rng(3)
    img = rng.normal(100.0, 5.0, (40, 50))
    centers = [(10, 12), (30, 25), (40, 30)]
    wins = window_stack(img, centers, 7)
    np.testing.assert_allclose(measure_windows("tstvar", img, centers, size=7, p=1.0),
                               [2 * np.var(w) for w in wins], rtol=1e-12)
    frames = rng.normal(100.0, 5.0, (5, 20, 30))
    np.testing.assert_allclose(focus.measure_frames("TSTVAR", frames, chunk=2),
                               [np.var(f) for f in frames], rtol=1e-12)


def test_measure_frames_covers_every_frame_of_a_long_stack():
    """More frames (20) than rows (10), in chunks of 3: every frame is its own measure(),
    on the frame path (GDER) and the batched one (GLVN)."""
    frames = np.random.default_rng(4).normal(50.0, 3.0, (20, 10, 12))
    for code in ("GDER", "GLVN"):
        np.testing.assert_allclose(focus.measure_frames(code, frames, chunk=3),
                                   [measure(code, f) for f in frames], rtol=1e-12)


def test_measure_frames_names_the_bad_field_and_value():
    frames = np.random.default_rng(5).normal(50.0, 3.0, (6, 12, 12))
    with pytest.raises(ConfigError, match=r"chunk.*0.*must be an integer >= 1"):
        focus.measure_frames("GLVN", frames, chunk=0)
    with pytest.raises(ValueError, match=r"frames: empty stack \(N = 0\)"):
        focus.measure_frames("GLVN", np.ones((0, 5, 5)))
    with pytest.raises(ValueError, match=r"frames\[0\]: empty array"):          # frames of 0 rows
        focus.measure_frames("GLVN", np.ones((2, 0, 5)))
    with pytest.raises(ValueError, match=r"frames\[0\]: unsupported dtype complex"):
        focus.measure_frames("GLVN", np.ones((2, 4, 5), dtype=complex))
    bad = frames.copy()
    bad[4, 3, 3] = np.nan
    with pytest.raises(ValueError, match=r"frames\[4:6\]: contains NaN"):
        focus.measure_frames("GLVN", bad, chunk=2)          # the batched path names its chunk
    with pytest.raises(ValueError, match=r"frames\[4:6\]: contains NaN"):
        focus.measure_frames("GDER", bad, chunk=2)          # and so does the frame path


def test_window_stack_checks_its_centres_and_windows():
    img = np.arange(30 * 40, dtype=float).reshape(30, 40)
    assert window_stack(img, [(5, 5)], 3).shape == (1, 3, 3)          # the smallest window
    np.testing.assert_array_equal(window_stack(img, [(5, 6)], 3)[0], img[5:8, 4:7])
    with pytest.raises(ValueError, match="size: window size 2 must be >= 3"):
        window_stack(img, [(5, 5)], 2)
    for bad, shape in (([1.0, 2.0, 3.0], r"\(1, 3\)"), (np.zeros((0, 2)), r"\(0, 2\)"),
                       (np.zeros((2, 3)), r"\(2, 3\)")):
        with pytest.raises(ValueError, match=rf"centers: expected finite \(K, 2\).*{shape} array$"):
            window_stack(img, bad, 5)
    with pytest.raises(ValueError, match=r"\(2, 2\) array with NaN/inf"):
        window_stack(img, [(5, 5), (np.nan, 5)], 5)
    # a window off one side only (the column, the row, past the right and the bottom edge)
    for c in ((1, 15), (20, 1), (38, 15), (20, 28)):
        with pytest.raises(ValueError, match=rf"centers\[1\] = \({c[0]:.1f}, {c[1]:.1f}\)"):
            window_stack(img, [(20, 15), c], 5)


def test_measure_windows_names_nan_inside_the_windows():
    img = np.random.default_rng(6).normal(50.0, 3.0, (30, 40))
    img[10, 10] = np.nan
    with pytest.raises(ValueError, match=r"image \(inside the windows\): contains NaN"):
        measure_windows("GLVN", img, [(10, 10)], size=5)
    assert np.isfinite(measure_windows("GLVN", img, [(30, 20)], size=5)).all()   # NaN outside
