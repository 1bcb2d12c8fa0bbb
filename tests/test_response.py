"""Camera response curves, exposure, noise and quantization (seed 5.2.1 eq. 5.1)."""

from __future__ import annotations

import colour
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.render.response import (
    CameraResponse,
    DualGammaCurve,
    Exposure,
    LinearCurve,
    Quantize,
    SensorNoise,
    SRGBCurve,
    by_name,
)
from vhr.stage.presets import load_rig


@pytest.fixture
def np_rng():
    return np.random.default_rng(5)


def test_linear(np_rng):
    x = np_rng.random((8, 9, 3))
    c = LinearCurve()
    np.testing.assert_array_equal(c.apply(x), x)
    np.testing.assert_array_equal(c.invert(c.apply(x)), x)
    assert c.apply(np.array([-1.0, 2.0])).tolist() == [0.0, 1.0]


def test_srgb_matches_colour(np_rng):
    x = np.concatenate([np_rng.random(10000), np.linspace(0, 0.01, 1001)])
    c = SRGBCurve()
    np.testing.assert_allclose(c.apply(x), colour.cctf_encoding(x, function="sRGB"), rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.invert(x), colour.cctf_decoding(x, function="sRGB"), rtol=0, atol=1e-15)
    # the IEC 61966-2-1 formula, written out
    ref = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.abs(x) ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(c.apply(x), ref, atol=1e-12)
    assert np.abs(c.invert(c.apply(x)) - x).max() < 1e-12
    assert c.apply(np.float32(0.5)).dtype == np.float32


@pytest.mark.parametrize("g1,g2", [(1.0, 1.0), (1.8, 2.4), (2.4, 1.5), (1.0, 3.0), (4.0, 1.0), (0.7, 0.9)])
def test_dual_gamma_round_trip(g1, g2):
    c = DualGammaCurve(g1, g2)
    y = np.concatenate([np.linspace(0, 1, 100001), np.geomspace(1e-12, 1e-3, 1000)])
    enc = c.apply(y)
    assert np.all(np.diff(enc[:100001]) >= 0)  # monotone
    err = np.abs(c.invert(enc) - y).max()
    assert err < 1e-6, err
    # eq. 5.1 written out at a few pixel values
    for v in (0.0, 0.1, 0.5, 0.9, 1.0):
        assert c.invert(np.array(v)) == pytest.approx((1 - v) * v**g1 + v * v**g2, abs=1e-15)
    enc = np.linspace(0, 1, 1001)
    assert np.abs(c.apply(c.invert(enc)) - enc).max() < 1e-6


def test_dual_gamma_equal_gammas_is_plain_gamma():
    c = DualGammaCurve(2.2, 2.2)
    y = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(c.apply(y), y ** (1 / 2.2), atol=1e-7)


def test_dual_gamma_rejects_non_invertible():
    with pytest.raises(InputError, match=r"DualGammaCurve\(\): 'g1, g2' must be .*strictly increasing.*\(0.1, 5"):
        DualGammaCurve(0.1, 5.0)
    with pytest.raises(InputError, match="'g1'"):
        DualGammaCurve(0.0, 2.0)
    with pytest.raises(InputError, match="'g2'"):
        DualGammaCurve(2.0, float("nan"))


def test_by_name():
    assert isinstance(by_name("linear"), LinearCurve)
    assert isinstance(by_name("sRGB"), SRGBCurve)
    c = by_name("dual-gamma:1.8,2.4")
    assert isinstance(c, DualGammaCurve) and (c.g1, c.g2) == (1.8, 2.4)
    for bad in ("gamma", "dual-gamma:1.8", "dual-gamma:a,b", 3):
        with pytest.raises(InputError, match=r"by_name\(\): 'name' must be 'linear', 'srgb' or 'dual-gamma:g1,g2'"):
            by_name(bad)


