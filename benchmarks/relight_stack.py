"""Benchmark: relighting a (41, 512, 512, 3) float32 OLAT stack vs a 2-thread torch copy.

:func:`vhr.render.relighting.relight` with 41 scalar weights and with 41 RGB weights,
against ``dst.copy_(src)`` of the same stack in torch with 2 threads (a memory-bandwidth
yardstick measured in the same run). Each time is the median of ``--reps`` repetitions
after one warm-up. The last line printed is exactly ``ratio=<relight_time/torch_copy_time>``
for 41 weights, one per condition (the issue's case; goal: at most 0.6); the RGB-weight
ratio is printed on the line above it.

Usage::

    python benchmarks/relight_stack.py              # (41, 512, 512, 3)
    python benchmarks/relight_stack.py --res 256 --reps 5
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _timing import median_time  # benchmarks/_timing.py


def relight_rgb_before(stack, w, power):
    """The per-channel path of ``relight()`` before this benchmark (one matrix product per
    channel over the strided (C, H*W) views), kept for the before/after comparison."""
    C = stack.shape[0]
    w = (w / power[:, None]).astype(stack.dtype)
    flat = stack.reshape(C, -1, 3)
    out = np.empty(flat.shape[1:], dtype=stack.dtype)
    for k in range(3):
        out[:, k] = w[:, k] @ flat[:, :, k]
    return out.reshape(stack.shape[1:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--conditions", type=int, default=41)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--reps", type=int, default=15)
    a = ap.parse_args(argv)

    import torch

    from vhr.render.relighting import relight

    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    stack = rng.random((a.conditions, a.res, a.res, 3), dtype=np.float32)
    w1 = rng.random(a.conditions)
    w3 = rng.random((a.conditions, 3))
    power = rng.uniform(0.5, 2.0, a.conditions)

    # correctness first (float64 reference on a slice of pixels)
    for w in (w1, w3):
        ww = (w if w.ndim == 2 else np.repeat(w[:, None], 3, axis=1)) / power[:, None]
        ref = np.einsum("chwk,ck->hwk", stack[:, :64].astype(np.float64), ww)
        got = relight(stack, w, power)[:64]
        assert np.allclose(got, ref, rtol=1e-4, atol=1e-5), "relight() disagrees with numpy"

    src = torch.from_numpy(stack)
    dst = torch.empty_like(src)
    t_copy = median_time(lambda: dst.copy_(src), a.reps)
    t_scalar = median_time(lambda: relight(stack, w1, power), a.reps)
    t_rgb = median_time(lambda: relight(stack, w3, power), a.reps)
    t_before = median_time(lambda: relight_rgb_before(stack, w3, power), max(3, a.reps // 3))
    mb = stack.nbytes / 1e6
    print(f"# stack {stack.shape} float32 ({mb:.0f} MB), median of {a.reps}, numpy {np.__version__}, "
          f"torch {torch.__version__} threads={torch.get_num_threads()}")
    print(f"torch copy_      : {1000 * t_copy:7.2f} ms ({2 * mb / 1000 / t_copy:5.1f} GB/s read+write)")
    print(f"relight (C,)     : {1000 * t_scalar:7.2f} ms ({mb / 1000 / t_scalar:5.1f} GB/s read)  ratio={t_scalar / t_copy:.3f}")
    print(f"relight (C, 3)   : {1000 * t_rgb:7.2f} ms ({mb / 1000 / t_rgb:5.1f} GB/s read)  ratio={t_rgb / t_copy:.3f}")
    print(f"relight (C, 3) before the blocked path: {1000 * t_before:7.2f} ms  ratio={t_before / t_copy:.3f}")
    # the figure: 41 weights, one per condition (the per-channel path is reported above)
    print(f"ratio={t_scalar / t_copy:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
