"""vhr.render.relighting.relight: the weighted sum of an OLAT stack (seed 5.2.1, eq 5.3)."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.render.relighting import relight


def _stack(C=7, H=5, W=6, seed=0):
    return np.random.default_rng(seed).random((C, H, W, 3), dtype=np.float32)


def _ref(stack, w, power=None):
    w = np.asarray(w, np.float64)
    if w.ndim == 1:
        w = np.repeat(w[:, None], 3, axis=1)
    if power is not None:
        w = w / np.asarray(power, np.float64)[:, None]
    return np.einsum("chwk,ck->hwk", stack.astype(np.float64), w)


@pytest.mark.parametrize("wshape", ["scalar", "rgb", "rgb-grey"])
@pytest.mark.parametrize("with_power", [False, True])
def test_relight_equals_numpy_weighted_sum(wshape, with_power):
    s = _stack()
    rng = np.random.default_rng(1)
    C = s.shape[0]
    if wshape == "scalar":
        w = rng.random(C)
    elif wshape == "rgb":
        w = rng.random((C, 3))
    else:  # (C, 3) with equal channels takes the scalar path
        w = np.repeat(rng.random(C)[:, None], 3, axis=1)
    p = rng.uniform(0.1, 3.0, C) if with_power else None
    out = relight(s, w, p)
    assert out.shape == s.shape[1:]
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, _ref(s, w, p), rtol=2e-6, atol=1e-6)


def test_relight_small_rgb_weights_are_not_collapsed_to_grey():
    """RGB weights of order 1e-9 that differ per channel must stay per channel (an
    ``np.allclose`` test with its default atol=1e-8 would call them all equal)."""
    s = _stack()
    w = np.random.default_rng(2).random((s.shape[0], 3)) * 1e-9
    out = relight(s, w).astype(np.float64)
    ref = _ref(s, w)
    np.testing.assert_allclose(out, ref, rtol=1e-5)


def test_relight_linear_and_basis():
    s = _stack()
    C = s.shape[0]
    e = np.zeros(C)
    e[3] = 1.0
    np.testing.assert_array_equal(relight(s, e), s[3])
    w = np.random.default_rng(3).random((C, 3))
    np.testing.assert_allclose(relight(s, 2.5 * w), 2.5 * relight(s, w), rtol=1e-5)
    np.testing.assert_allclose(relight(s, w, np.full(C, 2.0)), 0.5 * relight(s, w), rtol=1e-6)


def test_relight_non_contiguous_stack():
    big = _stack(C=9, H=8, W=10)
    s = big[::2, 1:6, ::2]  # a strided view
    w = np.random.default_rng(4).random((s.shape[0], 3))
    np.testing.assert_allclose(relight(s, w), _ref(np.ascontiguousarray(s), w), rtol=2e-6, atol=1e-6)


@pytest.mark.parametrize("stack_shape", [(4, 5, 6), (4, 5, 6, 4), (4, 5, 6, 3, 1), (5, 6, 3)])
def test_relight_bad_stack_shapes_raise(stack_shape):
    with pytest.raises(InputError, match="relight\\(\\): 'stack'"):
        relight(np.zeros(stack_shape, np.float32), np.ones(stack_shape[0]))


@pytest.mark.parametrize("w", [np.ones(3), np.ones(5), np.ones((4, 2)), np.ones((4, 3, 1)), np.ones((3, 4)),
                               np.array([1.0, np.nan, 1.0, 1.0])])
def test_relight_bad_weights_raise(w):
    with pytest.raises(InputError, match="relight\\(\\): 'weights'"):
        relight(np.zeros((4, 5, 6, 3), np.float32), w)


@pytest.mark.parametrize("p", [np.ones(3), np.ones(5), np.array([1.0, 0.0, 1.0, 1.0]), np.array([1.0, -1, 1, 1]),
                               np.array([1.0, np.nan, 1.0, 1.0]), np.array([1.0, np.inf, 1.0, 1.0])])
def test_relight_bad_power_raises(p):
    with pytest.raises(InputError, match="relight\\(\\): 'power'"):
        relight(np.zeros((4, 5, 6, 3), np.float32), np.ones(4), p)


@pytest.mark.parametrize("block_bytes", [1, 7 * 5 * 3 * 4, 4 << 20])
def test_relight_rgb_blocks(monkeypatch, block_bytes):
    """The per-channel path over several blocks (with a partial last block; 1 byte means one
    pixel per block) equals the weighted sum; float64 stacks stay float64, integer stacks
    become float32."""
    import vhr.render.relighting as rl

    monkeypatch.setattr(rl, "_BLOCK_BYTES", block_bytes)
    s = _stack(C=5, H=9, W=11, seed=5)  # 99 pixels: at 7 per block, 14 blocks of 7 and one of 1
    rng = np.random.default_rng(6)
    w, p = rng.random((5, 3)), rng.uniform(0.5, 2.0, 5)
    np.testing.assert_allclose(relight(s, w, p), _ref(s, w, p), rtol=2e-6, atol=1e-6)
    out64 = relight(s.astype(np.float64), w, p)
    assert out64.dtype == np.float64
    np.testing.assert_allclose(out64, _ref(s, w, p), rtol=1e-12)
    si = (s * 255).astype(np.uint8)
    out8 = relight(si, w)
    assert out8.dtype == np.float32
    np.testing.assert_allclose(out8, _ref(si.astype(np.float32), w), rtol=2e-6, atol=1e-4)


def test_relight_rgb_equals_scalar_path_on_grey_weights():
    """RGB weights whose channels differ only by a factor give that factor times the scalar result."""
    s = _stack(C=6, H=40, W=60, seed=7)
    w = np.random.default_rng(8).random(6)
    scale = np.array([1.0, 0.5, 2.0])
    out = relight(s, w[:, None] * scale)
    np.testing.assert_allclose(out, relight(s, w) * scale, rtol=1e-5, atol=1e-6)
