"""DIS optical flow at full resolution (vhr's default) against OpenCV's MEDIUM preset as it is.

The MEDIUM preset stops at pyramid level 1 (half resolution) and upsamples; vhr's
reconstruction solves down to level 0 (``vhr.recon.warp.compute_flow(finest_scale=0)``).
Prints, for both on the same image pairs in the same run: the median time per flow field
and the mean end-point error (px) on two synthetic cases with a known flow: a uniform
shift of band-limited noise, and a flow varying over ``--period`` pixels (where half
resolution cannot follow); then the time ratio. Single-threaded OpenCV by default, as the
CI machine's 2 cores are shared by the pipeline's other work.

    PYTHONPATH=. python benchmarks/recon_flow.py [--size 512] [--period 32] [--reps 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time  # noqa: E402

from vhr.recon.warp import compute_flow, textured_pair, varying_pair  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512, help="image side (pixels)")
    ap.add_argument("--period", type=float, default=32.0, help="period of the varying flow (pixels)")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions per setting")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads")
    a = ap.parse_args()
    if a.size < 64 or a.reps < 1 or a.period <= 2 or a.threads < 1:
        ap.error("need --size >= 64, --reps >= 1, --period > 2, --threads >= 1")
    cv2.setNumThreads(a.threads)
    rng = np.random.default_rng(0)
    s0, s1 = textured_pair(a.size, (2.6, -1.3), rng)
    f0, f1, u = varying_pair(a.size, a.period, rng)
    b = 16
    rows = {}
    for name, fs in (("MEDIUM preset (level 1)", None), ("full resolution (level 0)", 0)):
        t = median_time(lambda fs=fs: compute_flow(f0, f1, "dis", finest_scale=fs), a.reps)
        fl = compute_flow(s0, s1, "dis", finest_scale=fs)[b:-b, b:-b]
        e_shift = float(np.hypot(fl[..., 0] - 2.6, fl[..., 1] + 1.3).mean())
        ff = compute_flow(f0, f1, "dis", finest_scale=fs)[b:-b, b:-b]
        e_fine = float(np.hypot(ff[..., 0] - u[b:-b, b:-b], ff[..., 1]).mean())
        rows[name] = (t, e_shift, e_fine)
        print(f"{name:<28} {t * 1e3:8.1f} ms/flow   EPE shift {e_shift:.3f} px   "
              f"EPE varying ({a.period:g} px period) {e_fine:.3f} px")
    (tm, _, em), (tf, _, ef) = rows.values()
    print(f"time ratio full / MEDIUM: {tf / tm:.2f}x   varying-flow EPE ratio full / MEDIUM: {ef / em:.2f}")


if __name__ == "__main__":
    main()
