"""Benchmark: relighting a (41, 512, 512, 3) float32 OLAT stack vs a 2-thread torch copy.

:func:`vhr.render.relighting.relight` with 41 scalar weights and with 41 RGB weights,
against ``dst.copy_(src)`` of the same stack in torch with 2 threads (a memory-bandwidth
yardstick measured in the same run), and two earlier per-channel paths for comparison
(one matrix product per channel over the strided views; blocks of pixels times the
weights tiled over them; blocks of pixels each in one ``(3, C) @ (C, 3 m)`` product, on
two threads). The paths are timed interleaved, one call of each per round
after one warm-up round, so that a load on the machine falls on all of them alike; each
time is the median of ``--reps`` rounds. The copy and the two ``relight`` paths form one
group, the earlier paths a second group with its own copy (their temporaries would
otherwise change what the cache holds for the first group); each ratio is against the
copy of its group. The last line printed is exactly
``ratio=<scalar relight / torch copy> ratio_rgb=<RGB relight / torch copy>`` (goal: both
at most 0.6).

Usage::

    python benchmarks/relight_stack.py              # (41, 512, 512, 3)
    python benchmarks/relight_stack.py --res 256 --reps 9
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from _timing import interleaved_medians  # benchmarks/_timing.py


def relight_rgb_strided(stack, w, power):
    """One matrix product per channel over the strided (C, H*W) views (the first per-channel path)."""
    C = stack.shape[0]
    w = (w / power[:, None]).astype(stack.dtype)
    flat = stack.reshape(C, -1, 3)
    out = np.empty(flat.shape[1:], dtype=stack.dtype)
    for k in range(3):
        out[:, k] = w[:, k] @ flat[:, :, k]
    return out.reshape(stack.shape[1:])


def relight_rgb_tiled(stack, w, power, block: int = 1024):
    """Blocks of pixels, each times the weights tiled over its pixels (the second per-channel path)."""
    C = stack.shape[0]
    w = (w / power[:, None]).astype(stack.dtype)
    flat = stack.reshape(C, -1)
    n = flat.shape[1]
    step = min(n, block * 3)
    tiled = np.repeat(w[:, None, :], step // 3, axis=1).reshape(C, step)
    out = np.empty(n, dtype=stack.dtype)
    for i in range(0, n, step):
        m = min(step, n - i)
        np.einsum("cp,cp->p", flat[:, i:i + m], tiled[:, :m], out=out[i:i + m])
    return out.reshape(stack.shape[1:])


def relight_rgb_gemm3(stack, w, power, block: int = 2048, workers: int = 2):
    """Blocks of pixels, each in one (3, C) @ (C, 3 m) product, split between threads (the third per-channel path)."""
    import threading

    C = stack.shape[0]
    wt = np.ascontiguousarray((w / power[:, None]).astype(stack.dtype).T)
    flat = stack.reshape(C, -1)
    n = flat.shape[1]
    out = np.empty((n // 3, 3), dtype=stack.dtype)
    step = block * 3

    def run(lo, hi):
        y = np.empty((3, step), dtype=stack.dtype)
        for i in range(lo, hi, step):
            m = min(step, hi - i)
            yb = y[:, :m]
            np.matmul(wt, flat[:, i:i + m], out=yb)
            yv = yb.reshape(3, m // 3, 3)
            for k in range(3):
                out[i // 3:(i + m) // 3, k] = yv[k, :, k]

    nb = -(-n // step)
    cuts = [min(n, (nb * j // workers) * step) for j in range(workers)] + [n]
    threads = [threading.Thread(target=run, args=(cuts[j], cuts[j + 1])) for j in range(1, workers)]
    for th in threads:
        th.start()
    run(cuts[0], cuts[1])
    for th in threads:
        th.join()
    return out.reshape(stack.shape[1:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--conditions", type=int, default=41)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--reps", type=int, default=15)
    a = ap.parse_args(argv)

    # torch's OpenMP workers spin after each parallel region (the copy) and would take the
    # two cores from the BLAS threads of the path timed next (relight's per-channel path
    # took 13-17 ms right after the copy, 8 ms after a NumPy copy); passive workers sleep.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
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
    ref = relight(stack, w3, power)
    for f in (relight_rgb_tiled, relight_rgb_strided, relight_rgb_gemm3):
        assert np.allclose(f(stack, w3, power), ref, rtol=1e-4, atol=1e-5), f"{f.__name__} disagrees with relight()"

    src = torch.from_numpy(stack)
    dst = torch.empty_like(src)
    t = interleaved_medians({"copy": lambda: dst.copy_(src),
                             "scalar": lambda: relight(stack, w1, power),
                             "rgb": lambda: relight(stack, w3, power)}, a.reps)
    tb = interleaved_medians({"copy": lambda: dst.copy_(src),
                              "tiled": lambda: relight_rgb_tiled(stack, w3, power),
                              "strided": lambda: relight_rgb_strided(stack, w3, power),
                              "gemm3": lambda: relight_rgb_gemm3(stack, w3, power)}, max(3, a.reps // 3))
    mb = stack.nbytes / 1e6
    print(f"# stack {stack.shape} float32 ({mb:.0f} MB), median of {a.reps} interleaved rounds, "
          f"numpy {np.__version__}, torch {torch.__version__} threads={torch.get_num_threads()}")
    for tt, rows in ((t, (("scalar", "relight (C,)"), ("rgb", "relight (C, 3)"))),
                     (tb, (("tiled", "(C, 3) tiled blocks (before)"), ("strided", "(C, 3) strided per channel"),
                             ("gemm3", "(C, 3) one 3-row gemm a block")))):
        print(f"torch copy_                    : {1000 * tt['copy']:7.2f} ms "
              f"({2 * mb / 1000 / tt['copy']:5.1f} GB/s read+write)")
        for key, label in rows:
            print(f"{label:31s}: {1000 * tt[key]:7.2f} ms ({mb / 1000 / tt[key]:5.1f} GB/s read)  "
                  f"ratio={tt[key] / tt['copy']:.3f}")
    print(f"ratio={t['scalar'] / t['copy']:.3f} ratio_rgb={t['rgb'] / t['copy']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
