"""Building blocks of the focus measures: DCT basis, Daubechies filters, DWT, box filters."""
import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from scipy.fft import dct

from estimators.focus._common import (box_mean_valid, corr3_valid, daubechies_lowpass, dct_basis,
                                      dwt2_valid_level, local_variance_valid, sobel_valid,
                                      wavelet_filters)
from estimators.focus.operators_transform import dwt2_valid
from scenes.errors import ConfigError


@pytest.mark.parametrize("n", [2, 5, 8, 11])
def test_dct_basis_is_scipy_orthonormal_dct(n):
    C = dct_basis(n)
    np.testing.assert_allclose(C, dct(np.eye(n), norm="ortho", axis=0), atol=1e-14)
    np.testing.assert_allclose(C @ C.T, np.eye(n), atol=1e-14)


def test_db2_closed_form():
    s3 = np.sqrt(3.0)
    expect = np.array([1 + s3, 3 + s3, 3 - s3, 1 - s3]) / (4 * np.sqrt(2.0))
    np.testing.assert_allclose(daubechies_lowpass(2), expect, atol=1e-14)
    np.testing.assert_allclose(daubechies_lowpass(1), [2 ** -0.5, 2 ** -0.5], atol=1e-15)


@pytest.mark.parametrize("N", range(1, 9))
def test_daubechies_orthonormality_and_vanishing_moments(N):
    h = daubechies_lowpass(N)
    assert h.size == 2 * N
    assert h.sum() == pytest.approx(np.sqrt(2.0), abs=1e-12)
    for m in range(N):                          # <h, h shifted by 2m> = delta_m
        assert np.dot(h[:h.size - 2 * m], h[2 * m:]) == pytest.approx(float(m == 0), abs=1e-10)
    _, g = wavelet_filters(f"db{N}")
    n = np.arange(g.size)
    for p in range(N):                          # highpass kills polynomials of degree < N
        assert np.dot(g, n.astype(float) ** p) == pytest.approx(0.0, abs=1e-7 * (g.size ** p))


def test_db6_first_taps():
    # PyWavelets' db6 rec_lo starts 0.11154074335008017, 0.4946238903983854
    np.testing.assert_allclose(daubechies_lowpass(6)[:2], [0.11154074335008017, 0.4946238903983854],
                               atol=1e-12)


def test_bad_wavelet_names():
    for name in ("sym4", "db0", "db11", "coif1", "dbx"):
        with pytest.raises(ConfigError, match="wavelet"):
            wavelet_filters(name)


def test_haar_dwt_on_blocks():
    rng = np.random.default_rng(0)
    a = rng.random((1, 6, 8))
    h, g = wavelet_filters("haar")
    LL, LH, HL, HH = dwt2_valid_level(a, h, g)
    b = a[0].reshape(3, 2, 4, 2)                 # (block row, r, block col, c)
    np.testing.assert_allclose(LL[0], b.sum(axis=(1, 3)) / 2)
    # LH: lowpass along rows, highpass along columns -> (left - right) / 2 with g = [1, -1]/sqrt2
    # reversed for convolution: coefficient = (x[2n+1] * g[0] + x[2n] * g[1]) ...
    col_diff = (b[:, :, :, 1] - b[:, :, :, 0]).sum(axis=1) / 2
    np.testing.assert_allclose(np.abs(LH[0]), np.abs(col_diff))
    row_diff = (b[:, 1, :, :] - b[:, 0, :, :]).sum(axis=-1) / 2
    np.testing.assert_allclose(np.abs(HL[0]), np.abs(row_diff))
    # energy is preserved by the orthonormal Haar transform on even-sized input
    energy = sum(np.sum(x ** 2) for x in (LL, LH, HL, HH))
    assert energy == pytest.approx(np.sum(a ** 2))


def test_multilevel_dwt_shapes_and_minimum_size():
    a = np.ones((2, 15, 15))
    approx, details = dwt2_valid(a, "haar", 3)
    assert [d[0].shape for d in details] == [(2, 7, 7), (2, 3, 3), (2, 1, 1)]
    assert approx.shape == (2, 1, 1)
    # 4 taps: level 3 needs 4 coefficients at level 2, 10 at level 1, 22 px
    with pytest.raises(ValueError, match="needs at least 22x22"):
        dwt2_valid(np.ones((1, 21, 40)), "db2", 3)
    approx, _ = dwt2_valid(np.ones((1, 22, 22)), "db2", 3)
    assert approx.shape == (1, 1, 1)


@pytest.mark.parametrize("shape", [(3, 20, 17), (1, 100, 110)])   # cumsum path, cv2 path
def test_box_filters_against_sliding_windows_with_large_offset(shape):
    rng = np.random.default_rng(4)
    a = 1e6 + rng.random(shape)                 # offset would ruin a naive E[x^2] - E[x]^2
    w = sliding_window_view(a, (5, 5), axis=(-2, -1))
    np.testing.assert_allclose(box_mean_valid(a, 5), w.mean(axis=(-2, -1)), rtol=1e-14)
    np.testing.assert_allclose(local_variance_valid(a, 5), w.var(axis=(-2, -1)), rtol=1e-8)


def test_corr3_and_sobel():
    rng = np.random.default_rng(5)
    a = rng.random((2, 9, 11))
    k = rng.random((3, 3))
    w = sliding_window_view(a, (3, 3), axis=(-2, -1))
    np.testing.assert_allclose(corr3_valid(a, k), np.einsum("kijab,ab->kij", w, k), rtol=1e-13)
    sx = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], float)
    gx, gy = sobel_valid(a)
    np.testing.assert_allclose(gx, corr3_valid(a, sx), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(gy, corr3_valid(a, sx.T), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("shape", [(3, 15, 15), (2, 97, 50), (1, 120, 160), (1, 5, 40)])
@pytest.mark.parametrize("sigma", [0.6, 1.0, 2.5])
def test_gaussian_gradient_matrix_and_cv2_paths_match_scipy(shape, sigma):
    from scipy import ndimage
    from estimators.focus.operators_gradient import gaussian_gradient
    a = np.random.default_rng(6).random(shape)
    gx, gy = gaussian_gradient(a, sigma)
    ex = ndimage.gaussian_filter(a, (0, sigma, sigma), order=(0, 0, 1), mode="nearest")
    ey = ndimage.gaussian_filter(a, (0, sigma, sigma), order=(0, 1, 0), mode="nearest")
    np.testing.assert_allclose(gx, ex, atol=1e-14)
    np.testing.assert_allclose(gy, ey, atol=1e-14)


def test_gaussian_derivative_taps_are_not_renormalised():
    from estimators.focus.operators_gradient import gaussian_kernels
    g, dg = gaussian_kernels(1.0)
    x = np.arange(-4, 5)
    assert g.sum() == pytest.approx(1.0)
    assert dg.sum() == pytest.approx(0.0, abs=1e-15)          # the toolbox divides by this
    assert np.dot(dg, x) == pytest.approx(1.0, rel=1e-4)      # unit ramp -> unit slope (4-sigma cut)