def test_noise_statistics():
    N = 200_000
    for s, fw, rn in ((0.25, 1000.0, 3.0), (0.8, 20000.0, 10.0), (0.0, 500.0, 4.0), (0.01, 100.0, 0.0)):
        noise = SensorNoise(full_well=fw, read_noise=rn, seed=11)
        out = noise.apply(np.full((400, 500), s))
        var = s / fw + (rn / fw) ** 2
        assert float(noise.variance(s)) == pytest.approx(var)
        # the sample mean within 5 standard errors, the sample variance within 5 of its own
        assert abs(out.mean() - s) < 5 * np.sqrt(var / N)
        assert abs(out.var() - var) < 5 * var * np.sqrt(2 / N) + 1e-15
        if rn == 0:  # pure shot noise: integer electron counts
            e = out * fw
            np.testing.assert_allclose(e, np.round(e), atol=1e-9)


def test_noise_is_seeded():
    n = SensorNoise(1000, 2, seed=3)
    x = np.full(1000, 0.5)
    np.testing.assert_array_equal(n.apply(x), n.apply(x))
    np.testing.assert_array_equal(n.apply(x, rng=9), SensorNoise(1000, 2, seed=9).apply(x))
    assert not np.array_equal(n.apply(x), n.apply(x, rng=4))
    g = np.random.default_rng(1)
    a, b = n.apply(x, rng=g), n.apply(x, rng=g)  # one generator: successive frames differ
    assert not np.array_equal(a, b)
    with pytest.raises(InputError, match="'full_well'"):
        SensorNoise(full_well=0)
    with pytest.raises(InputError, match="'read_noise'"):
        SensorNoise(read_noise=-1)


def test_quantize():
    x = np.linspace(0, 1, 10007)
    for bits, dt in ((8, np.uint8), (12, np.uint16), (16, np.uint16)):
        q = Quantize(bits)
        c = q.codes(x)
        assert c.dtype == dt and c.min() == 0 and c.max() == 2**bits - 1
        assert np.abs(q.apply(x) - x).max() <= 0.5 / (2**bits - 1) + 1e-15
        np.testing.assert_array_equal(q.codes(q.decode(c)), c)
    assert Quantize(8).codes(np.array([-0.2, 1.5])).tolist() == [0, 255]
    with pytest.raises(InputError, match="'bits'"):
        Quantize(7)


def test_exposure_and_pipeline(np_rng):
    img = np_rng.random((16, 12, 3)) * 0.5
    e = Exposure(exposure_ms=2.0, gain=1.5, reference_ms=4.0)
    assert e.scale == 0.75
    np.testing.assert_allclose(e.invert(e.apply(img)), img, atol=1e-15)
    with pytest.raises(InputError, match="'exposure_ms'"):
        Exposure(exposure_ms=0)
    # noiseless, unquantized: exact inverse; 16-bit: within quantization
    for curve in ("linear", "srgb", "dual-gamma:1.6,2.2"):
        r = CameraResponse(curve=curve, exposure=e, bits=None)
        assert np.abs(r.invert(r.apply(img)) - img).max() < 1e-6
        r16 = CameraResponse(curve=curve, exposure=e, bits=16)
        assert np.abs(r16.invert(r16.codes(img)) - img).max() < 1e-4
        np.testing.assert_allclose(r16.invert(r16.apply(img)), r16.invert(r16.codes(img)), atol=1e-12)
    # saturation: the well is full at signal 1
    r = CameraResponse(curve="srgb", exposure=Exposure(10.0), bits=8)
    assert r.codes(np.array([1.0]))[0] == 255
    with pytest.raises(InputError, match="'curve'"):
        CameraResponse(curve=3)


def test_pipeline_noise_with_gain():
    # gain amplifies after the photons are counted: variance = g s / fw + (g rn / fw)^2 at output signal s
    fw, rn, g = 2000.0, 5.0, 4.0
    r = CameraResponse(curve="linear", exposure=Exposure(1.0, gain=g), noise=SensorNoise(fw, rn, seed=2), bits=None)
    L = 0.05
    out = r.apply(np.full(200_000, L))
    s = L * g
    var = g * s / fw + (g * rn / fw) ** 2
    assert abs(out.mean() - s) < 5 * np.sqrt(var / out.size)
    assert abs(out.var() - var) < 5 * var * np.sqrt(2 / out.size)


def test_for_camera():
    cam = load_rig("mvs-12")[0]
    r = CameraResponse.for_camera(cam, curve="linear", reference_ms=4.0, bits=12)
    assert r.exposure.exposure_ms == 2.0 and r.exposure.scale == 0.5
    assert r.codes(np.array([1.0]))[0] == round(0.5 * 4095)
