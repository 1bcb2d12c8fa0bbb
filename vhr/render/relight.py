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

    Implemented as one matrix product per colour channel over the stack viewed as
    (C, H*W) (``np.tensordot`` streams the stack once at memory bandwidth, ~3x faster
    than a default ``einsum``).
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
        if p.shape != (C,) or (p <= 0).any():
            raise InputError(f"relight(): 'power' must be ({C},) positive values, got {p.shape}")
        w = w / p[:, None]
    w = w.astype(s.dtype)
    if np.allclose(w, w[:, :1]):
        return np.tensordot(w[:, 0], s, axes=(0, 0))
    flat = s.reshape(C, -1, 3)
    out = np.empty(flat.shape[1:], dtype=s.dtype)
    for k in range(3):
        out[:, k] = w[:, k] @ flat[:, :, k]
    return out.reshape(s.shape[1:])
