"""Probe: the weight average and the mirrored-texture average of the default meso evaluation, on validation.

The two Texture2Disp settings ``Settings.evaluation()`` takes from validation: the moving
average of the generators' weights (``Settings.t2d_ema``) and the average with the mirrored
texture's prediction (``Settings.t2d_flip_average``).

For each training seed it trains Texture2Disp once with ``Settings.evaluation()`` (the moving
average kept beside the raw weights, ``--ema``) on the training identities of the data set's
three-way split (:func:`vhr.meso.evaluate.split_identities`), and scores four ways of using that
one run on the **validation** identities: the raw weights or the average, each with and
without the mirrored-texture average. The scores are the evaluation's L1 (mm, the
:mod:`vhr.meso.metrics` of the ``no_sr`` path: D_L and D_H bicubic, plus the atlas prior).
The four share one training run per seed, so they are compared pairwise, free of the
seed-to-seed spread. Test scores are not computed: nothing is chosen on them.

Usage::

    python benchmarks/meso_choices.py                        # ./meso-eval/data, seeds 0,1
    python benchmarks/meso_choices.py --data DIR --seeds 0,1,2 --ema 0.99
    python benchmarks/meso_choices.py --prior mean         # the atlas prior as the training mean

``--prior`` is the per-texel training statistic behind the atlas prior (``Settings.prior_stat``,
low-passed the same way either way): the default is the evaluation's (the median, chosen by
comparing the ``ema_flip`` line of the two priors on validation); ``--prior mean`` gives the other.

The data set is the default evaluation's: ``vhr meso evaluate`` makes it in ``meso-eval/data``,
and so does this probe when ``--data`` does not exist yet (about 1.5 hours on 2 cores).
The last line printed is ``raw=<L1> raw_flip=<L1> ema=<L1> ema_flip=<L1> ratio=<ema_flip / raw>``:
the means over seeds, and the ratio of the chosen way to the raw weights'.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vhr.meso.settings import PRIOR_STATS, Settings

WAYS = ("raw", "raw_flip", "ema", "ema_flip")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="meso-eval/data",
                    help="the data set (default: the default evaluation's; made there when missing)")
    ap.add_argument("--seeds", default="0,1", help="comma-separated training seeds")
    ap.add_argument("--ema", type=float, default=0.995, help="decay of the weights' moving average, in (0, 1)")
    ap.add_argument("--prior", choices=PRIOR_STATS, default=Settings.evaluation().prior_stat,
                    help="the per-texel training statistic behind the atlas prior (default: the evaluation's, "
                         f"{Settings.evaluation().prior_stat})")
    ap.add_argument("--epochs", type=int, default=None, help="Texture2Disp epochs (default: Settings.evaluation()'s)")
    a = ap.parse_args(argv)
    try:
        a.seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds must be comma-separated integers, got {a.seeds!r}")
    if not a.seeds or min(a.seeds) < 0:
        ap.error(f"--seeds must be integers >= 0, got {a.seeds}")
    if not 0.0 < a.ema < 1.0:
        ap.error(f"--ema must be in (0, 1), got {a.ema}")
    if a.epochs is not None and a.epochs < 1:
        ap.error(f"--epochs must be >= 1, got {a.epochs}")
    if Path(a.data).exists() and not (Path(a.data) / "manifest.json").is_file():
        ap.error(f"--data must be a data set folder with a manifest.json (vhr meso dataset), got {a.data!r}")
    return a


def main(argv=None) -> None:
    a = parse_args(argv)
    import torch

    from vhr.commands.meso import FULL_DATA
    from vhr.meso import resize, texture2disp
    from vhr.meso.dataset import Dataset, DatasetConfig, build, load_split
    from vhr.meso.evaluate import _subset, split_identities
    from vhr.meso.metrics import metrics, pool
    from vhr.meso.train import (
        _t2d_config,
        atlas_prior,
        input_targets,
        t2d_train_config,
        train_texture2disp,
    )

    torch.set_num_threads(max(1, int(os.environ.get("VHR_TORCH_THREADS", "1"))))   # as vhr meso evaluate
    if (Path(a.data) / "manifest.json").is_file():
        ds = Dataset.open(a.data)
    else:
        print(f"making the default evaluation's data set in {a.data} (cached for vhr meso evaluate)", flush=True)
        ds = build(Path(a.data), DatasetConfig(**FULL_DATA), show_progress=True)
    sp = split_identities(ds)
    st = Settings.evaluation()
    st = replace(st, t2d_epochs=a.epochs or st.t2d_epochs)
    tr = load_split(_subset(ds, sp.train_seeds), "train", st.scale)
    va = load_split(_subset(ds, sp.val_seeds), "train", st.scale, window=tr["window"])
    # the model's targets and prior, as vhr.meso.train.train_model makes them
    prior = atlas_prior(tr["total"], st.scale, a.prior)
    disp_in = input_targets(tr["total"], prior, st.scale)
    n_out = tr["total"].shape[1]
    print(f"train identities {list(sp.train_seeds)} ({len(tr['name'])} samples), validation {list(sp.val_seeds)} "
          f"({len(va['name'])} samples); {st.t2d_epochs} epochs, ema {a.ema}, prior: training {a.prior}", flush=True)

    def score(net, flip: bool) -> float:
        rows = []
        for i, x in enumerate(va["tex_in"]):
            low, high = texture2disp.predict(net, x, flip_average=flip)
            rows.append(metrics(resize(low, n_out) + resize(high, n_out) + prior, va, i, ds.res, va["mm_per_texel"]))
        return pool(rows)["l1_mm"]

    res = {w: [] for w in WAYS}
    with tempfile.TemporaryDirectory() as tmp:
        for s in a.seeds:
            t0 = time.perf_counter()
            sts = replace(st, seed=s, t2d_ema=a.ema)
            net = texture2disp.build(_t2d_config(sts), seed=s)
            cfg = t2d_train_config(sts)
            ck = Path(tmp) / f"seed{s}.t2d.train"
            train_texture2disp(net, tr["tex_in"], disp_in, cfg, checkpoint=ck)   # ends with the average
            res["ema"].append(score(net, False))
            res["ema_flip"].append(score(net, True))
            net.load_state_dict(torch.load(ck, weights_only=True)["model"])      # the raw weights
            res["raw"].append(score(net, False))
            res["raw_flip"].append(score(net, True))
            print(f"seed {s} ({time.perf_counter() - t0:.0f} s): validation L1 "
                  + " ".join(f"{w} {res[w][-1]:.6f}" for w in WAYS), flush=True)
    print(" ".join(f"{w}={np.mean(res[w]):.6f}" for w in WAYS) + f" ratio={np.mean(res['ema_flip']) / np.mean(res['raw']):.4f}")


if __name__ == "__main__":
    main()
