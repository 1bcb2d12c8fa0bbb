"""Eq. 5.1 (dual gamma) and its fit, section 5.2.1 of the seed."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.relight.dual_gamma import encode_dual_gamma, fit_dual_gamma, linearize


@pytest.fixture
def np_rng():
    return np.random.default_rng(1234)


def _synthetic_pose(rng, c=41, h=24, w=24):
    """A smooth positive OLAT stack (C, H, W, 3), weights (C, 3) and a mask (H, W)."""
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    albedo = 0.3 + 0.6 * rng.uniform(size=(1, h, w, 3))
    dirs = rng.normal(size=(c, 2))
    shading = np.clip(0.2 + dirs[:, 0, None, None] * (xx - 0.5)
                      + dirs[:, 1, None, None] * (yy - 0.5), 0.0, None)[..., None]
    olat = albedo * shading * rng.uniform(0.5, 1.5, size=(c, 1, 1, 3))
    weights = rng.uniform(0.0, 1.0, size=(c, 3))
    mask = np.zeros((h, w), dtype=bool)
    mask[3:-3, 4:-4] = True
    return olat, weights, mask


def test_linearize_endpoints_and_inverse(np_rng):
    assert linearize(0.0, 2.6, 1.8) == 0.0
    assert linearize(1.0, 2.6, 1.8) == 1.0
    # single-gamma special case: g1 == g2 gives I^g
    x = np_rng.uniform(size=100)
    np.testing.assert_allclose(linearize(x, 2.2, 2.2), x ** 2.2, rtol=1e-12)
    y = np_rng.uniform(size=1000)
    np.testing.assert_allclose(linearize(encode_dual_gamma(y, 2.6, 1.8), 2.6, 1.8), y,
                               atol=1e-12)


@pytest.mark.parametrize("true", [(2.6, 1.8), (1.6, 2.4)])
def test_fit_recovers_known_gammas(np_rng, true):
    olat, weights, mask = _synthetic_pose(np_rng)
    relit = np.einsum("ck,chwk->hwk", weights, olat)
    exposure = 0.9 / relit[mask].max()           # the video's unknown exposure
    frame = encode_dual_gamma(relit * exposure, *true)
    frame[~mask] = np_rng.uniform(size=frame[~mask].shape)   # background garbage
    fit = fit_dual_gamma(olat, weights, frame, mask)
    g1, g2 = fit
    assert abs(g1 - true[0]) / true[0] < 0.02 and abs(g2 - true[1]) / true[1] < 0.02
    np.testing.assert_allclose(fit.scale, 1.0 / exposure, rtol=0.02)
    # noiseless data: essentially exact
    assert abs(g1 - true[0]) < 1e-4 and abs(g2 - true[1]) < 1e-4, (g1, g2)


def test_fit_with_8bit_video_and_scalar_weights(np_rng):
    """8-bit quantized frame (a real camcorder), (C,) weights: still within 2 %."""
    true = (2.6, 1.8)
    olat, _, mask = _synthetic_pose(np_rng)
    weights = np_rng.uniform(size=olat.shape[0])
    relit = np.tensordot(weights, olat, axes=(0, 0))
    frame = encode_dual_gamma(relit * (0.95 / relit[mask].max()), *true)
    frame = np.round(frame * 255.0) / 255.0
    g1, g2 = fit_dual_gamma(olat, weights, frame, mask)
    assert abs(g1 - true[0]) / true[0] < 0.02, g1
    assert abs(g2 - true[1]) / true[1] < 0.02, g2


def test_fit_rejects_bad_shapes(np_rng):
    olat, weights, mask = _synthetic_pose(np_rng, c=5, h=8, w=8)
    frame = np.full((8, 8, 3), 0.5)
    with pytest.raises(InputError, match="'weights'"):
        fit_dual_gamma(olat, weights[:3], frame, mask)
    with pytest.raises(InputError, match="'frame_encoded'"):
        fit_dual_gamma(olat, weights, frame[:4], mask)
    with pytest.raises(InputError, match="'mask'"):
        fit_dual_gamma(olat, weights, frame, np.zeros((8, 8), bool))


def test_package_import_is_cheap_and_names_the_extra(monkeypatch):
    import subprocess
    import sys

    code = ("import sys, vhr.relight as r; assert 'torch' not in sys.modules, 'torch imported'; "
            "r.fit_dual_gamma; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    import vhr.relight as r

    monkeypatch.setitem(sys.modules, "torch", None)       # simulate a missing torch
    with pytest.raises(ImportError, match=r"vhr\[torch\]"):
        r.require_torch()
