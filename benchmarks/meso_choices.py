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
    python benchmarks/meso_choices.py --fast --prior median  # the --fast evaluation's data and settings

``--prior`` is the per-texel training statistic behind the atlas prior (``Settings.prior_stat``,
low-passed the same way either way): the default is the evaluation's (the median, chosen by
comparing the ``ema_flip`` line of the two priors on validation); ``--prior mean`` gives the other.

The data set is the default evaluation's: ``vhr meso evaluate`` makes it in ``meso-eval/data``,
and so does this probe when ``--data`` does not exist yet (about 1.5 hours on 2 cores). With
``--fast``: ``Settings.fast()`` (its moving average still set by ``--ema``) on the ``--fast``
evaluation's data (``meso-eval-fast/data``, made when missing in a few minutes).
``--every K`` also scores the four ways every K epochs of the same runs (their checkpoints
resume exactly), so the epoch count can be chosen on validation too: it prints the mean
``ema_flip`` per scored epoch and the epoch with the lowest. ``--workers W`` trains W seeds at a
time, each in its own process (default: the smaller of the seed count and the CPU count; the
numbers do not depend on it).

The last line printed is ``raw=<L1> raw_flip=<L1> ema=<L1> ema_flip=<L1> ratio=<ema_flip / raw>``
(with ``--every``, then ``best_epoch=<e>``): the means over seeds at the last epoch, and the ratio
of the chosen way to the raw weights'.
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
    ap.add_argument("--fast", action="store_true",
                    help="the --fast evaluation's settings and data (meso-eval-fast/data) instead of the default's")
    ap.add_argument("--data", default=None,
                    help="the data set (default: the evaluation's, meso-eval/data or meso-eval-fast/data; made "
                         "there when missing)")
    ap.add_argument("--seeds", default="0,1", help="comma-separated training seeds")
    ap.add_argument("--ema", type=float, default=0.995, help="decay of the weights' moving average, in (0, 1)")
    ap.add_argument("--prior", choices=PRIOR_STATS, default=None,
                    help="the per-texel training statistic behind the atlas prior (default: the evaluation's, "
                         f"{Settings.evaluation().prior_stat}; with --fast {Settings.fast().prior_stat})")
    ap.add_argument("--epochs", type=int, default=None, help="Texture2Disp epochs (default: Settings.evaluation()'s)")
    ap.add_argument("--every", type=int, default=None,
                    help="also score every K epochs (default: only at the last epoch)")
    ap.add_argument("--workers", type=int, default=None,
                    help="seeds trained at a time, each in its own process (default: min(seeds, CPUs))")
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
    if a.every is not None and a.every < 1:
        ap.error(f"--every must be >= 1, got {a.every}")
    if a.workers is not None and a.workers < 1:
        ap.error(f"--workers must be >= 1, got {a.workers}")
    a.data = a.data or ("meso-eval-fast/data" if a.fast else "meso-eval/data")
    a.prior = a.prior or (Settings.fast() if a.fast else Settings.evaluation()).prior_stat
    if Path(a.data).exists() and not (Path(a.data) / "manifest.json").is_file():
        ap.error(f"--data must be a data set folder with a manifest.json (vhr meso dataset), got {a.data!r}")
    return a


def _scores(net, va: dict, prior: np.ndarray, res: int, ck: Path) -> dict:
    """The four ways (:data:`WAYS`) of one run on validation: ``net`` holds the weight average,
    ``ck`` the raw weights (``net`` ends holding them)."""
    import torch

    from vhr.meso import resize, texture2disp
    from vhr.meso.metrics import metrics, pool

    n_out = va["total"].shape[1]

    def score(flip: bool) -> float:
        rows = []
        for i, x in enumerate(va["tex_in"]):
            low, high = texture2disp.predict(net, x, flip_average=flip)
            rows.append(metrics(resize(low, n_out) + resize(high, n_out) + prior, va, i, res, va["mm_per_texel"]))
        return pool(rows)["l1_mm"]

    out = {"ema": score(False), "ema_flip": score(True)}
    net.load_state_dict(torch.load(ck, weights_only=True)["model"])      # the raw weights
    out.update(raw=score(False), raw_flip=score(True))
    return out


