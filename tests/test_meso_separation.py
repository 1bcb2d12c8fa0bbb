"""Frequency split and band encoding of seed 4.3 / 4.6 (vhr.meso.separation)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import separation as sep


@pytest.fixture
def np_rng():
    return np.random.default_rng(1234)


def _synthetic(np_rng, n=256):
    """Medium: broad sinusoidal wrinkles (+-1.5 mm); high: band-pass noise pores (0.03 mm rms)."""
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    med = 1.5 * np.sin(2 * np.pi * x / 128 + 0.3) * np.cos(2 * np.pi * y / 160)
    p = cv2.GaussianBlur(np_rng.standard_normal((n, n)), (0, 0), 0.7)
    pores = p - cv2.GaussianBlur(p, (0, 0), 2.0)
    pores *= 0.03 / pores.std()
    return (med + pores).astype(np.float32), med, pores


def test_filter_size_scales_with_resolution():
    assert sep.filter_size(4096) == 29
    assert sep.filter_size(2048) == 15
    assert sep.filter_size(1024) == 7
    assert sep.filter_size(256) == 3
    assert sep.filter_size(64) == 3
    assert sep.filter_size(8192) == 59
    for r in range(1, 9000, 97):
        k = sep.filter_size(r)
        assert k % 2 == 1 and k >= 3 and abs(k - 29 * r / 4096) <= 1.0 or k == 3
    with pytest.raises(InputError, match="'res' must be >= 1"):
        sep.filter_size(0)


def test_split_is_gaussian_and_sums_back(np_rng):
    d, _, _ = _synthetic(np_rng, 64)
    b = sep.split(d, 7)
    assert b.size == 7 and b.low.dtype == np.float32
    np.testing.assert_allclose(b.low, cv2.GaussianBlur(d, (7, 7), 7 / 6, borderType=cv2.BORDER_REFLECT_101),
                               atol=1e-6)
    np.testing.assert_allclose(b.total, d, atol=1e-6)
    # a constant map has no high band; default size from the resolution
    c = sep.split(np.full((32, 32), 2.5, np.float32))
    assert c.size == 3 and np.abs(c.high).max() < 1e-6
    with pytest.raises(InputError, match="'size' must be an odd integer"):
        sep.split(d, 8)
    with pytest.raises(InputError, match="'d' must be finite"):
        sep.split(np.full((8, 8), np.nan, np.float32))


def test_histogram_choice_finds_the_band_gap(np_rng):
    d, med, pores = _synthetic(np_rng)
    ch = sep.choose_filter_size(d, sizes=range(3, 62, 2))
    err = lambda k: np.sqrt(np.mean((sep.split(d, k).high - pores) ** 2)) / pores.std()  # noqa: E731
    # the chosen size separates: D_H is the pores, D_L the wrinkles (Fig. 4.2's narrow spike)
    assert 7 <= ch.size <= 17, ch.size
    assert err(ch.size) < 0.45
    assert err(ch.size) < 0.5 * err(4 * ch.size + 1)    # too large a kernel lets wrinkles leak
    assert err(ch.size) < 0.6 * err(3)                  # too small a kernel misses pores
    i = list(ch.sizes).index(ch.size)
    assert ch.slopes[i] < ch.slopes[0] and ch.slopes[i] < ch.slopes[-8]
    assert ch.hists.shape == (len(ch.sizes), len(ch.hist_edges) - 1)
    assert (ch.hists.sum(axis=1) == d.size).all()
    # the medium band is far broader than the high band at the chosen size (Fig. 4.2)
    assert ch.low_widths[i] > 10 * ch.widths[i]
    # widths read from the histogram agree with the exact quantile
    exact = np.quantile(np.abs(sep.split(d, ch.size).high), 0.99)
    assert abs(ch.widths[i] - exact) < 2e-3 * exact + (ch.hist_edges[1] - ch.hist_edges[0])


def test_histogram_choice_default_candidates(np_rng):
    d, _, pores = _synthetic(np_rng, 128)
    ch = sep.choose_filter_size(d)
    assert ch.sizes[0] == 3 and ch.sizes[-1] <= 64 and ch.size in ch.sizes
    with pytest.raises(InputError, match="'sizes' must be at least 3 odd widths"):
        sep.choose_filter_size(d, sizes=[3, 4, 5])


def test_encoding_round_trip(np_rng):
    enc = sep.Encoding()
    assert enc.high_gain == 64.0 and enc.low_scale_mm == 1.0
    high = (np_rng.standard_normal((64, 64)) * 0.05).astype(np.float32)
    low = np.linspace(-4.0, 4.0, 64 * 64, dtype=np.float32).reshape(64, 64)
    e_low, e_high = sep.encode(sep.Bands(low=low, high=high, size=3), enc)
    assert e_low.dtype == np.float32 and e_high.dtype == np.float32
    assert 0.0 < e_low.min() and e_low.max() < 1.0
    np.testing.assert_array_equal(e_high, high * np.float32(64))
    d_low, d_high = sep.decode(e_low, e_high, enc)
    np.testing.assert_array_equal(d_high, high)             # x64 is exact in binary floating point
    # the sigmoid round trip is float32 round-off times the logit's conditioning 1 / (e (1 - e))
    bound = 2 * np.finfo(np.float32).eps * enc.low_scale_mm * (1 / (1 - e_low.astype(np.float64))) + \
        np.finfo(np.float32).eps * np.abs(low)
    err = np.abs(d_low.astype(np.float64) - low)
    assert (err <= bound).all(), float((err / bound).max())
    assert err.max() < 2e-5
    # another scale
    enc2 = sep.Encoding(low_scale_mm=3.0)
    np.testing.assert_allclose(enc2.decode_low(enc2.encode_low(low)), low, atol=3e-6)
    with pytest.raises(InputError, match="'e' must be in \\(0, 1\\)"):
        enc.decode_low(np.array([0.0, 0.5]))
    with pytest.raises(InputError, match="'low_scale_mm' must be > 0"):
        sep.Encoding(low_scale_mm=0)
