"""Image-based relighting from an OLAT set (seed 5.2.1, eq 5.3).

``relit = sum_i w_i / p_i * OLAT_i`` where ``w_i`` is the environment's radiance
integrated over condition i's region (:func:`vhr.render.envmap.env_weights`) and ``p_i``
the condition's power (radiance x solid angle of its LEDs fully on): each OLAT image
divided by its power is the image under a unit source from that condition's direction.
"""

from __future__ import annotations

import numpy as np

from vhr.errors import InputError


def relight(stack: np.ndarray, weights: np.ndarray, power: np.ndarray | None = None) -> np.ndarray:
    """Weighted sum of an OLAT stack.

    stack: (C, H, W, 3) float32. weights: (C,) or (C, 3) (per colour channel).
    power: (C,) per-condition normalization (default 1). Returns (H, W, 3) float32.

    The scalar path is one matrix product over the stack viewed as (C, H*W*3)
    (``np.tensordot`` streams the stack once at memory bandwidth; a default ``einsum``
    does not). The per-channel path streams the contiguous stack once too, in blocks of
    pixels that stay in the last-level cache (about ``_BLOCK_BYTES`` each): each block,
    viewed as (C, 3 m), is multiplied by each weight column in turn, three vector-matrix
    products (BLAS ``gemv``, threaded by BLAS itself), and channel k of pixel j is entry
    3 j + k of product k. That is 3x the arithmetic of the sum, but ``gemv`` runs near
    the cache's bandwidth, while a single ``(3, C) @ (C, 3 m)`` product (the previous
    path) is a 3-row ``gemm`` that BLAS computes far below it, and a product per channel
    over the strided (C, H*W) views would copy or gather the stack three times
    (``benchmarks/relight_stack.py`` measures these paths against a torch copy).
    Weights with exactly equal channels take the scalar path.
    """
    s = np.asarray(stack)
    if s.ndim != 4 or s.shape[-1] != 3:
        raise InputError(f"relight(): 'stack' must be (C, H, W, 3), got {s.shape}")
    C = s.shape[0]
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 1:
        w = np.repeat(w[:, None], 3, axis=1)
    if w.shape != (C, 3):
        raise InputError(f"relight(): 'weights' must be ({C},) or ({C}, 3) for a {C}-condition stack, got {w.shape}")
    if not np.isfinite(w).all():
        raise InputError("relight(): 'weights' must be finite")
    if power is not None:
        p = np.asarray(power, dtype=np.float64).reshape(-1)
        if p.shape != (C,) or not np.isfinite(p).all() or (p <= 0).any():
            raise InputError(f"relight(): 'power' must be ({C},) finite positive values, got shape {p.shape}")
        w = w / p[:, None]
    dt = s.dtype if np.issubdtype(s.dtype, np.floating) else np.dtype(np.float32)
    w = w.astype(dt)
    if (w == w[:, :1]).all():  # exact: np.allclose's atol would merge small, different channels
        return np.tensordot(w[:, 0], s.astype(dt, copy=False), axes=(0, 0))
    flat = np.ascontiguousarray(s, dtype=dt).reshape(C, -1)
    n = flat.shape[1]
    wt = np.ascontiguousarray(w.T)  # (3, C)
    out = np.empty((n // 3, 3), dtype=dt)
    step = 3 * max(1, _BLOCK_BYTES // (C * 3 * dt.itemsize))  # whole pixels per block
    y = np.empty(min(step, n), dtype=dt)  # one product at a time: channel k is taken before the next
    for i in range(0, n, step):
        m = min(step, n - i)
        blk, ob, yb = flat[:, i:i + m], out[i // 3:(i + m) // 3], y[:m]
        for k in range(3):
            np.matmul(wt[k], blk, out=yb)
            ob[:, k] = yb[k::3]
    return out.reshape(s.shape[1:])


_BLOCK_BYTES = 4 << 20  # bytes of stack per block of the per-channel path (8525 pixels of 41 float32 conditions)