def run_seed(s: int, st, tex_in, disp_in, va: dict, prior, res: int, stops, threads: int) -> dict:
    """One seed's Texture2Disp run (``st`` with ``seed=s``), scored at each epoch of ``stops``:
    epoch -> :func:`_scores`."""
    import torch

    from vhr.meso import texture2disp
    from vhr.meso.train import _t2d_config, t2d_train_config, train_texture2disp

    torch.set_num_threads(threads)
    os.environ.setdefault("VHR_NO_PROGRESS", "1")
    sts = replace(st, seed=s)
    net = texture2disp.build(_t2d_config(sts), seed=s)
    cfg = t2d_train_config(sts)
    curve = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        ck = Path(tmp) / f"seed{s}.t2d.train"
        for e in stops:
            train_texture2disp(net, tex_in, disp_in, cfg, checkpoint=ck, stop_after=e)   # ends with the average
            curve[e] = _scores(net, va, prior, res, ck)
            print(f"seed {s} epoch {e} ({time.perf_counter() - t0:.0f} s): validation L1 "
                  + " ".join(f"{w} {curve[e][w]:.6f}" for w in WAYS), flush=True)
    return curve


def main(argv=None) -> None:
    a = parse_args(argv)
    import torch

    from vhr.commands.meso import FAST_DATA, FULL_DATA
    from vhr.meso.dataset import Dataset, DatasetConfig, build, load_split
    from vhr.meso.evaluate import _subset, split_identities
    from vhr.meso.train import atlas_prior, input_targets

    threads = max(1, int(os.environ.get("VHR_TORCH_THREADS", "1")))   # as vhr meso evaluate
    torch.set_num_threads(threads)
    if (Path(a.data) / "manifest.json").is_file():
        ds = Dataset.open(a.data)
    else:
        print(f"making the evaluation's data set in {a.data} (cached for vhr meso evaluate)", flush=True)
        ds = build(Path(a.data), DatasetConfig(**(FAST_DATA if a.fast else FULL_DATA)), show_progress=True)
    sp = split_identities(ds)
    st = Settings.fast() if a.fast else Settings.evaluation()
    st = replace(st, t2d_epochs=a.epochs or st.t2d_epochs, t2d_ema=a.ema, prior_stat=a.prior)
    tr = load_split(_subset(ds, sp.train_seeds), "train", st.scale)
    va = load_split(_subset(ds, sp.val_seeds), "train", st.scale, window=tr["window"])
    # the model's targets and prior, as vhr.meso.train.train_model makes them
    prior = atlas_prior(tr["total"], st.scale, a.prior)
    disp_in = input_targets(tr["total"], prior, st.scale)
    stops = sorted(set(range(a.every, st.t2d_epochs + 1, a.every) if a.every else ()) | {st.t2d_epochs})
    print(f"train identities {list(sp.train_seeds)} ({len(tr['name'])} samples), validation {list(sp.val_seeds)} "
          f"({len(va['name'])} samples); {st.t2d_epochs} epochs, ema {a.ema}, prior: training {a.prior}", flush=True)
    workers = min(a.workers or os.cpu_count() or 1, len(a.seeds))
    job = (st, tr["tex_in"], disp_in, va, prior, ds.res, stops, threads)
    if workers <= 1:
        curves = {s: run_seed(s, *job) for s in a.seeds}
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futs = {s: pool.submit(run_seed, s, *job) for s in a.seeds}
            curves = {s: f.result() for s, f in futs.items()}
    mean = {e: {w: float(np.mean([curves[s][e][w] for s in a.seeds])) for w in WAYS} for e in stops}
    last = mean[st.t2d_epochs]
    tail = ""
    if a.every:
        print("epoch  mean ema_flip (validation L1, mm)")
        for e in stops:
            print(f"{e:5d}  {mean[e]['ema_flip']:.6f}")
        tail = f" best_epoch={min(stops, key=lambda e: mean[e]['ema_flip'])}"
    print(" ".join(f"{w}={last[w]:.6f}" for w in WAYS) + f" ratio={last['ema_flip'] / last['raw']:.4f}" + tail)


if __name__ == "__main__":
    main()
