"""Benchmark: relighting-network inference, frames per second at 512 x 512 on the CPU.

The seed's U-Net (depth 10, base width 32, 41 OLAT conditions out; :class:`vhr.relight.unet.UNet`)
and the ``--fast`` one of ``vhr relight evaluate`` (depth 5, base width 16, max width 128),
both in eval mode under ``torch.no_grad()``, batch ``--batch``, plus the relighting of the
predicted OLAT set with one HDRI's 41 weights (eq. 5.3, NumPy). Each time is the median of
``--reps`` repetitions after one warm-up. The last line printed is exactly
``ratio=<fast fps / default fps>``.

Usage::

    python benchmarks/relight_infer.py                 # 512 x 512, torch's default threads
    python benchmarks/relight_infer.py --threads 2 --reps 3 --res 256
"""

from __future__ import annotations

import argparse

import numpy as np
from _timing import median_time  # benchmarks/_timing.py


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)

    import torch

    from vhr.relight.unet import UNet, UNetConfig

    if args.threads:
        torch.set_num_threads(args.threads)
    configs = {"default (depth 10)": UNetConfig(),
               "fast (depth 5)": UNetConfig(depth=5, base_width=16, max_width=128)}
    x = torch.rand(args.batch, 3, args.res, args.res)
    w = np.random.default_rng(0).uniform(0, 0.05, size=(41, 3)).astype(np.float32)
    fps = {}
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, input {tuple(x.shape)}")
    for name, cfg in configs.items():
        torch.manual_seed(0)
        net = UNet(cfg).eval()
        n_par = sum(p.numel() for p in net.parameters())

        def run(net=net):
            with torch.no_grad():
                out = net(x)
            o = out.numpy()
            np.einsum("ck,bckhw->bkhw", w, o, optimize=True)

        t = median_time(run, args.reps)
        fps[name] = args.batch / t
        print(f"{name:20s} {n_par / 1e6:7.2f} M params  {t:8.3f} s/batch  {fps[name]:7.3f} frames/s")
    f_def, f_fast = fps["default (depth 10)"], fps["fast (depth 5)"]
    print(f"ratio={f_fast / f_def:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
