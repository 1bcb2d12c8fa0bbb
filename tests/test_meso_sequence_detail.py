"""Seed 3.3.6 over a sequence: darker is deeper against dark is deep (vhr.meso.sequence_detail)."""

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso.sequence_detail import detail_sequence


def _sequence(n=6, side=96, seed=0):
    """Wrinkles (lines whose depth changes per frame) and static pigment spots that are not deep."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float64)
    line = np.exp(-0.5 * ((yy - 0.3 * xx - 30) / 1.5) ** 2) + np.exp(-0.5 * ((yy + 0.2 * xx - 70) / 1.5) ** 2)
    spots = np.zeros((side, side))
    for _ in range(60):
        cx, cy = rng.uniform(0, side, 2)
        spots += np.exp(-0.5 * ((xx - cx) ** 2 + (yy - cy) ** 2) / 1.2 ** 2)
    depth = np.linspace(0.0, 0.12, n)
    gt = np.stack([-d * line for d in depth]).astype(np.float32)
    albedo = 0.5 * (1 - 0.5 * spots.clip(0, 1))
    tex = np.stack([albedo * (1 + 2.0 * g) for g in gt])[..., None].repeat(3, -1)
    tex += rng.normal(0, 0.002, tex.shape)
    return tex.astype(np.float32), gt


def test_darker_is_deeper_beats_dark_is_deep_on_static_pigment():
    tex, gt = _sequence()
    r = detail_sequence(tex, 0, gt, np.ones(gt.shape[1:], bool), choose=(1, 3), score=(2, 4, 5))
    assert r.total.shape == gt.shape and r.dark_is_deep.shape == gt.shape
    assert np.allclose(r.total, r.medium + r.high, atol=1e-6)
    assert r.l1["darker_is_deeper"] < 0.7 * r.l1["dark_is_deep"], r.l1
    assert r.l1["darker_is_deeper"] < r.l1["zero"], r.l1
    assert np.abs(r.medium[0]).max() < 1e-6          # the template frame has no wrinkle map of its own


def test_bad_input():
    tex, gt = _sequence(n=3)
    m = np.ones(gt.shape[1:], bool)
    with pytest.raises(InputError, match="score"):
        detail_sequence(tex, 0, gt, m, choose=(1,), score=(1, 2))
    with pytest.raises(InputError, match="template_index"):
        detail_sequence(tex, 5, gt, m, choose=(1,), score=(2,))
    with pytest.raises(InputError, match="gt_mm"):
        detail_sequence(tex, 0, gt[:2], m, choose=(1,), score=(2,))
