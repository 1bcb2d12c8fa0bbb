"""``vhr meso evaluate``: every method trained on the training identities, every choice made
on the validation identities, scored once on the test identities (seed 4.7).

The protocol (choices the seed leaves open are stated here):

* **Split** (:func:`split_identities`, :class:`Split`): the dataset's held-out identities are
  the test set; the last ``validation`` of its other identities (default a fifth, at least
  one) are the validation set; the rest train the networks, the atlas prior and
  ``train_mean``. Chosen on validation: the networks' soft thresholds, dark-is-deep's high-pass
  size and both of its scales, darker-is-deeper's scales, and which baseline is "the best
  baseline" of the key line. The network settings (:class:`vhr.meso.settings.Settings`) are
  fixed in advance, but for the default's weight average, mirrored-texture average and the
  atlas prior's statistic (the training median), chosen on its validation identities
  (``benchmarks/meso_choices.py``); nothing is chosen on test. A dataset with a single
  training identity has no identity to spare: its validation set is then the training
  identity itself, and the split text says so.
* **Data**: :func:`vhr.meso.dataset.load_split` crops every map to the face window; the
  network input is the window's texture box-downsampled by the SR factor ``scale`` (4 in the
  seed: 1K -> 4K); every method outputs the displacement at the window's full resolution,
  compared with the subject's exact ground truth (mm).
* **Methods** (:data:`METHODS`): ``full`` (:meth:`vhr.meso.model.Model.predict`: Texture2Disp's
  two branches at the input size, D_L bicubic, D_H by the patch SR network with quilting, the
  residual from the atlas prior soft-thresholded at the ``tau`` fitted on validation,
  :mod:`vhr.meso.shrink`, per seed, and kept in the bundle); ``full_raw`` (the same without the
  threshold); ablations ``no_sr`` (D_H bicubic instead of the SR network, the full bundle's
  threshold) and ``single`` (one pix2pix branch trained on the unseparated displacement,
  bicubic up, its own threshold fitted on validation); baselines
  (:mod:`vhr.meso.darkdeep`, from the same input texture, upsampled bicubically, each added to
  the networks' own atlas prior :attr:`vhr.meso.model.Model.prior`): ``dark_is_deep`` (size
  and scale fitted for L1 on validation), ``dark_is_deep_rms`` (the same size, the scale that
  gives it the RMS of the true high band on validation, as its users set it) and
  ``darker_is_deeper`` (run only when every validation and test identity has its own neutral
  texture; scales fitted by least squares on validation); ``dark_is_deep`` and
  ``darker_is_deeper`` (fitted to the truth) also get the networks' soft threshold, fitted on
  validation (:data:`SHRUNK_BASELINES`); references ``zero`` (no detail), ``train_mean``
  (the per-texel mean training displacement) and ``train_median`` (the per-texel median: the
  L1-optimal map that ignores the input); the ground-truth oracles of
  :func:`vhr.meso.ceiling.oracle_predictions` (test only).
* **Metrics**: :mod:`vhr.meso.metrics` (L1 overall, on pigment-only texels, per band, and on
  the wrinkle and flat texels of :func:`vhr.meso.ceiling.wrinkle_masks`, so the table says where
  the error lies; normal-map angular error), pooled over the texels of a split.
* **Best baseline** (:data:`BASELINES`): of ``train_mean``, ``train_median``, ``zero`` and
  ``dark_is_deep``, the one with the lowest validation L1, chosen separately for the overall
  and the pigment L1; the key line reports its test score. The goal check also reports the
  overall ratio against the best of the three baselines issue 18 names (:data:`NAMED_BASELINES`).
* **Training seeds** (``seeds``; ``vhr meso evaluate --seeds N``, default 3: seeds 0..N-1): a
  trained result is a mean and a spread, not one run. The dataset (cached), the split, the
  atlas prior, ``train_mean`` and ``train_median``, every baseline fit and the best-baseline
  choice (validation) are the same for all seeds; per seed only the networks (:data:`NETWORK_METHODS`:
  ``full``, ``no_sr``, ``single``) are trained, with ``Settings.seed`` changing their init and
  data order, into ``out/seed<s>/`` (checkpointed every epoch, atomically: a rerun resumes or
  reuses them). Scores (:func:`aggregate`): the mean over seeds, with the sample standard
  deviation (ddof 1) as the spread and min/max in ``results.json``; the baselines, references
  and oracles do not depend on the training seed, so they are the same each seed (std 0). The
  key line is the means; :func:`goal_checks` tests the issue's goal ratios with the spread
  against the method (``mean + std`` of ``full`` against ``ratio x (mean - std)`` of the
  baseline). The report's figures are the first seed's.

:func:`evaluate` writes ``report.html`` (:mod:`vhr.meso.report`) and ``results.json`` with
the section of ``docs/results.md`` (:func:`vhr.io.results.write_results`); its key line is
:func:`final_line`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vhr.errors import check
from vhr.io.results import key_line, write_results
from vhr.meso import darkdeep
from vhr.meso.ceiling import ORACLES, oracle_predictions, wrinkle_maps, wrinkle_masks
from vhr.meso.dataset import Dataset, load_split, render_seconds
from vhr.meso.metrics import metrics, pool
from vhr.meso.model import load_model
from vhr.meso.report import COLUMNS, write_report
from vhr.meso.resample import resize
from vhr.meso.seeds import seed_dir, train_seeds
from vhr.meso.settings import Settings
from vhr.meso.shrink import fit_shrink, shrink_predictions, write_shrink

METHODS = ("full", "full_raw", "no_sr", "single", "dark_is_deep", "dark_is_deep_rms", "darker_is_deeper", "zero",
           "train_mean", "train_median")
# the best baseline's candidates: issue 18 names train_mean, zero and dark_is_deep; train_median is
# train_mean at its best setting for L1 (the per-texel median is the L1-optimal map without input)
BASELINES = ("train_mean", "train_median", "zero", "dark_is_deep")
NAMED_BASELINES = ("train_mean", "zero", "dark_is_deep")   # the goal's baselines as issue 18 names them
NETWORK_METHODS = ("full", "full_raw", "no_sr", "single")     # the methods that depend on the training seed
# the baselines fitted to the truth on validation also get the networks' soft threshold (vhr.meso.shrink)
SHRUNK_BASELINES = ("dark_is_deep", "darker_is_deeper")
KEYS = ("l1_mm", "l1_best_baseline_mm", "l1_pigment_mm", "l1_pigment_darkdeep_rms_mm",
        "l1_pigment_best_baseline_mm")


@dataclass(frozen=True)
class Split:
    """The identities of the three-way split (module docstring).

    Attributes
    ----------
    train_seeds: identities that train the networks, the atlas prior and ``train_mean``.
    val_seeds: identities every choice is made on.
    test_seeds: the dataset's held-out identities, scored once.
    held_out_validation: False when the dataset has one training identity and the validation
        set is that identity (``val_seeds == train_seeds``).
    """

    train_seeds: tuple[int, ...]
    val_seeds: tuple[int, ...]
    test_seeds: tuple[int, ...]
    held_out_validation: bool = True


def cost_text(timing: dict) -> str:
    """One sentence on what an evaluation cost (``info["timing_s"]``): the dataset's samples (as
    they were made, cached ones included), the networks' training per seed (a resumed seed
    costs only what was left; a reused one, the time its bundles record from the run that
    trained it, and the sentence says so), and the evaluation itself."""
    d = timing.get("dataset") or {}
    seeds = list(timing.get("seeds", {}).values())
    train = [v.get("train_full_s", 0.0) + v.get("train_single_s", 0.0) for v in seeds]
    reused = sum(bool(v.get("reused")) for v in seeds)
    parts = []
    if d.get("timed"):
        parts.append(f"the dataset's {d['samples']} samples took {d['total_s'] / 60:.1f} min to make "
                     f"({d['per_sample_s']:.0f} s each: render, texture extraction, ground truth"
                     + (f"; {d['timed']} of {d['samples']} timed" if d["timed"] < d["samples"] else "") + ")")
    if train:
        w = int(timing.get("train_workers", 1))
        extra = []
        if reused:
            extra.append(f"the networks of {reused} seed{'s' if reused > 1 else ''} reused from an earlier run, "
                         "their training time as their bundles record it")
        if w > 1 and "train_wall_s" in timing and reused < len(seeds):
            extra.append(f"{w} seeds at a time in {timing['train_wall_s'] / 60:.1f} min")
        parts.append(f"training (full + single) {np.mean(train) / 60:.1f} min per seed "
                     f"(min {min(train) / 60:.1f}, max {max(train) / 60:.1f}" + "".join("; " + e for e in extra) + ")")
    parts.append(f"the evaluation {timing.get('total_s', 0.0) / 60:.1f} min in all, the dataset aside")
    return "Cost: " + "; ".join(parts) + "."


def split_identities(ds: Dataset, validation: int | None = None) -> Split:
    """The split of ``ds``: its test identities, and the last ``validation`` of its training
    identities (default ``max(1, n // 5)`` of ``n``) held out of training for validation."""
    seeds = sorted({int(e["seed"]) for e in ds.entries("train")})
    test = tuple(sorted({int(e["seed"]) for e in ds.entries("test")}))
    check(len(seeds) >= 1 and len(test) >= 1, "split_identities()", "ds", "a dataset with training and test identities",
          (len(seeds), len(test)))
    if validation is None and len(seeds) == 1:
        return Split(tuple(seeds), tuple(seeds), test, held_out_validation=False)
    nv = max(1, len(seeds) // 5) if validation is None else int(validation)
    check(1 <= nv < len(seeds), "split_identities()", "validation", f"in [1, {len(seeds) - 1}] (the dataset has "
          f"{len(seeds)} training identities)", validation)
    return Split(tuple(seeds[:-nv]), tuple(seeds[-nv:]), test)


def _subset(ds: Dataset, seeds) -> Dataset:
    """A view of ``ds`` whose "train" split is the samples of ``seeds`` (any split)."""
    keep = set(int(s) for s in seeds)
    samples = [{**e, "split": "train"} for e in ds.manifest["samples"] if int(e["seed"]) in keep]
    return Dataset(ds.root, {**ds.manifest, "samples": samples})


def _neutral_lookup(split_d: dict) -> dict:
    """seed -> that identity's own neutral input texture, for the identities of a split that have one."""
    return {s_: x_ for s_, e_, x_ in zip(split_d["seed"], split_d["expression"], split_d["tex_in"]) if e_ == "neutral"}


def missing_neutrals(*splits: dict) -> list[int]:
    """Identities of the given splits without a neutral sample of their own: darker-is-deeper
    (seed 3.3.6) needs the identity's own neutral texture, so it is not run if any is missing."""
    return sorted({s for d in splits for s in d["seed"]} - {s for d in splits for s in _neutral_lookup(d)})


def table_rows(summary: dict) -> list[dict]:
    """The printed table: one row per method and oracle present in ``summary``."""
    return [{"method": m, **{k: summary[m][k] for k in COLUMNS}} for m in METHODS + ORACLES if m in summary]


def choose_best_baselines(val_summary: dict) -> dict[str, str]:
    """The best of :data:`BASELINES` on validation: ``{"l1": name, "l1_pigment": name, "l1_named":
    name}`` (lowest validation L1 overall and on pigment-only texels; ``l1_named``: overall, of the
    three baselines issue 18 names, :data:`NAMED_BASELINES`)."""
    cands = [m for m in BASELINES if m in val_summary]
    check(len(cands) > 0, "choose_best_baselines()", "val_summary", f"scores of {list(BASELINES)}", list(val_summary))
    named = [m for m in NAMED_BASELINES if m in val_summary] or cands
    return {"l1": min(cands, key=lambda m: val_summary[m]["l1_mm"]),
            "l1_pigment": min(cands, key=lambda m: val_summary[m]["l1_pigment_mm"]),
            "l1_named": min(named, key=lambda m: val_summary[m]["l1_mm"])}


def key_summary(summary: dict, best: dict[str, str]) -> dict[str, str]:
    """The key line's values (4 decimals, as printed): the full method's test L1 overall and on
    pigment-only texels, the RMS-matched dark-is-deep's on pigment, and the test L1 of the best
    baselines chosen on validation (``best``: :func:`choose_best_baselines`)."""
    f = summary["full"]
    return {"l1_mm": f"{f['l1_mm']:.4f}", "l1_best_baseline_mm": f"{summary[best['l1']]['l1_mm']:.4f}",
            "l1_pigment_mm": f"{f['l1_pigment_mm']:.4f}",
            "l1_pigment_darkdeep_rms_mm": f"{summary['dark_is_deep_rms']['l1_pigment_mm']:.4f}",
            "l1_pigment_best_baseline_mm": f"{summary[best['l1_pigment']]['l1_pigment_mm']:.4f}"}


def final_line(summary: dict, best: dict[str, str]) -> str:
    """The CLI's last line: ``l1_mm=.. l1_best_baseline_mm=.. l1_pigment_mm=..
    l1_pigment_darkdeep_rms_mm=.. l1_pigment_best_baseline_mm=..``."""
    return key_line(key_summary(summary, best))


def _network_choice(st: dict) -> str:
    """How the network settings of a run were chosen, for the split text."""
    if st.get("t2d_ema", 0.0) > 0 or st.get("t2d_flip_average", False) or st.get("prior_stat", "mean") != "mean":
        return ("network settings fixed in advance, but for the weight average, the mirrored-texture average and "
                "the atlas prior's statistic, chosen on the default data's validation identities (docs/meso.md)")
    return "network settings fixed in advance"


def _split_text(info: dict) -> str:
    sp = info["split"]
    val = (f"validation: identities {list(sp['val_seeds'])} ({info['val_samples']} samples"
           if sp["held_out_validation"] else
           f"validation: the training identity {list(sp['val_seeds'])} itself (the dataset has one training "
           f"identity; {info['val_samples']} samples")
    best = info["best_baseline"]
    return (f"train: identities {list(sp['train_seeds'])} ({info['train_samples']} samples: networks, atlas prior, "
            f"train_mean); {val}: dark-is-deep's high-pass size and scales, darker-is-deeper's scales, the best "
            f"baseline (L1: {best['l1']}, pigment L1: {best['l1_pigment']}); {_network_choice(info['settings'])}); "
            f"test: held-out identities {list(sp['test_seeds'])} ({info['test_samples']} samples), scored once at "
            f"the end; nothing was chosen on test")


def _predict_networks(d: dict, full, single) -> dict:
    """method -> list of (side, side) float32 predictions of the trained networks (the methods
    that depend on the training seed, :data:`NETWORK_METHODS`) for split ``d``: ``full_raw``
    without the soft threshold, the others with their bundle's (:func:`_shrunk`)."""
    raw = {m: [] for m in ("full_raw", "no_sr", "single")}
    f0, s0 = full.with_shrink(0.0), single.with_shrink(0.0)
    for x in d["tex_in"]:
        raw["full_raw"].append(f0.predict(x))
        raw["no_sr"].append(f0.predict(x, use_sr=False))
        raw["single"].append(s0.predict(x))
    return _shrunk(raw, full, single)


def _shrunk(raw: dict, full, single) -> dict:
    """The networks' predictions with the soft thresholds of ``full`` (``full``, ``no_sr``) and
    ``single`` (:mod:`vhr.meso.shrink`) from their raw ones (``full_raw``, ``no_sr``, ``single``)."""
    return {"full": shrink_predictions(raw["full_raw"], full.prior, full.shrink_mm), "full_raw": raw["full_raw"],
            "no_sr": shrink_predictions(raw["no_sr"], full.prior, full.shrink_mm),
            "single": shrink_predictions(raw["single"], single.prior, single.shrink_mm)}


def _predict_baselines(d: dict, prior: np.ndarray, dd: darkdeep.DarkIsDeepFit, dd_rms: darkdeep.DarkIsDeepFit,
                       dd2: darkdeep.DarkerIsDeeper | None, neutral: dict, mean_map: np.ndarray,
                       median_map: np.ndarray) -> dict:
    """method -> list of (side, side) float32 predictions of the baselines and references for
    split ``d``: none of them depends on the training seed (the atlas prior and ``train_mean``
    are the training set's mean, the fits use validation data and the prior only)."""
    side = d["total"].shape[1]
    preds = {m: [] for m in METHODS if m not in NETWORK_METHODS and (m != "darker_is_deeper" or dd2 is not None)}
    for i, x in enumerate(d["tex_in"]):
        preds["dark_is_deep"].append((prior + resize(darkdeep.dark_is_deep(x, dd.scale, dd.size), side)).astype(np.float32))
        preds["dark_is_deep_rms"].append(
            (prior + resize(darkdeep.dark_is_deep(x, dd_rms.scale, dd_rms.size), side)).astype(np.float32))
        if dd2 is not None:
            r = darkdeep.darker_is_deeper(x, neutral[d["seed"][i]], dd2)
            preds["darker_is_deeper"].append((prior + resize(r["total"], side)).astype(np.float32))
        preds["zero"].append(np.zeros((side, side), np.float32))
        preds["train_mean"].append(mean_map.astype(np.float32))
        preds["train_median"].append(median_map.astype(np.float32))
    return preds


def aggregate(per_seed: list[dict]) -> dict:
    """Mean and spread over training seeds of per-seed summaries (method -> pooled metrics, as
    :func:`vhr.meso.metrics.pool` gives), for the methods every seed has.

    Returns ``{"mean": method -> row, "std": method -> {column: std}, "min": ..., "max": ...,
    "seeds": n}``: ``mean`` rows carry the mean of every :data:`COLUMNS` value and the first
    seed's texel counts (the same texels every seed), so they read like one summary; ``std``
    is the sample standard deviation over seeds (ddof 1; 0 for a single seed); a method that
    does not depend on the seed has std 0 and min == max."""
    check(len(per_seed) >= 1, "aggregate()", "per_seed", "at least one per-seed summary", len(per_seed))
    methods = [m for m in per_seed[0] if all(m in s for s in per_seed[1:])]
    out = {"mean": {}, "std": {}, "min": {}, "max": {}, "seeds": len(per_seed)}
    for m in methods:
        v = {k: np.array([float(s[m][k]) for s in per_seed]) for k in COLUMNS}
        out["mean"][m] = {**{k: float(a.mean()) for k, a in v.items()},
                          **{k: per_seed[0][m][k] for k in ("texels", "pigment_texels", "wrinkle_texels")
                             if k in per_seed[0][m]}}
        out["std"][m] = {k: float(a.std(ddof=1)) if a.size > 1 else 0.0 for k, a in v.items()}
        out["min"][m] = {k: float(a.min()) for k, a in v.items()}
        out["max"][m] = {k: float(a.max()) for k, a in v.items()}
    return out


# the goals on test: (name, method column, baseline, baseline column, ratio); "best" is
# the best baseline chosen on validation for that column
GOALS = (("l1 <= 0.5 x best baseline", "l1_mm", "best:l1", "l1_mm", 0.5),
         ("pigment l1 <= 0.33 x dark_is_deep_rms", "l1_pigment_mm", "dark_is_deep_rms", "l1_pigment_mm", 0.33),
         ("pigment l1 <= 0.6 x best baseline", "l1_pigment_mm", "best:l1_pigment", "l1_pigment_mm", 0.6),
         ("l1 <= 0.5 x best of train_mean, zero, dark_is_deep", "l1_mm", "best:l1_named", "l1_mm", 0.5))


def goal_checks(agg: dict, best: dict[str, str], method: str = "full") -> list[dict]:
    """The issue's goal ratios (:data:`GOALS`) on the seed aggregate :func:`aggregate`, taking the
    spread against the method: it beats a goal when ``mean + std`` of ``method`` is at most
    ``ratio x (mean - std)`` of the baseline. Each row: ``goal``, ``baseline``, ``method_hi``
    (mean + std), ``baseline_lo`` (mean - std), ``ratio`` (of the means), ``target``, ``beats``."""
    rows = []
    for goal, col, base, bcol, target in GOALS:
        b = best[base.split(":", 1)[1]] if base.startswith("best:") else base
        hi = agg["mean"][method][col] + agg["std"][method][col]
        lo = agg["mean"][b][bcol] - agg["std"][b][bcol]
        ratio = agg["mean"][method][col] / agg["mean"][b][bcol] if agg["mean"][b][bcol] > 0 else float("inf")
        rows.append({"goal": goal, "baseline": b, "method_hi": hi, "baseline_lo": lo, "ratio": ratio,
                     "target": target, "beats": bool(hi <= target * lo)})
    return rows


def beats_line(checks: list[dict]) -> str:
    """One printed line of :func:`goal_checks`."""
    return "beats (full mean+std vs baseline mean-std): " + "; ".join(
        f"{c['goal']} ({c['baseline']}): {c['method_hi']:.4f} vs {c['target']} x {c['baseline_lo']:.4f} "
        f"(ratio of means {c['ratio']:.3f}) {'yes' if c['beats'] else 'NO'}" for c in checks)


def seed_line(seed: int, summary: dict, best: dict[str, str]) -> str:
    """The per-seed line printed before the key line: ``seed=<s>`` and the key line's values
    of that seed's networks (the baselines are the same every seed)."""
    return f"seed={seed} " + final_line(summary, best)


def table_rows_spread(agg: dict, seed_dependent=NETWORK_METHODS) -> list[dict]:
    """The results table over seeds: per method and column ``mean +- std`` (std over the
    ``agg['seeds']`` training seeds, ddof 1) for the methods that depend on the training seed,
    the single value for those that do not (the same every seed)."""
    rows = []
    for m in METHODS + ORACLES:
        if m not in agg["mean"]:
            continue
        dep = m in seed_dependent
        rows.append({"method": m, "seeds": agg["seeds"] if dep else "same each seed",
                     **{k: (f"{agg['mean'][m][k]:.4f} ± {agg['std'][m][k]:.4f}" if dep else
                            f"{agg['mean'][m][k]:.4f}") for k in COLUMNS}})
    return rows


def evaluate(ds: Dataset, out, st: Settings, show_progress: bool = True, *, name: str = "meso",
             command: str = "vhr meso evaluate", validation: int | None = None, seeds=None,
             workers: int = 1) -> dict:
    """Train on the training identities, choose on the validation ones, score once on the test
    ones (:func:`split_identities`; ``validation``: its identity count); writes
    ``out/report.html`` and ``out/results.json`` with the section ``name`` of
    ``docs/results.md`` (``command``: the command line that reproduces it).

    ``seeds``: the training seeds (default ``(st.seed,)``): the split, the atlas prior, the
    baselines and every choice on validation are the same for all of them; per seed the networks
    are trained (``Settings.seed``: network init and data order) into ``out/seed<s>/`` (resumable:
    a rerun continues or reuses them) and scored; scores are the mean over seeds with the
    sample std as spread (:func:`aggregate`). ``workers``: seeds trained at a time, each in its
    own process (:func:`vhr.meso.seeds.train_seeds`; the scores do not depend on it).

    Returns ``summary`` (method -> pooled test metrics, the mean over seeds), ``spread``
    (:func:`aggregate` of the per-seed test summaries), ``per_seed`` (seed -> test summary),
    ``validation`` (the validation means, oracles aside), ``best`` (:func:`choose_best_baselines`),
    ``goals`` (:func:`goal_checks`), ``info`` (data, split, fits, timings) and ``record`` (what
    :func:`vhr.io.results.write_results` wrote)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = (st.seed,) if seeds is None else tuple(int(s) for s in seeds)
    check(len(seeds) >= 1 and len(set(seeds)) == len(seeds), "evaluate()", "seeds",
          "one or more distinct training seeds", seeds)
    t0 = time.perf_counter()
    sp = split_identities(ds, validation)
    train_d = load_split(_subset(ds, sp.train_seeds), "train", st.scale)
    val_d = (train_d if not sp.held_out_validation else
             load_split(_subset(ds, sp.val_seeds), "train", st.scale, window=train_d["window"]))
    test_d = load_split(ds, "test", st.scale, window=train_d["window"])
    t = time.perf_counter()
    wrinkles_test = wrinkle_maps(test_d)
    for d, w in ((val_d, wrinkle_maps(val_d)), (test_d, wrinkles_test)):
        if w is not None:                              # scores on wrinkle and flat texels (l1_wrinkle_mm, l1_flat_mm)
            d["wrinkle"] = wrinkle_masks(d, w)
    wrinkle_s = time.perf_counter() - t
    side = train_d["total"].shape[1]
    check(side % st.scale == 0 and (side // st.scale) % 16 == 0, "evaluate()", "res",
          f"a resolution whose face window / scale is a multiple of 16 (window {side}, scale {st.scale})", ds.res)
    tm = train_d["mm_per_texel"]
    ares = ds.res
    timing = {"seeds": {}, "wrinkle_maps_s": wrinkle_s}
    mean_map = train_d["total"].mean(0)
    median_map = np.median(train_d["total"], axis=0)
    per_seed_test, per_seed_val = {}, {}
    shrink_fits: dict = {}                             # seed -> the soft thresholds fitted on validation
    first = None                                       # the first seed's test predictions: the report's figures
    base = None
    trained = train_seeds(train_d, out, st, seeds, workers, show_progress)
    timing["train_wall_s"], timing["train_workers"] = trained.wall_s, trained.workers
    for s in seeds:
        sd = seed_dir(out, s)
        tt = dict(trained.per_seed[s])
        full = load_model(sd / "model.pt")
        single = load_model(sd / "model_single.pt")
        if base is None:
            # the baselines: fitted on validation, on top of the networks' atlas prior (the training
            # mean or median, low-passed: the same for every seed), so fitted once
            prior = full.prior.astype(np.float64)
            t = time.perf_counter()
            dd = darkdeep.fit_dark_is_deep(val_d, prior=prior)
            dd_rms = darkdeep.fit_dark_is_deep_rms(val_d, dd.size, prior=prior)
            neutral_val, neutral_test = _neutral_lookup(val_d), _neutral_lookup(test_d)
            missing = missing_neutrals(val_d, test_d)
            dd2 = (None if missing else
                   darkdeep.fit_darker_is_deeper(val_d, neutral_val.__getitem__, dd.size, prior=prior))
            timing["fit_baselines_s"] = time.perf_counter() - t
            t = time.perf_counter()
            bval = _predict_baselines(val_d, prior, dd, dd_rms, dd2, neutral_val, mean_map, median_map)
            # the fitted baselines get the networks' soft threshold too, fitted on validation the same way
            base_shrink = {m: fit_shrink(bval[m], prior, val_d) for m in SHRUNK_BASELINES if m in bval}
            for m, f in base_shrink.items():
                bval[m] = shrink_predictions(bval[m], prior, f.tau_mm)
            bval_summary = {m: pool([metrics(p, val_d, i, ares, tm) for i, p in enumerate(ps)])
                            for m, ps in bval.items()}
            del bval
            best = choose_best_baselines(bval_summary)   # baselines only: the same every seed
            btest = _predict_baselines(test_d, prior, dd, dd_rms, dd2, neutral_test, mean_map, median_map)
            for m, f in base_shrink.items():
                btest[m] = shrink_predictions(btest[m], prior, f.tau_mm)
            oracles = oracle_predictions(test_d, st.scale, wrinkles_test)
            if oracles is not None:
                btest.update(oracles)
            bper = {m: [metrics(p, test_d, i, ares, tm) for i, p in enumerate(ps)] for m, ps in btest.items()}
            btest_summary = {m: pool(rows) for m, rows in bper.items()}
            timing["baselines_predict_s"] = time.perf_counter() - t
            base = True
        else:
            check(np.allclose(full.prior, prior, atol=1e-6), "evaluate()", "seeds",
                  "models whose atlas prior is the same for every seed (the training mean or median)", s)
        t = time.perf_counter()
        # the soft thresholds of the networks' residual, fitted on validation (vhr.meso.shrink) and kept in the bundles
        full, single = full.with_shrink(0.0), single.with_shrink(0.0)
        nval = _predict_networks(val_d, full, single)
        fits = {"full": fit_shrink(nval["full_raw"], full.prior, val_d),
                "single": fit_shrink(nval["single"], single.prior, val_d)}
        full, single = full.with_shrink(fits["full"].tau_mm), single.with_shrink(fits["single"].tau_mm)
        write_shrink(sd / "model.pt", fits["full"].tau_mm)
        write_shrink(sd / "model_single.pt", fits["single"].tau_mm)
        shrink_fits[str(s)] = {m: f.summary() for m, f in fits.items()}
        nval = _shrunk(nval, full, single)
        per_seed_val[s] = {**{m: pool([metrics(p, val_d, i, ares, tm) for i, p in enumerate(ps)])
                              for m, ps in nval.items()}, **bval_summary}
        del nval
        ntest = _predict_networks(test_d, full, single)
        nper = {m: [metrics(p, test_d, i, ares, tm) for i, p in enumerate(ps)] for m, ps in ntest.items()}
        per_seed_test[s] = {**{m: pool(rows) for m, rows in nper.items()}, **btest_summary}
        tt["predict_s"] = time.perf_counter() - t
        timing["seeds"][str(s)] = tt
        if first is None:
            first = (ntest, nper)
        del ntest, nper, full, single
    agg = aggregate([per_seed_test[s] for s in seeds])
    vagg = aggregate([per_seed_val[s] for s in seeds])
    summary = {m: agg["mean"][m] for m in METHODS + ORACLES if m in agg["mean"]}
    val_summary = {m: vagg["mean"][m] for m in METHODS if m in vagg["mean"]}
    goals = goal_checks(agg, best)
    preds = {**first[0], **btest}
    per = {**first[1], **bper}
    info = {"dataset": str(ds.root), "atlas_res": ares, "window": list(train_d["window"]), "input_size":
            test_d["tex_in"].shape[1], "output_size": side, "scale": st.scale, "mm_per_texel": tm,
            "split": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(sp).items()},
            "train_samples": len(train_d["name"]), "val_samples": len(val_d["name"]),
            "test_samples": len(test_d["name"]), "train_seeds": list(sp.train_seeds),
            "val_seeds": list(sp.val_seeds), "test_seeds": list(sp.test_seeds),
            "training_seeds": list(seeds), "figures_seed": seeds[0],
            "seed_dependent": list(NETWORK_METHODS),
            "spread": "mean and sample std (ddof 1) over the training seeds; min and max in 'spread'",
            "best_baseline": best, "validation": val_summary,
            "dark_is_deep": {**asdict(dd), "fitted_on": "validation", "prior": "atlas prior"},
            "dark_is_deep_rms": {**asdict(dd_rms), "fitted_on": "validation", "prior": "atlas prior"},
            "darker_is_deeper": ({**asdict(dd2), "fitted_on": "validation", "prior": "atlas prior",
                                  "neutral": "the identity's own neutral texture"} if dd2 is not None else
                                 {"not_run": f"identities {missing} have no neutral texture of their own"}),
            "shrink": {**shrink_fits, "fitted_on": "validation", "no_sr": "the full bundle's threshold",
                       "baselines": {m: f.summary() for m, f in base_shrink.items()}},
            "goals": goals, "settings": asdict(st)}
    info["timing_s"] = {**timing, "total_s": time.perf_counter() - t0, "dataset": render_seconds(ds)}
    write_report(out, test_d, preds, per, summary, info, spread=agg, per_seed=per_seed_test)
    info["timing_s"]["total_s"] = time.perf_counter() - t0
    config = {"atlas_res": ares, "window": list(train_d["window"]), "input_size": info["input_size"],
              "output_size": side, **{k: v for k, v in asdict(st).items() if k != "seed"},
              "training_seeds": ",".join(str(s) for s in seeds)}
    n = len(seeds)
    record = write_results(name, out, command=command, split=_split_text(info),
                           table=table_rows_spread(agg), summary=key_summary(summary, best), config=config,
                           seconds=info["timing_s"]["total_s"],
                           notes=(f"Test identities; {n} training seed{'s' if n > 1 else ''} "
                                  f"({', '.join(map(str, seeds))}): the networks ({', '.join(NETWORK_METHODS)}) are "
                                  f"mean ± sample std over the seeds (ddof 1"
                                  f"{'; one seed: std 0' if n == 1 else ''}), and the key line is the mean; the "
                                  "baselines, references and oracles do not depend on the training seed (the "
                                  f"atlas prior is the training {info['settings'].get('prior_stat', 'mean')}, train_mean and train_median are "
                                  "the training mean and median, the dark-is-deep fits use "
                                  "validation data and the prior only) and are the same each seed. Best baseline "
                                  f"chosen on validation: {best['l1']} (L1), {best['l1_pigment']} (pigment L1); "
                                  "every baseline but zero, train_mean and train_median adds the networks' atlas prior; "
                                  "full, no_sr, single, dark_is_deep and darker_is_deeper are soft-thresholded towards "
                                  "it at a threshold fitted on validation (info.shrink in results.json). "
                                  + beats_line(goals) + ". " + cost_text(info["timing_s"]) + " Report with error maps (seed "
                                  f"{seeds[0]}), pigment close-ups and raking-light reliefs: report.html beside "
                                  "results.json."),
                           extra={"info": info, "methods": summary, "spread": agg,
                                  "per_seed": {str(s): v for s, v in per_seed_test.items()},
                                  "per_seed_validation": {str(s): v for s, v in per_seed_val.items()}})
    return {"summary": summary, "spread": agg, "per_seed": per_seed_test, "validation": val_summary, "best": best,
            "goals": goals, "info": info, "record": record}


__all__ = ["BASELINES", "GOALS", "KEYS", "METHODS", "NAMED_BASELINES", "NETWORK_METHODS", "SHRUNK_BASELINES", "Split", "aggregate", "beats_line",
           "choose_best_baselines", "cost_text", "evaluate", "final_line", "goal_checks", "key_summary", "missing_neutrals",
           "seed_line", "split_identities", "table_rows", "table_rows_spread"]
