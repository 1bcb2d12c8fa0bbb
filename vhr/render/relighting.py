"""Image-based relighting from an OLAT set (seed 5.2.1, eq 5.3).

``relit = sum_i w_i / p_i * OLAT_i`` where ``w_i`` is the environment's radiance
integrated over condition i's region (:func:`vhr.render.envmap.env_weights`) and ``p_i``
the condition's power (radiance x solid angle of its LEDs fully on): each OLAT image
divided by its power is the image under a unit source from that condition's direction.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from vhr.errors import InputError


def relight(stack: np.ndarray, weights: np.ndarray, power: np.ndarray | None = None) -> np.ndarray:
    """Weighted sum of an OLAT stack.

    stack: (C, H, W, 3) float32. weights: (C,) or (C, 3) (per colour channel).
    power: (C,) per-condition normalization (default 1). Returns (H, W, 3) float32.

    The scalar path is one matrix product over the stack viewed as (C, H*W*3)
    (``np.tensordot`` streams the stack once at memory bandwidth; a default ``einsum``
    does not). The per-channel path streams the contiguous stack once too, in blocks of
    pixels: each block, viewed as (C, 3 m), is multiplied by all three weight columns at
    once, ``(3, C) @ (C, 3 m)``, and channel k of pixel j is entry (k, 3 j + k) of that
    product (3x the arithmetic of the sum, which is free next to reading the stack; a
    block's product stays in cache; a stack of more than 41 conditions is summed over
    chunks of 41, so each product keeps one size whatever C is), the blocks split between
    two threads (NumPy's product releases the GIL). A product per channel over the strided (C, H*W)
    views would copy or gather the stack three times (``benchmarks/relight_stack.py``
    measures the paths against a torch copy).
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
    step = _BLOCK_PIXELS * 3
    nb = -(-n // step)
    k = min(_workers(), max(1, nb // 4))  # threads only for stacks of several blocks each
    cuts = [min(n, (nb * j // k) * step) for j in range(k + 1)]
    threads = [threading.Thread(target=_rgb_blocks, args=(flat, wt, out, cuts[j], cuts[j + 1]))
               for j in range(1, k)]
    for th in threads:
        th.start()
    try:
        _rgb_blocks(flat, wt, out, cuts[0], cuts[1])
    finally:
        for th in threads:
            th.join()
    return out.reshape(s.shape[1:])


def _rgb_blocks(flat: np.ndarray, wt: np.ndarray, out: np.ndarray, lo: int, hi: int) -> None:
    """Columns ``lo:hi`` of the per-channel sum (:func:`relight`): ``out`` (H*W, 3) rows ``lo/3 : hi/3``.

    Each block of pixels is summed over chunks of at most ``_BLOCK_CONDITIONS`` conditions,
    so every matrix product has the same small size whatever C is (one BLAS thread each)."""
    step = _BLOCK_PIXELS * 3
    C = flat.shape[0]
    y = np.empty((3, step), dtype=out.dtype)
    acc = np.empty((3, step), dtype=out.dtype) if C > _BLOCK_CONDITIONS else None
    for i in range(lo, hi, step):
        m = min(step, hi - i)
        yb = y[:, :m] if m == step else np.empty((3, m), dtype=out.dtype)
        np.matmul(wt[:, :_BLOCK_CONDITIONS], flat[:_BLOCK_CONDITIONS, i:i + m], out=yb)
        for c in range(_BLOCK_CONDITIONS, C, _BLOCK_CONDITIONS):
            ab = acc[:, :m] if m == step else np.empty((3, m), dtype=out.dtype)
            np.matmul(wt[:, c:c + _BLOCK_CONDITIONS], flat[c:c + _BLOCK_CONDITIONS, i:i + m], out=ab)
            yb += ab
        yv = yb.reshape(3, m // 3, 3)  # (weight column, pixel, channel)
        ob = out[i // 3:(i + m) // 3]
        for k in range(3):
            ob[:, k] = yv[k, :, k]


def _workers() -> int:
    """Threads of the per-channel path: at most 2 (it is memory-bound), at most the usable cores."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


_BLOCK_PIXELS = 2048  # pixels per block of the per-channel path (a 72 KB product per step)
_BLOCK_CONDITIONS = 41  # conditions per product of the per-channel path (a 41 x 24 KB slab)
