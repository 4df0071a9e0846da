"""GDER on frames: the float32 fast path agrees with the float64 definition (paper eq. 3).

Images with a side above 96 px (frames, a frame's region) are filtered in
float32 with cached per-thread buffers; these tests pin the value to the
float64 Gaussian-derivative definition (scipy, same 4-sigma truncation) to
float32 rounding, and check the exact/fallback/thread-safety claims of
:func:`estimators.focus.operators_gradient.gder`.
"""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy import ndimage

from estimators.focus import get, measure, measure_frames, measure_windows
from estimators.focus.operators_gradient import (_BUFFERS, _MAX_SHAPES, _gaussian_kernels32,
                                                 gaussian_kernels)

H, W = 480, 640
F32_REL = 1e-6           # float32 rounding of taps, centred data and the filter sums (~1e-7 seen)


def gder64(img, sigma):
    """The float64 definition: replicate border, Gaussian truncated at 4 sigma (scipy's default)."""
    a = np.asarray(img, dtype=np.float64)
    gx = ndimage.gaussian_filter(a, sigma, order=(0, 1), mode="nearest")
    gy = ndimage.gaussian_filter(a, sigma, order=(1, 0), mode="nearest")
    return float(np.mean(gx * gx + gy * gy))


@pytest.fixture(scope="module")
def base():
    rng = np.random.default_rng(21)
    b = ndimage.gaussian_filter(rng.random((H, W)), 1.5)
    return (b - b.min()) / np.ptp(b)


@pytest.fixture(scope="module")
def frame16(base):
    """A 12-bit camera-like frame (uint16): offset 1500, contrast 1200, noise 20."""
    rng = np.random.default_rng(22)
    return np.clip(1500 + 1200 * base + rng.normal(0, 20, base.shape), 0, 4095).astype(np.uint16)


ROI = (100, 380, 180, 460)


@pytest.mark.parametrize("sigma", [1.0, 2.5, 2.3])
@pytest.mark.parametrize("region", [None, ROI, (0, 480, 3, 100)])
def test_frame_matches_float64_definition(frame16, base, sigma, region):
    crop = (slice(None), slice(None)) if region is None else \
        (slice(region[0], region[1]), slice(region[2], region[3]))
    for img in (frame16, frame16.astype(np.float64), 0.1 + 0.8 * base):
        assert measure("GDER", img, region=region, sigma=sigma) == pytest.approx(
            gder64(img[crop], sigma), rel=F32_REL)


@pytest.mark.parametrize("sigma", [1.0, 2.5])
def test_defocused_frame_on_a_large_offset(base, sigma):
    """Faint gradients on a bright background: float32 without centring is off by ~1e-3 here."""
    img = 2000.0 + 0.01 * ndimage.gaussian_filter(base, 4.0)
    assert measure("GDER", img, sigma=sigma) == pytest.approx(gder64(img, sigma), rel=F32_REL)
    assert measure("GDER", img + 5e4, sigma=sigma) == pytest.approx(gder64(img, sigma), rel=F32_REL)


