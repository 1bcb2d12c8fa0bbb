"""Benchmark: relit PSNR of the choose frames against training, for one seed of ``full``.

Trains (or reuses from the cache under the data set, the evaluation's own cache key)
the ``full`` variant of a preset with seed 0 at lr 1e-3 through
:func:`vhr.relight.variants.train_variant` with the checkpoint selector of
``vhr relight evaluate``, and prints the relit PSNR of the **choose frames** at each
checkpoint evaluation beside the two baselines' on the same frames. Only the choose
frames' held-out OLAT sets are read, so the scored frames stay unseen: a curve of where
a preset's margin goes, not a result.

Usage::

    python benchmarks/relight_curve.py default [DATA_ROOT]      # about 20 min on 2 loaded cores
    python benchmarks/relight_curve.py fast [DATA_ROOT] --no-train
    python benchmarks/relight_curve.py default size=256 depth=6 epochs=264   # another size or schedule

``NAME=VALUE`` arguments replace a field of the preset's ``EvalConfig`` or of its
``DataConfig`` (``size``, ``frames``, ...), to see where a larger preset's margin goes on
the choose frames before sizing a preset (the scored frames stay unseen).

The last line printed is ``best=<full's best> nearest=<nearest+flow> sh=<sh-lambert>``.
"""

from __future__ import annotations

import sys
import time


def with_overrides(cfg, pairs):
    """``cfg`` with each ``NAME=VALUE`` applied to the EvalConfig or its DataConfig (the field's type)."""
    from dataclasses import fields, replace

    data = cfg.data
    for pair in pairs:
        k, v = pair.split("=", 1)
        target = data if k in {f.name for f in fields(data)} else cfg
        if k not in {f.name for f in fields(target)}:
            raise SystemExit(f"relight_curve: {k!r} must be a field of EvalConfig or DataConfig")
        val = type(getattr(target, k))(v) if not isinstance(getattr(target, k), bool) else v in ("1", "true", "True")
        if target is data:
            data = replace(data, **{k: val})
        else:
            cfg = replace(cfg, **{k: val})
    return replace(cfg, data=data)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    import numpy as np
    import torch

    from vhr.relight.calibration import fit_calibration, linearize_frames
    from vhr.relight.capture import build_dataset
    from vhr.relight.config import cache_root, preset_config, split_frames
    from vhr.relight.dataset import load_dataset, load_heldout
    from vhr.relight.evaluate import SH_FORMS, all_baselines
    from vhr.relight.infer import predict_olat
    from vhr.relight.metrics import psnr_images
    from vhr.relight.scoring import hdri_weights, relit
    from vhr.relight.variants import selection_of, train_variant

    torch.set_num_threads(2)
    over = [a for a in argv if "=" in a]
    argv = [a for a in argv if "=" not in a]
    cfg = with_overrides(preset_config(argv[0] if argv else "fast"), over)
    root = argv[1] if len(argv) > 1 and not argv[1].startswith("--") else cache_root()
    path = build_dataset(cfg.data, root, show_progress=False)
    ds = load_dataset(path)
    cal = fit_calibration(ds, "dual")
    parts = split_frames(cfg)
    tr, ch = parts["transductive"], parts["choose"]
    alpha = ds.video_alpha[ch] > 0.5
    ws, _ = hdri_weights(ds, cfg.hdris)
    x, m = linearize_frames(ds.video_encoded, cal)[ch], ds.video_grabcut[ch]
    gt = load_heldout(path, ch)                        # the choose frames only
    gtr = {h: np.clip(relit(gt, ws[h]), 0, 1) for h in cfg.hdris}

    def psnr(rel):
        return float(np.mean([psnr_images(np.clip(rel[h], 0, 1), gtr[h], alpha).mean() for h in cfg.hdris]))

    lin = linearize_frames(ds.video_encoded, cal)
    base, _ = all_baselines(ds, cal, lin, ch, ws)   # the SH baseline in its best form, as evaluate chooses it
    sh = {form: psnr(base["sh-lambert"][form][1]) for form in SH_FORMS}
    p_near = psnr(base["nearest+flow"][1])
    p_sh = max(sh.values())
    print(f"# choose frames {ch}: nearest+flow {p_near:.2f}, sh-lambert {p_sh:.2f} ("
          + ", ".join(f"{k} {v:.2f}" for k, v in sh.items()) + ")")
    best = float("nan")
    if "--no-train" not in argv:
        key = f"choose={ch} hdris={list(cfg.hdris)} relit-psnr"     # as vhr.relight.evaluate names it

        def score(model):
            pr = predict_olat(model, x, m)
            return psnr({h: relit(pr, ws[h]) for h in cfg.hdris})
        t0 = time.perf_counter()
        _, ck = train_variant(ds, cal, cfg, "full", show_progress=False, lr=1e-3, seed=cfg.seed, video_frames=tr,
                              selector=score, select_key=key)
        sel = selection_of(ck)
        best = sel["best_score"]
        print(f"# full, seed {cfg.seed}, lr 1e-3, {time.perf_counter() - t0:.0f} s: "
              + ", ".join(f"epoch {e}: {v:.2f}" for e, v in zip(sel["epochs"], sel["scores"])))
    print(f"# {', '.join(over) or 'the preset as it is'}")
    print(f"best={best:.2f} nearest={p_near:.2f} sh={p_sh:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
