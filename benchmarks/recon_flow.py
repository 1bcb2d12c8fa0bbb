"""Optical flow for the template warping (seed 3.4.1): DIS at full resolution (vhr's default)
against OpenCV's MEDIUM preset as it is, and DIS against DeepFlow.

The MEDIUM preset stops at pyramid level 1 (half resolution) and upsamples; vhr's
reconstruction solves down to level 0 (``vhr.recon.warp.compute_flow(finest_scale=0)``).
Prints, for both on the same image pairs in the same run: the median time per flow field
and the mean end-point error (px) on two synthetic cases with a known flow
(:mod:`vhr.recon.flow_pairs`): a uniform shift of band-limited noise, and a flow varying over
``--period`` pixels (where half resolution cannot follow); then the time ratio. Then each of
``--methods`` on the shifted pair (error and seconds per field) and the one of lowest
``epe + --px-per-second x seconds`` (:func:`select_flow_method`: a method must be that much
more accurate per extra second to win). Single-threaded OpenCV by default, as the CI
machine's 2 cores are shared by the pipeline's other work.

    python benchmarks/recon_flow.py [--size 512] [--period 32] [--reps 5] [--threads 1]
                                    [--methods dis,deepflow] [--px-per-second 0.05]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import cv2
import numpy as np
from _timing import median_time

from vhr.recon.flow_pairs import textured_pair, varying_pair
from vhr.recon.warp import FLOW_METHODS, compute_flow


@dataclass(frozen=True)
class FlowBenchmark:
    """One method's measurement: mean end-point error (px) and seconds per flow field."""

    method: str
    epe_px: float
    seconds: float


def benchmark_flow(size: int = 512, shift: tuple[float, float] = (3.3, -1.7), *, methods=FLOW_METHODS,
                   seed: int = 0, border: int = 16) -> list[FlowBenchmark]:
    """Each method's end-point error and time on :func:`textured_pair` (interior only)."""
    if size < 4 * border:
        raise ValueError(f"benchmark_flow(): 'size' must be >= {4 * border}, got {size}")
    rng = np.random.default_rng(seed)
    i0, i1 = textured_pair(size, shift, rng)
    out = []
    for m in methods:
        t0 = time.perf_counter()
        f = compute_flow(i0, i1, m)
        dt = time.perf_counter() - t0
        e = np.hypot(f[..., 0] - shift[0], f[..., 1] - shift[1])[border:-border, border:-border]
        out.append(FlowBenchmark(m, float(e.mean()), dt))
    return out


def flow_score(b: FlowBenchmark, px_per_second: float = 0.05) -> float:
    """Cost of a method: ``epe_px + px_per_second * seconds`` (lower is better)."""
    return b.epe_px + px_per_second * b.seconds


def select_flow_method(benchmarks: list[FlowBenchmark], px_per_second: float = 0.05) -> str:
    """The method of lowest :func:`flow_score` among measured ``benchmarks``."""
    if not benchmarks or px_per_second < 0:
        raise ValueError("select_flow_method(): needs measured 'benchmarks' and 'px_per_second' >= 0")
    return min(benchmarks, key=lambda b: flow_score(b, px_per_second)).method


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512, help="image side (pixels)")
    ap.add_argument("--period", type=float, default=32.0, help="period of the varying flow (pixels)")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions per setting")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads")
    ap.add_argument("--methods", default=",".join(FLOW_METHODS), help="flow methods to compare (comma-separated)")
    ap.add_argument("--px-per-second", type=float, default=0.05,
                    help="end-point error (px) a method must gain per extra second to be picked")
    a = ap.parse_args()
    methods = [m for m in a.methods.split(",") if m]
    if a.size < 64 or a.reps < 1 or a.period <= 2 or a.threads < 1 or a.px_per_second < 0 \
            or not methods or any(m not in FLOW_METHODS for m in methods):
        ap.error(f"need --size >= 64, --reps >= 1, --period > 2, --threads >= 1, --px-per-second >= 0, "
                 f"--methods among {FLOW_METHODS}")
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
    bench = benchmark_flow(a.size, methods=methods)
    for m in bench:
        print(f"{m.method:<28} {m.seconds * 1e3:8.1f} ms/flow   EPE shift (3.3, -1.7) {m.epe_px:.3f} px   "
              f"score {flow_score(m, a.px_per_second):.3f}")
    print(f"picked at {a.px_per_second:g} px per second: {select_flow_method(bench, a.px_per_second)}")
    (tm, _, em), (tf, _, ef) = rows.values()
    print(f"time ratio full / MEDIUM: {tf / tm:.2f}x   varying-flow EPE ratio full / MEDIUM: {ef / em:.2f}")


if __name__ == "__main__":
    main()
