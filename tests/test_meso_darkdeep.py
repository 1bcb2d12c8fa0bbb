"""'Dark is deep' (Beeler et al. 2010) and 'darker is deeper' (seed 3.3.6) baselines."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import darkdeep as dd


@pytest.fixture
def np_rng():
    return np.random.default_rng(11)


def test_fit_scale_recovers_the_scale(np_rng):
    texs, disps = [], []
    for _ in range(3):
        t = np.clip(0.5 + 0.1 * cv2.GaussianBlur(np_rng.standard_normal((48, 48, 3)), (0, 0), 1.0), 0, 1)
        texs.append(t)
        disps.append(dd.dark_is_deep(t, 0.8, 7) + 1e-4 * np_rng.standard_normal((48, 48)))
    fit = dd.fit_scale(texs, disps, 7)
    assert fit.scale == pytest.approx(0.8, rel=1e-2) and fit.rms_mm < 2e-4
    # darker texels are deeper for a positive scale
    t = np.full((16, 16, 3), 0.5)
    t[8, 8] = 0.2
    assert dd.dark_is_deep(t, 1.0, 5)[8, 8] < 0
    with pytest.raises(InputError, match="'textures' must be not constant"):
        dd.fit_scale([np.full((8, 8, 3), 0.3)], [np.zeros((8, 8))], 5)


def test_orientation_filter_keeps_wrinkles_and_removes_pores():
    n = 64
    yy, xx = np.mgrid[0:n, 0:n]
    for ang in (0.0, 7.5, 30.0, 37.5, 100.0):          # wrinkles: dark lines, ~3 texels wide (7.5 deg
        # off the 12 kernel orientations is the worst case)
        t = np.radians(ang)
        dist = np.abs(-(xx - 32) * np.sin(t) + (yy - 32) * np.cos(t))
        along = np.abs((xx - 32) * np.cos(t) + (yy - 32) * np.sin(t))
        img = np.where((dist <= 1.0) & (along < 20), -0.2, 0.0)
        resp, _ = dd.orientation_filter(img, sigma_along=4.0, sigma_across=1.0)
        assert resp[32, 32] < -0.12, (ang, resp[32, 32])       # keeps > 60 % of the contrast
    pores = np.zeros((n, n))
    pores[10::12, 10::12] = -0.2                        # single-texel dark pores
    resp, _ = dd.orientation_filter(pores)
    assert np.abs(resp).max() < 0.1 * 0.2                # keeps < 10 %
    # an isotropic blur of the same area would not keep the line: the orientation matters
    line = np.where(np.abs(yy - 32) <= 1, -0.2, 0.0)
    iso = cv2.GaussianBlur(line, (0, 0), 4.0)
    assert iso[32, 32] > -0.07 and dd.orientation_filter(line)[0][32, 32] < -0.17


def test_darker_is_deeper_uses_the_neutral_frame(np_rng):
    n = 64
    neutral = np.clip(0.5 + 0.05 * np_rng.standard_normal((n, n, 3)), 0, 1)
    frame = neutral.copy()
    frame[30:33, 8:56] *= 0.6                           # a horizontal wrinkle darkens the frame
    frame[10, 10] *= 0.5                                # and a new pore
    out = dd.darker_is_deeper(frame, neutral, dd.DarkerIsDeeper(scale_medium=2.0, scale_high=0.5))
    assert out["medium"][31, 32] < -0.25                # the wrinkle is deep
    assert abs(out["medium"][10, 10]) < 0.1 * abs(out["medium"][31, 32])
    assert np.abs(out["medium"][50:, :]).max() < 1e-6   # unchanged skin: no wrinkle map
    np.testing.assert_allclose(out["total"], out["medium"] + out["high"], atol=1e-6)
    np.testing.assert_allclose(out["high"], 0.5 * dd.highpass(dd.luminance(frame), 7), atol=1e-6)
    with pytest.raises(InputError, match="'neutral' must be a texture of shape"):
        dd.darker_is_deeper(frame, neutral[:32])


def _split(np_rng, n=3, side=32, scale=0.8, size=7, prior=None):
    """A load_split-like dict whose displacement is prior + dark_is_deep(tex, scale, size) + noise."""
    from vhr.meso.metrics import bands

    texs, tots = [], []
    for _ in range(n):
        t = np.clip(0.5 + 0.1 * cv2.GaussianBlur(np_rng.standard_normal((side, side, 3)), (0, 0), 1.0), 0, 1)
        d = dd.dark_is_deep(t, scale, size) + (0 if prior is None else prior)
        texs.append(t)
        tots.append((d + 1e-5 * np_rng.standard_normal((side, side))).astype(np.float32))
    tot = np.stack(tots)
    high = np.stack([bands(t, 4096 // 8)[1] for t in tot])
    return {"tex_in": np.stack(texs), "total": tot, "high": high, "eval": np.ones(tot.shape, bool)}


def test_fit_dark_is_deep_fits_the_residual_from_the_prior(np_rng):
    """The L1 fit on top of the atlas prior recovers the heuristic's scale (input at the output
    size: no upsampling); without the prior the fit must absorb it and does worse."""
    side = 32
    yy = np.mgrid[0:side, 0:side][0]
    prior = 0.2 * np.sin(yy / 5.0)                      # a fold pattern the heuristic cannot see
    data = _split(np_rng, prior=prior)
    fit = dd.fit_dark_is_deep(data, sizes=(5, 7, 9), prior=prior)
    assert fit.criterion == "l1" and fit.size == 7 and fit.scale == pytest.approx(0.8, rel=0.02)
    bare = dd.fit_dark_is_deep(data, sizes=(5, 7, 9))
    assert bare.rms_mm > 10 * fit.rms_mm
    ls = dd.fit_dark_is_deep(data, sizes=(7,), criterion="ls", prior=prior)
    assert ls.scale == pytest.approx(0.8, rel=0.02)
    with pytest.raises(InputError, match="'prior' must be"):
        dd.fit_dark_is_deep(data, prior=prior[:8])


def test_fit_dark_is_deep_rms_matches_the_high_band(np_rng):
    """The users' setting: the prediction's RMS equals the true high band's, darker deeper."""
    data = _split(np_rng)
    fit = dd.fit_dark_is_deep_rms(data, 7)
    assert fit.criterion == "rms" and fit.scale > 0
    pred = np.stack([dd.dark_is_deep(x, fit.scale, 7) for x in data["tex_in"]])
    assert np.sqrt(np.mean(pred ** 2)) == pytest.approx(np.sqrt(np.mean(data["high"] ** 2)), rel=1e-3)
    flat = {**data, "tex_in": np.full_like(data["tex_in"], 0.4)}
    with pytest.raises(InputError, match="not constant"):
        dd.fit_dark_is_deep_rms(flat, 7)
