"""Benchmark: mesoscopic inference time on the CPU, from a 1K texture to the final 4K map.

The seed (4.7) reports about 1 s to infer both 1K maps (D_L and D_H, Texture2Disp's two
pix2pix branches) and about 5 s to super-resolve to 4K, on a Titan X GPU. This runs
:func:`vhr.meso.infer` with the seed's architectures (pix2pix U-Net ``depth=8, ngf=64``
per branch; ESPCN (64, 32) with 64x64 patches, overlap 16, x4, image quilting) with
random weights (the time does not depend on them) on a random 1K texture, and reports
wall and process CPU time per stage (``texture2disp``, ``medium_up`` (bicubic D_L),
``sr_net``, ``quilting``), the quilting step's share of the super-resolution step and of the
total, and the ratios to the seed's figures. The first run warms up (oneDNN kernel
selection) and is not counted unless ``--repeat 1``.

Torch uses ``--threads`` intra-op threads (default 1: on a shared machine more threads
can be slower; the times are for that many threads).

Usage::

    python benchmarks/meso_infer.py               # 1K -> 4K, the seed's sizes
    python benchmarks/meso_infer.py --quick       # 256 -> 1K smoke run
    python benchmarks/meso_infer.py --size 512 --threads 2

The last line printed is ``ratio_t2d=<ours/seed> ratio_sr=<ours/seed> quilting_share=<q>``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

SEED_T2D_S = 1.0   # both 1K maps, Titan X (seed 4.7)
SEED_SR_S = 5.0    # 1K -> 4K super-resolution, Titan X


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024, help="input texture side (a power of two)")
    ap.add_argument("--quick", action="store_true", help="256 input (1K output)")
    ap.add_argument("--threads", type=int, default=int(os.environ.get("VHR_TORCH_THREADS", "1")))
    ap.add_argument("--repeat", type=int, default=2, help="runs; the first is a warm-up when > 1")
    ap.add_argument("--small", action="store_true", help="the small CPU networks instead of the seed's")
    args = ap.parse_args(argv)
    size = 256 if args.quick else args.size

    import numpy as np
    import torch

    from vhr.meso import infer, superres, texture2disp

    torch.set_num_threads(max(1, args.threads))
    t2d = texture2disp.build(texture2disp.T2DConfig.small() if args.small else texture2disp.T2DConfig())
    sr = superres.build(superres.SRConfig())
    tex = np.random.default_rng(0).random((size, size, 3)).astype(np.float32)
    runs = []
    for k in range(max(1, args.repeat)):
        tm: dict = {}
        t0 = time.perf_counter()
        out = infer(tex, t2d, sr, timings=tm)
        tm["wall"] = time.perf_counter() - t0
        runs.append(tm)
        print(f"run {k}: total {tm['total']:.2f} s (cpu {tm['cpu_total']:.2f} s)", flush=True)
    tm = runs[-1] if len(runs) == 1 else {k: float(np.median([r[k] for r in runs[1:]])) for k in runs[0]}
    n_out = out["total"].shape[0]
    sr_s = tm["sr_net"] + tm["quilting"]
    print(f"meso inference on the CPU ({torch.get_num_threads()} torch thread(s), {os.cpu_count()} cores seen; "
          f"T2D {'small' if args.small else 'seed (pix2pix depth 8, ngf 64)'}; SR ESPCN x4, 64 px patches)")
    print(f"input {size}x{size} -> output {n_out}x{n_out}")
    print(f"{'stage':14s} {'wall s':>9s} {'cpu s':>9s}")
    for k in ("texture2disp", "medium_up", "sr_net", "quilting", "total"):
        print(f"{k:14s} {tm[k]:9.3f} {tm['cpu_' + k]:9.3f}")
    scale_px = (1024 / size) ** 2  # the seed's figures are for a 1K input
    print(f"seed (Titan X GPU): texture2disp {SEED_T2D_S:.1f} s for both 1K maps, {SEED_SR_S:.1f} s to 4K")
    if size != 1024:
        print(f"(input is {size}, not 1K: the ratios below compare our time scaled by {scale_px:g}x the pixels)")
    r_t2d = tm["texture2disp"] * scale_px / SEED_T2D_S
    r_sr = sr_s * scale_px / SEED_SR_S
    q_share = tm["quilting"] / max(sr_s, 1e-12)
    print(f"quilting: {tm['quilting']:.3f} s = {100 * q_share:.1f} % of the super-resolution step, "
          f"{100 * tm['quilting'] / max(tm['total'], 1e-12):.1f} % of the total")
    c_t2d = tm["cpu_texture2disp"] * scale_px / SEED_T2D_S
    c_sr = (tm["cpu_sr_net"] + tm["cpu_quilting"]) * scale_px / SEED_SR_S
    print(f"process CPU time over the seed's GPU time: texture2disp {c_t2d:.2f}x, super-resolution {c_sr:.2f}x "
          f"(wall time is what the ratios below use)")
    print(f"ratio_t2d={r_t2d:.2f} ratio_sr={r_sr:.2f} quilting_share={q_share:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