def test_integer_frames_convert_exactly(frame16):
    """8/16-bit frames and their float64 copies give the same value to the bit."""
    for img in (frame16, (frame16 // 16).astype(np.uint8), frame16.astype(np.int16) - 3000):
        for sigma in (1.0, 2.5):
            assert measure("GDER", img, sigma=sigma) == measure("GDER", img.astype(np.float64), sigma=sigma)
            assert measure("GDER", img, region=ROI, sigma=sigma) == \
                measure("GDER", img.astype(np.float64), region=ROI, sigma=sigma)
    for img in (frame16.astype(np.int32) * 5000, frame16 > 2100):     # beyond 2^24; bool
        assert measure("GDER", img) == pytest.approx(gder64(img, 1.0), rel=F32_REL)


def test_batched_frames_and_windows_agree_with_single(frame16):
    frames = np.stack([frame16, np.roll(frame16, 7, axis=1), frame16[::-1].copy()])
    per = [measure("GDER", f, region=ROI, sigma=2.5) for f in frames]
    np.testing.assert_array_equal(measure_frames("GDER", frames, region=ROI, chunk=2, sigma=2.5), per)
    # windows above 96 px take the same per-image code in the batched form
    centers = [[320, 240], [150.4, 120.6]]
    wins = measure_windows("GDER", frame16, centers, size=101, sigma=2.5)
    single = [measure("GDER", frame16.astype(np.float64), region=(v - 50, v + 51, u - 50, u + 51), sigma=2.5)
              for u, v in ((320, 240), (150, 121))]
    np.testing.assert_array_equal(wins, single)
    stack = np.stack([frame16[190:291, 270:371], frame16[71:172, 100:201]]).astype(np.float64)
    np.testing.assert_array_equal(get("GDER").batched(stack, sigma=2.5), single)


def test_nan_and_inf_in_a_frame_raise(frame16):
    img = frame16.astype(np.float64)
    img[5, 3] = np.nan                                  # off the centring subsample grid
    with pytest.raises(ValueError, match="NaN"):
        measure("GDER", img)
    with pytest.raises(ValueError, match=r"frames\[2:4\].*NaN"):
        measure_frames("GDER", np.stack([frame16, frame16, img]), chunk=2)
    assert measure("GDER", img, region=ROI) == measure("GDER", frame16, region=ROI)   # outside: not read
    img[5, 3] = -np.inf
    with pytest.raises(ValueError, match="infinite"):
        measure("GDER", img)
    img[0, 0] = np.nan                                  # on the grid
    with pytest.raises(ValueError, match="NaN"):
        measure("GDER", img)


def test_out_of_float32_range_falls_back_to_float64(base):
    # one pixel beyond float32's range, missed by the centring subsample: float32 overflows
    img = 0.1 + 0.8 * base
    img[3, 5] = 1e39
    assert measure("GDER", img) == pytest.approx(gder64(img, 1.0), rel=1e-10)
    for scale in (1e-34, 1e34):                         # spreads outside 1e-30 .. 1e30
        img = scale * (0.1 + 0.8 * base)
        assert measure("GDER", img, sigma=2.5) == pytest.approx(gder64(img, 2.5), rel=1e-10)


def test_float32_taps_are_the_float64_taps():
    """Same truncation radius int(4 sigma + 0.5) and the same taps, rounded."""
    for sigma in (1.0, 2.5):
        g, dg = gaussian_kernels(sigma)
        g32, dg32 = _gaussian_kernels32(sigma)
        assert g32.size == dg32.size == 2 * int(4 * sigma + 0.5) + 1
        np.testing.assert_allclose(g32, g, rtol=1e-7)
        np.testing.assert_allclose(dg32, dg, rtol=1e-7)
        np.testing.assert_array_equal(dg32, -dg32[::-1])


def test_buffers_are_reused_per_shape_and_bounded(frame16):
    measure("GDER", frame16)
    bufs = _BUFFERS.by_shape[frame16.shape]
    measure("GDER", frame16, sigma=2.5)
    assert _BUFFERS.by_shape[frame16.shape] is bufs
    for k in range(_MAX_SHAPES + 2):
        measure("GDER", frame16, region=(0, 100 + k, 0, 200))
    assert len(_BUFFERS.by_shape) == _MAX_SHAPES


def test_concurrent_threads_give_the_sequential_values(frame16):
    jobs = [(np.roll(frame16, 13 * k, axis=k % 2), None if k % 3 else ROI, 1.0 + 0.5 * (k % 4))
            for k in range(24)]
    expect = [measure("GDER", f, region=r, sigma=s) for f, r, s in jobs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda j: measure("GDER", j[0], region=j[1], sigma=j[2]), jobs * 3))
    assert got == expect * 3
