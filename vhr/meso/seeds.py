"""Train an evaluation's per-seed model bundles, several at once in worker processes.

``vhr meso evaluate`` trains the same networks once per training seed (a trained result is a
mean and spread, seed 4.7's protocol in :mod:`vhr.meso.evaluate`). The seeds are independent
and each network is small enough that one torch thread serves it best, so on a machine with
more cores than one the seeds train side by side: :func:`train_seeds` with ``workers`` > 1
runs each seed's :func:`vhr.meso.train.train_model` calls (the full model, then the
``single`` ablation) in its own process (``concurrent.futures`` with the ``spawn`` start
method: a forked torch can deadlock on its thread pools), each with the parent's torch
thread count. The bundles and checkpoints are the same files a one-process run writes
(``<out>/seed<s>/model.pt``, ``model_single.pt`` and their ``.train`` checkpoints), so a
killed run resumes either way, and the numbers do not depend on ``workers`` (each seed's run
is seeded by itself alone).
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from vhr.errors import check
from vhr.meso.settings import Settings
from vhr.meso.train import train_model
from vhr.progress import progress

BUNDLES = ("model.pt", "model_single.pt")


@dataclass(frozen=True)
class SeedTraining:
    """What :func:`train_seeds` did: ``per_seed`` (seed -> :func:`train_seed`'s timings),
    ``wall_s`` (the seconds the whole call took) and ``workers`` (processes at a time)."""

    per_seed: dict
    wall_s: float
    workers: int


def seed_dir(out, seed: int) -> Path:
    """The folder of one training seed's bundles: ``<out>/seed<s>``."""
    return Path(out) / f"seed{int(seed)}"


def _stored(path: Path) -> dict:
    """A bundle's ``settings`` and ``train_s`` ({} for a missing or unreadable one)."""
    import torch  # lazy: torch only where networks are trained

    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - an unreadable bundle is simply retrained
        return {}
    return {"settings": ck.get("settings"), "train_s": float(ck.get("train_s", 0.0))}


def is_reused(out, st: Settings) -> bool:
    """Whether both of a seed's bundles already exist with exactly the settings ``st`` (seed
    included): :func:`vhr.meso.train.train_model` then only rewrites them from finished checkpoints."""
    return _reused(_read_bundles(out, st), st)


def _read_bundles(out, st: Settings) -> dict:
    """Bundle name -> :func:`_stored` of the seed ``st.seed``'s bundles (read once)."""
    return {b: _stored(seed_dir(out, st.seed) / b) for b in BUNDLES}


def _reused(stored: dict, st: Settings) -> bool:
    return all(v.get("settings") == asdict(st) for v in stored.values())


def train_seed(data: dict, out, st: Settings, threads: int | None = None) -> dict:
    """Train (or resume, or reuse) the full and ``single`` bundles of the seed ``st.seed`` into
    :func:`seed_dir`; returns ``{"train_full_s", "train_single_s", "reused"}``: the training
    seconds of each bundle (for a reused one, the seconds its bundle records from the run that
    trained it, which the rewritten bundle keeps). ``threads``: the torch thread count to set
    first (a worker process), None: leave it."""
    if threads is not None:
        import torch

        torch.set_num_threads(int(threads))
        os.environ["VHR_NO_PROGRESS"] = "1"           # one bar in the parent, not one per worker
    sd = seed_dir(out, st.seed)
    stored = _read_bundles(out, st)
    reused = _reused(stored, st)
    tt = {"reused": reused}
    for key, name, single in (("train_full_s", "model.pt", False), ("train_single_s", "model_single.pt", True)):
        spent = stored[name].get("train_s", 0.0) if reused else 0.0
        t = time.perf_counter()
        train_model(data, sd / name, st, single=single, spent_s=spent)
        tt[key] = spent + time.perf_counter() - t
    return tt


def train_seeds(data: dict, out, st: Settings, seeds, workers: int = 1, show_progress: bool = True) -> SeedTraining:
    """:func:`train_seed` for every seed of ``seeds`` (``replace(st, seed=s)``), ``workers`` at a
    time in worker processes (1, or one seed left to train: in this process, one after the other)."""
    seeds = [int(s) for s in seeds]
    check(int(workers) >= 1, "train_seeds()", "workers", ">= 1", workers)
    t0 = time.perf_counter()
    out_t: dict = {}
    todo = [s for s in seeds if not is_reused(out, replace(st, seed=s))]
    n = min(int(workers), len(todo))
    if n <= 1:
        for s in seeds:
            out_t[s] = train_seed(data, out, replace(st, seed=s))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        import torch

        for s in seeds:
            if s not in todo:
                out_t[s] = train_seed(data, out, replace(st, seed=s))
        threads = torch.get_num_threads()
        with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn")) as pool:
            futs = {pool.submit(train_seed, data, out, replace(st, seed=s), threads): s for s in todo}
            for f in progress(as_completed(futs), total=len(futs), desc=f"training seeds, {n} at a time",
                              disable=not show_progress):
                out_t[futs[f]] = f.result()
    return SeedTraining({s: out_t[s] for s in seeds}, time.perf_counter() - t0, max(1, n))


__all__ = ["BUNDLES", "SeedTraining", "is_reused", "seed_dir", "train_seed", "train_seeds"]
