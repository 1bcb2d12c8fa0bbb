"""Benchmark: the cost of ``vhr relight evaluate`` for a preset, from a measured training step.

Times training steps of a preset's network (:func:`vhr.relight.config.preset_config`) at
its crop size and batch, with the losses it trains with (L1, or the EfficientNet-Lite0
features when the preset has them) and the torch relighting layer, on random data of the
right shapes: ``--reps`` supervised steps (both losses) and ``--reps`` video steps
(rendering loss only), the median of each after two warm-up steps. Peak memory is the
process's maximum resident set (``ru_maxrss``) after the steps, which holds the data set
of the preset in float32 as the evaluation does (exemplar OLAT sets and the video).

The estimate of the whole evaluation: steps per run (supervised epochs x ceil(E / batch)
+ video epochs x ceil(T_transductive / batch), per cycle, over the schedule; the
supervised-only variant drops the video epochs) x runs (3 variants x (learning rates +
seeds - 1)) x the measured step time, plus ``--render-s`` seconds for rendering the data
set (measure it once, e.g. from a cached data set's ``manifest.json`` ``seconds``; 0 to
leave it out). Checkpoint selection and scoring add little (a few predictions).

The last line printed is exactly ``step_s=<sup> step_video_s=<video> peak_gb=<GB>
est_train_s=<s> est_total_s=<s>``.

Usage::

    python benchmarks/relight_train.py --preset default --render-s 300
    python benchmarks/relight_train.py --preset seed --reps 3     # the seed's (a GPU run; slow here)
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import time


def steps_per_run(cfg, video: bool = True) -> int:
    """Optimizer steps of one training run of ``cfg`` (``video=False``: supervised-only)."""
    from vhr.relight.config import split_frames

    e, b = cfg.data.exemplars, cfg.batch_size
    t = len(split_frames(cfg)["transductive"])
    cycle = cfg.supervised_epochs + cfg.video_epochs
    full, rest = divmod(cfg.epochs, cycle)
    sup_epochs = full * cfg.supervised_epochs + min(rest, cfg.supervised_epochs)
    vid_epochs = (cfg.epochs - sup_epochs) if video else 0
    return sup_epochs * math.ceil(e / b) + vid_epochs * math.ceil(t / b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default", choices=["default", "seed", "fast"])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--render-s", type=float, default=0.0, help="seconds to render the data set (added)")
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from vhr.relight.config import preset_config, split_frames
    from vhr.relight.losses import EfficientNetFeatures, RelightLoss
    from vhr.relight.render_layer import RelightRenderer
    from vhr.relight.unet import UNet, UNetConfig

    torch.set_num_threads(args.threads)
    cfg = preset_config(args.preset)
    s, b, c = cfg.data.size, cfg.batch_size, 41
    e, t = cfg.data.exemplars, len(split_frames(cfg)["transductive"])
    rng = np.random.default_rng(0)
    # the data set as the evaluation holds it (float32): exemplar OLATs, inputs, the video
    olat = torch.as_tensor(rng.uniform(0, 0.05, (e, c, 3, s, s)).astype(np.float32))
    inputs = torch.as_tensor(rng.uniform(0, 0.8, (e, 3, s, s)).astype(np.float32))
    video = torch.as_tensor(rng.uniform(0, 0.8, (cfg.data.frames, 3, s, s)).astype(np.float32))
    mask = torch.ones(b, s, s)
    w = torch.as_tensor(rng.uniform(0, 0.05, (c, 3)).astype(np.float32))
    model = UNet(UNetConfig(depth=cfg.depth, base_width=cfg.base_width, max_width=cfg.max_width, out_conditions=c,
                            output=cfg.output, head_kernel=cfg.head_kernel, output_stride=cfg.output_stride,
                            ratio_max=2.0))
    model.train()
    loss = RelightLoss(RelightRenderer(w, backend="torch"), extractor=EfficientNetFeatures() if cfg.features else False)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def step(sup: bool):
        x = inputs[:b] if sup else video[:b]
        pred = model(x * mask[:, None])
        terms = loss(pred, x, mask, olat[:b] if sup else None)
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        opt.step()

    times = {}
    for name, sup in (("sup", True), ("video", False)):
        for _ in range(2):
            step(sup)
        ts = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            step(sup)
            ts.append(time.perf_counter() - t0)
        times[name] = statistics.median(ts)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20   # KiB -> GiB
    runs_per_variant = len(cfg.lr_grid) + cfg.seeds - 1
    n_full, n_sup = steps_per_run(cfg), steps_per_run(cfg, video=False)
    vid_steps = n_full - n_sup
    per_full = n_sup * times["sup"] + vid_steps * times["video"]
    per_sup = n_sup * times["sup"]
    est_train = runs_per_variant * (2 * per_full + per_sup)
    print(f"# torch {torch.__version__}, {torch.get_num_threads()} threads; preset {args.preset}: {s} x {s}, "
          f"depth {cfg.depth}, widths {cfg.base_width}..{cfg.max_width}, head {cfg.head_kernel}, batch {b}, "
          f"features {cfg.features}; {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters")
    print(f"# steps per run: full {n_full} ({vid_steps} video), supervised-only {n_sup}; runs: 3 variants x "
          f"{runs_per_variant} ({len(cfg.lr_grid)} learning rates + {cfg.seeds - 1} more seeds); "
          f"E = {e}, T transductive = {t}")
    print(f"# median step: supervised {times['sup']:.3f} s, video {times['video']:.3f} s; "
          f"one full run {per_full:.0f} s; training {est_train:.0f} s = {est_train / 3600:.2f} h; "
          f"+ render {args.render_s:.0f} s")
    print(f"step_s={times['sup']:.4g} step_video_s={times['video']:.4g} peak_gb={peak_gb:.3g} "
          f"est_train_s={est_train:.4g} est_total_s={est_train + args.render_s:.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
