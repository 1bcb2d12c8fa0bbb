"""Masked PSNR / SSIM / feature distance of vhr.relight.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.metrics import feature_distance, masked_psnr, masked_ssim  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture
def np_rng():
    return np.random.default_rng(7)


def _mask(h, w):
    m = np.zeros((h, w), bool)
    m[8:-6, 7:-9] = True
    return m


def test_psnr_exact_value_and_mask(np_rng):
    t = np_rng.uniform(size=(3, 32, 32))
    m = _mask(32, 32)
    p = t + 0.1
    p[:, ~m] = np_rng.uniform(size=p[:, ~m].shape) * 10        # background ignored
    assert masked_psnr(p, t, m).item() == pytest.approx(20.0, abs=1e-9)
    assert masked_psnr(t, t, m).item() == math.inf
    with pytest.raises(InputError, match="'mask'"):
        masked_psnr(p, t, np.zeros((32, 32)))


def _ssim_reference(a, b, sigma=1.5, L=1.0):
    """Independent SSIM (Wang 2004) with scipy's Gaussian filter, valid region only."""
    from scipy.ndimage import gaussian_filter

    def g(x):
        return gaussian_filter(x, sigma, truncate=5.0 / sigma, mode="constant")

    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    ma, mb = g(a), g(b)
    saa, sbb, sab = g(a * a) - ma ** 2, g(b * b) - mb ** 2, g(a * b) - ma * mb
    s = ((2 * ma * mb + c1) * (2 * sab + c2)) / ((ma ** 2 + mb ** 2 + c1) * (saa + sbb + c2))
    return s[5:-5, 5:-5]


def test_ssim_matches_independent_reference(np_rng):
    h, w = 40, 36
    base = np_rng.uniform(size=(3, h, w))
    noisy = np.clip(base + 0.1 * np_rng.normal(size=base.shape), 0, 1)
    m = _mask(h, w)
    got = masked_ssim(noisy, base, m).item()
    mc = m[5:-5, 5:-5]
    ref = np.mean([_ssim_reference(noisy[c], base[c])[mc].mean() for c in range(3)])
    assert got == pytest.approx(ref, abs=1e-10)
    assert 0.2 < got < 0.95
    assert masked_ssim(base, base, m).item() == pytest.approx(1.0, abs=1e-12)
    # more noise, lower SSIM
    noisier = np.clip(base + 0.3 * np_rng.normal(size=base.shape), 0, 1)
    assert masked_ssim(noisier, base, m).item() < got


def test_feature_distance_masked():
    g = torch.Generator().manual_seed(0)
    t = torch.rand(2, 3, 32, 32, generator=g)
    m = torch.from_numpy(_mask(32, 32))[None].expand(2, 32, 32)
    p = t.clone()
    p[:, :, ~m[0]] = 0.9
    d = feature_distance(p, t, m)
    assert d.shape == (2,) and torch.all(d == 0)
    p[:, :, 16, 16] += 0.5
    assert torch.all(feature_distance(p, t, m) > 0)
