"""Probe: the Texture2Disp U-Net's width (``Settings.t2d_width``, pix2pix's ``ngf``) on the
validation identities of ``vhr meso evaluate --fast``'s data.

The evaluation fixes the network settings in advance (docs/meso.md); this probe asks, on
validation only, whether a wider network would have been worth its cost. For each width it
runs :func:`vhr.meso.evaluate.evaluate` with ``Settings.fast()`` (or ``--default``'s
``Settings.evaluation()`` on a ``--data`` set made for it) and that width, one training seed,
into ``--work/w<width>``, with its results section sent to a scratch file (docs/results.md is
not touched), and prints the **validation** L1 overall and in the medium band of the networks
and the baselines, and the seconds each width took. Test scores are not printed: nothing is
chosen on them.

Usage::

    python benchmarks/meso_width.py                      # widths 16,32, seed 0, the --fast data
    python benchmarks/meso_width.py --widths 8,16,32 --seed 1

The last line printed is ``width_<w>=<full's validation L1, mm> ...`` for every width.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", default="16,32", help="comma-separated t2d widths (ngf)")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "vhr-meso-width"),
                    help="work folder (the --fast data set is made there when --data is not given)")
    ap.add_argument("--data", default=None, help="an existing data set (vhr meso dataset)")
    ap.add_argument("--default", action="store_true", help="Settings.evaluation() instead of Settings.fast()")
    a = ap.parse_args(argv)
    try:
        a.widths = [int(w) for w in a.widths.split(",")]
    except ValueError:
        ap.error(f"--widths must be comma-separated integers, got {a.widths!r}")
    if not a.widths or min(a.widths) < 1 or a.seed < 0:
        ap.error("need --widths >= 1 and --seed >= 0")
    return a


def main(argv=None) -> None:
    a = parse_args(argv)
    import torch

    from vhr.commands.meso import FAST_DATA
    from vhr.meso.dataset import Dataset, DatasetConfig, build
    from vhr.meso.evaluate import evaluate
    from vhr.meso.settings import Settings

    torch.set_num_threads(max(1, int(os.environ.get("VHR_TORCH_THREADS", "1"))))   # as vhr meso evaluate
    work = Path(a.work)
    ds = Dataset.open(a.data) if a.data else build(work / "data", DatasetConfig(**FAST_DATA), show_progress=False)
    base = Settings.evaluation() if a.default else Settings.fast()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["VHR_RESULTS_MD"] = str(Path(tmp) / "results.md")
        for w in a.widths:
            t0 = time.perf_counter()
            res = evaluate(ds, work / f"w{w}", replace(base, t2d_width=w), show_progress=False,
                           name=f"meso-width{w}", command=f"benchmarks/meso_width.py --widths {w}", seeds=(a.seed,))
            v = res["validation"]
            print(f"width {w}: {time.perf_counter() - t0:.0f} s (training seed {a.seed}; validation identities "
                  f"{res['info']['val_seeds']})", flush=True)
            for m in ("full", "single", "no_sr", "dark_is_deep", "train_mean", "zero"):
                if m in v:
                    print(f"  {m:14s} validation L1 {v[m]['l1_mm']:.5f} mm, medium band {v[m]['l1_medium_mm']:.5f} mm",
                          flush=True)
            out[w] = v["full"]["l1_mm"]
    print(" ".join(f"width_{w}={x:.5f}" for w, x in out.items()))


if __name__ == "__main__":
    main()
