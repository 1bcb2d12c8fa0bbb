"""End-to-end evaluation of chapter 5 on the simulated capture (``vhr relight evaluate``).

Steps: build (or load from the cache) the data set (:mod:`vhr.relight.capture`); fit the
camcorder's dual gamma on the exemplars (:mod:`vhr.relight.calibration`); train the U-Net
with the semi-supervised schedule (:mod:`vhr.relight.variants`) for the full method and
two ablations (supervised only: no video epochs; no dual gamma: a single gamma 2.2), with
``cfg.seeds`` training seeds each; score them and two baselines
(:mod:`vhr.relight.baselines`; the SH baseline is relit with the order-2 SH projection of
the same 41-condition lighting the ground truth is relit with, in the form its choose
frames score best, :data:`SH_FORMS`) against the held-out
ground truth (:mod:`vhr.relight.scoring`: masked PSNR / SSIM with the exact alpha mask,
and a feature distance with EfficientNet-Lite0 layers that no loss uses, on the first HDRI).

The protocol (:func:`vhr.relight.config.split_frames`): the exemplars train (labelled);
the video's ``transductive`` frames are seen unlabelled by the video epochs; the
``choose`` frames are never trained on and choose, with their held-out OLAT sets, every
setting: each variant's Adam learning rate from ``cfg.lrs`` (with the first seed; the mean
relit PSNR of the choose frames under the three HDRIs at the best checkpoint) and, for
every seed, the checkpoint (evaluated every ``cfg.select_period`` epochs). The scored
frames are read once, after every choice: the ``transductive`` and the ``inductive``
frames (never seen), reported apart and pooled (every scored frame weighted alike). Every
score is the mean over the seeds, with the sample standard deviation (ddof 1) and the
min / max; the baselines have no training seed (a spread of 0). "Beats" means the full
method's mean minus its standard deviation exceeds the baseline's mean.

Units: see :mod:`vhr.relight.capture` (normalized OLATs; the relit ground truth is the
held-out OLAT set relit with the HDRI's per-condition weights, scaled once per HDRI so
the exemplars' 99.5th foreground percentile is 0.7; relit images are clipped to [0, 1]).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.io.results import provenance
from vhr.relight import baselines as bl
from vhr.relight import require_torch
from vhr.relight.calibration import fit_calibration, linearize_frames
from vhr.relight.capture import build_dataset
from vhr.relight.config import EvalConfig, cache_root, split_frames
from vhr.relight.dataset import load_dataset, load_heldout
from vhr.relight.metrics import psnr_images
from vhr.relight.scoring import EVAL_FEATURE_LAYERS, frame_scores, hdri_weights, relit, summarize
from vhr.stage.presets import load_stage

torch = require_torch()

from vhr.relight.infer import predict_olat  # noqa: E402
from vhr.relight.variants import CLOCK, VARIANTS, selection_of, train_variant  # noqa: E402

__all__ = ["evaluate", "beats", "METHODS", "SCORED", "BASELINES", "SH_FORMS", "all_baselines", "baseline_olat_relit"]

METHODS = ("full", "supervised-only", "no-dual-gamma", "nearest+flow", "sh-lambert")


SCORED = ("transductive", "inductive", "pooled")
BASELINES = ("nearest+flow", "sh-lambert")
# the SH baseline's two ways to relight a frame under the 41-condition lighting: the SH
# projection of the conditions' summed lighting (each condition's LEDs projected), or its
# OLAT set (each condition a point light at its direction) relit like the network's;
# the choose frames pick one, as they pick the network's settings
SH_FORMS = ("projection", "olat")
STATS = ("olat_psnr", "olat_ssim", "relit_psnr", "relit_ssim", "feat")


def _split_means(fs: dict, idx: dict) -> dict:
    """Per-split means of per-frame scores: {split: {stat: value, "relit_psnr_by_hdri": {h: v}}}."""
    out = {}
    for split, pos in idx.items():
        pos = np.asarray(pos, int)
        r = {"olat_psnr": float(fs["olat_psnr"][pos].mean()), "olat_ssim": float(fs["olat_ssim"][pos].mean()),
             "relit_psnr": float(np.mean([fs["relit_psnr"][h][pos].mean() for h in fs["relit_psnr"]])),
             "relit_ssim": float(np.mean([np.nanmean(fs["relit_ssim"][h][pos]) for h in fs["relit_ssim"]])),
             "relit_psnr_by_hdri": {h: float(v[pos].mean()) for h, v in fs["relit_psnr"].items()}}
        r["feat"] = float(fs["feat"][pos].mean()) if "feat" in fs else float("nan")
        out[split] = r
    return out


def _aggregate(per_seed: list[dict]) -> dict:
    """{split: {stat: summarize(values over seeds)}} from a list of :func:`_split_means`."""
    out = {}
    for split in per_seed[0]:
        r = {k: summarize([p[split][k] for p in per_seed]) for k in STATS}
        r["relit_psnr_by_hdri"] = {h: summarize([p[split]["relit_psnr_by_hdri"][h] for p in per_seed])
                                   for h in per_seed[0][split]["relit_psnr_by_hdri"]}
        out[split] = r
    return out


def beats(rows: dict, method: str = "full", baselines=BASELINES) -> dict:
    """{split: {baseline: {"margin", "margin_low", "beats"}}}: the relit PSNR margin of
    ``method`` over each baseline (means), and the margin of its mean minus its standard
    deviation over the baseline's mean plus its standard deviation; beats if that is > 0."""
    out = {}
    for split in rows[method]:
        m = rows[method][split]["relit_psnr"]
        out[split] = {}
        for b in baselines:
            r = rows[b][split]["relit_psnr"]
            low = (m["mean"] - m["std"]) - (r["mean"] + r["std"])
            out[split][b] = {"margin": m["mean"] - r["mean"], "margin_low": low, "beats": bool(low > 0)}
    return out


def evaluate(cfg: EvalConfig, root=None, show_progress: bool = True, log_fn=print) -> dict:
    """Run the whole evaluation; return a dict of results (see :func:`vhr.relight.report.format_report`).

    ``"examples"`` (arrays, for the HTML page; not JSON): the first transductive and the first
    inductive scored frame relit under the first HDRI by the ground truth, ``full`` (first
    seed) and the baselines, ``{"frames", "splits", "hdri", "alpha" (F, H, W), "input"
    (F, H, W, 3) encoded, "images": {name: (F, H, W, 3) linear}}``. ``choice[variant]["curves"]``:
    every seed's checkpoint evaluations on the choose frames."""
    t0 = time.perf_counter()
    wall0 = time.time()
    started = provenance().date       # runs' ledger entries from before this are reused work
    times = {}
    root = Path(root) if root is not None else cache_root()
    path = build_dataset(cfg.data, root, show_progress=show_progress)
    ds = load_dataset(path)
    times["data"] = time.perf_counter() - t0
    log_fn(f"data set: {path} ({ds.n_exemplars} exemplars, {ds.n_frames} frames, {ds.size[0]}x{ds.size[1]}, "
           f"rendered in {ds.manifest['seconds']} s; this run {times['data']:.1f} s)")
    iou = ds.manifest["grabcut_iou"]
    log_fn(f"GrabCut vs exact alpha: mean IoU {iou['mean']:.4f} (exemplars {np.mean(iou['exemplars']):.4f}, "
           f"video {np.mean(iou['video']):.4f})")

    t1 = time.perf_counter()
    cal = fit_calibration(ds, "dual")
    cal1 = fit_calibration(ds, "single")
    hid = ds.manifest["hidden"]
    e1, e2 = (cal.g1 - hid["g1"]) / hid["g1"], (cal.g2 - hid["g2"]) / hid["g2"]
    log_fn(f"dual gamma: fitted g1={cal.g1:.4f} g2={cal.g2:.4f} (true {hid['g1']}, {hid['g2']}: "
           f"errors {100 * e1:+.2f} %, {100 * e2:+.2f} %), scale {cal.scale:.4f}, rms {cal.rms:.4f}; "
           f"single gamma 2.2: scale {cal1.scale:.4f}, rms {cal1.rms:.4f}")
    times["calibration"] = time.perf_counter() - t1

    parts = split_frames(cfg)
    tr, ch, ind = parts["transductive"], parts["choose"], parts["inductive"]
    log_fn(f"frames: transductive {_span(tr)} (seen unlabelled), choose {_span(ch)} (settings), "
           f"inductive {_span(ind)} (never seen)")
    check(len(ch) > 0 or (len(cfg.lr_grid) == 1), "evaluate()", "cfg.lrs",
          "a single learning rate when there are no choose frames (nothing to choose on)", cfg.lrs)
    alpha = ds.video_alpha > 0.5
    ws, _ = hdri_weights(ds, cfg.hdris)
    cal_of = {"full": cal, "supervised-only": cal, "no-dual-gamma": cal1}
    lin = {id(cal): linearize_frames(ds.video_encoded, cal), id(cal1): linearize_frames(ds.video_encoded, cal1)}

    # the choose frames' ground truth: read for the choices only
    gt_ch = load_heldout(path, ch) if ch else None
    gt_ch_relit = {h: np.clip(relit(gt_ch, ws[h]), 0, 1) for h in cfg.hdris} if ch else None
    key = f"choose={ch} hdris={list(cfg.hdris)} relit-psnr"

    def choose_psnr(olat=None, rel=None) -> float:
        """Mean relit PSNR of the choose frames under the HDRIs (what is chosen on), of an OLAT
        set relit with the HDRIs' weights or of relit images ``rel`` ({hdri: (F, H, W, 3)})."""
        rel = rel if rel is not None else {h: relit(olat, ws[h]) for h in cfg.hdris}
        return float(np.mean([psnr_images(np.clip(rel[h], 0, 1), gt_ch_relit[h], alpha[ch]).mean()
                              for h in cfg.hdris]))

    def selector(c):
        if not ch:
            return None
        x, m = lin[id(c)][ch], ds.video_grabcut[ch]
        return lambda model: choose_psnr(predict_olat(model, x, m))

    seeds = [cfg.seed + k for k in range(cfg.seeds)]
    models, choice, run_dirs = {}, {}, []
    t1 = time.perf_counter()
    for variant in VARIANTS:
        c = cal_of[variant]
        tried = {}
        for lr in cfg.lr_grid:          # the learning rate: the first seed, best checkpoint on the choose frames
            t2 = time.perf_counter()
            m, ck = train_variant(ds, c, cfg, variant, show_progress=show_progress, lr=lr, seed=seeds[0],
                                  video_frames=tr, selector=selector(c), select_key=key)
            run_dirs.append(ck)
            sel = selection_of(ck) if ch else None
            tried[lr] = (m, sel)
            log_fn(f"trained {variant} lr {lr:g} seed {seeds[0]} in {time.perf_counter() - t2:.1f} s"
                   + (f": choose relit PSNR {sel['best_score']:.2f} at epoch {sel['best_epoch']}" if sel else ""))
        lr_best = max(tried, key=lambda v: tried[v][1]["best_score"]) if ch else cfg.lr_grid[0]
        choice[variant] = {"lr": lr_best, "lr_scores": {f"{v:g}": (tried[v][1]["best_score"] if ch else None)
                                                         for v in tried}, "epochs": {}, "scores": {}}
        models[(variant, seeds[0])] = tried[lr_best][0]
        if ch:
            choice[variant]["epochs"][seeds[0]] = tried[lr_best][1]["best_epoch"]
            choice[variant]["scores"][seeds[0]] = tried[lr_best][1]["best_score"]
            choice[variant]["curves"] = {seeds[0]: _curve(tried[lr_best][1])}
        for s in seeds[1:]:
            t2 = time.perf_counter()
            m, ck = train_variant(ds, c, cfg, variant, show_progress=show_progress, lr=lr_best, seed=s,
                                  video_frames=tr, selector=selector(c), select_key=key)
            run_dirs.append(ck)
            models[(variant, s)] = m
            sel = selection_of(ck) if ch else None
            if sel:
                choice[variant]["epochs"][s], choice[variant]["scores"][s] = sel["best_epoch"], sel["best_score"]
                choice[variant]["curves"][s] = _curve(sel)
            log_fn(f"trained {variant} lr {lr_best:g} seed {s} in {time.perf_counter() - t2:.1f} s"
                   + (f": choose relit PSNR {sel['best_score']:.2f} at epoch {sel['best_epoch']}" if sel else ""))
        log_fn(f"{variant}: lr {lr_best:g} chosen on the choose frames (" + ", ".join(
            f"{k}: {v:.2f}" for k, v in choice[variant]["lr_scores"].items() if v is not None) + ")")
    times["train"] = time.perf_counter() - t1
    reused = reused_work(path, run_dirs, started, wall0)
    # the SH baseline's form, chosen on the choose frames like the network's settings
    sh_scores, choose_base = {}, {}
    if ch:                          # nearest+flow once, the SH baseline in every form
        b, _ = all_baselines(ds, cal, lin[id(cal)], ch, ws)
        sh_scores = {form: choose_psnr(rel=b["sh-lambert"][form][1]) for form in SH_FORMS}
        choose_base["nearest+flow"] = choose_psnr(rel=b["nearest+flow"][1])
    sh_form = max(sh_scores, key=sh_scores.get) if sh_scores else SH_FORMS[0]
    if sh_scores:
        choose_base["sh-lambert"] = sh_scores[sh_form]

    # scoring: the scored frames' ground truth is read only now, after every choice
    t1 = time.perf_counter()
    sc = tr + ind
    idx = {"transductive": list(range(len(tr))), "inductive": list(range(len(tr), len(sc))),
           "pooled": list(range(len(sc)))}
    idx = {k: v for k, v in idx.items() if v}
    gt = load_heldout(path, sc)
    a_sc, gc_sc = alpha[sc], ds.video_grabcut[sc]
    gt_relit = {h: np.clip(relit(gt, ws[h]), 0, 1) for h in cfg.hdris}
    h0 = cfg.hdris[0]
    per = {}
    first = {k: idx[k][0] for k in ("transductive", "inductive") if k in idx}   # split -> position in sc
    shown = list(first.values())
    examples = {"frames": [sc[i] for i in shown], "splits": list(first), "hdri": h0,
                "alpha": a_sc[shown], "input": ds.video_encoded[sc][shown],
                "images": {"ground truth": gt_relit[h0][shown]}}   # (F, H, W, 3) each
    for (variant, s_), m in models.items():
        p = predict_olat(m, lin[id(cal_of[variant])][sc], gc_sc)
        rel = {h: relit(p, ws[h]) for h in cfg.hdris}
        fs = frame_scores(p, gt, rel, gt_relit, a_sc, feat_hdri=h0)
        per.setdefault(variant, []).append(_split_means(fs, idx))
        if variant == "full" and s_ == seeds[0]:
            examples["images"][f"full (seed {s_})"] = rel[h0][shown]
    # baselines (no training seed)
    base, picks = baseline_olat_relit(ds, cal, lin[id(cal)], sc, ws, sh_form=sh_form)
    for name, (olat_b, rel_b) in base.items():
        fs = frame_scores(olat_b, gt, rel_b, gt_relit, a_sc, feat_hdri=h0)
        per[name] = [_split_means(fs, idx)]
        examples["images"][name] = rel_b[h0][shown]
    rows = {name: _aggregate(per[name]) for name in METHODS}
    times["metrics"] = time.perf_counter() - t1
    times["total"] = time.perf_counter() - t0
    return {"rows": rows, "beats": beats(rows), "choice": choice, "seeds": seeds,
            "frames": {"transductive": tr, "choose": ch, "inductive": ind},
            "calibration": cal.to_dict(), "calibration_single": cal1.to_dict(),
            "hidden": {"g1": hid["g1"], "g2": hid["g2"]}, "gamma_errors": [e1, e2], "grabcut_iou": iou["mean"],
            "nearest_picks": {str(f): k for f, k in zip(sc, picks)}, "times": times, "dataset": str(path),
            "config": asdict(cfg), "torch_threads": torch.get_num_threads(),
            "feature_layers": list(EVAL_FEATURE_LAYERS), "choose_baselines": choose_base, "examples": examples,
            "sh_form": {"form": sh_form, "choose_scores": sh_scores}, "reused": reused}


def reused_work(dataset, run_dirs, started: str, wall0: float) -> dict:
    """The cached work an evaluation that started at ``started`` (UTC ISO 8601, as
    :func:`vhr.io.results.provenance` dates it; ``wall0``: the same instant as ``time.time()``)
    stands on, as each part timed itself when it was done: ``{"data set": seconds}`` when
    ``dataset``'s manifest was written before, ``{"training, N runs": seconds}`` from the
    runs' ledgers (:data:`vhr.relight.variants.CLOCK`; the entries before ``started``), and
    ``{"training, n runs from before the ledgers": None}`` for cached runs trained before runs
    kept a ledger (seconds unknown)."""
    from vhr.io.run_clock import read_ledger

    out: dict = {}
    man = Path(dataset) / "manifest.json"
    if man.is_file() and man.stat().st_mtime < wall0:
        out["data set"] = float(json.loads(man.read_text()).get("seconds", 0.0))
    secs, n, untimed = 0.0, 0, 0
    for d in dict.fromkeys(Path(r) for r in run_dirs if r is not None):
        before = [e.seconds for e in read_ledger(d / CLOCK) if e.started < started]
        if before:
            secs, n = secs + sum(before), n + 1
        elif not (d / CLOCK).is_file():
            untimed += 1
    if n:
        out[f"training, {n} run{'s' if n != 1 else ''}"] = secs
    if untimed:
        out[f"training, {untimed} run{'s' if untimed != 1 else ''} from before the ledgers"] = None
    return out


def baseline_olat_relit(ds, cal, lin_video: np.ndarray, frames: list, ws: dict, sh_form: str = "projection"):
    """The two baselines on video ``frames``: ``({"nearest+flow": (olat, {hdri: relit}),
    "sh-lambert": (olat, {hdri: relit})}, nearest picks)``; olat (F, C, H, W, 3).

    nearest+flow: the nearest exemplar's OLAT set warped by optical flow. sh-lambert: the
    frame's albedo under exact normals and 2nd-order SH of the probe, relit under the
    41-condition lighting the ground truth uses (in the normalized units), by
    ``sh_form`` (:data:`SH_FORMS`): ``"projection"``, the SH projection of that lighting
    (each condition's LEDs); ``"olat"``, its OLAT set (each condition a point light)
    relit with the HDRI's weights. :func:`all_baselines` gives every form at once."""
    check(sh_form in SH_FORMS, "baseline_olat_relit()", "sh_form", f"one of {SH_FORMS}", sh_form)
    out, picks = all_baselines(ds, cal, lin_video, frames, ws, sh_forms=(sh_form,))
    return {"nearest+flow": out["nearest+flow"], "sh-lambert": out["sh-lambert"][sh_form]}, picks


def all_baselines(ds, cal, lin_video: np.ndarray, frames: list, ws: dict, sh_forms: Sequence[str] = SH_FORMS):
    """:func:`baseline_olat_relit` with nearest+flow computed once and sh-lambert in each of
    ``sh_forms``: ``({"nearest+flow": (olat, {hdri: relit}), "sh-lambert": {form: (olat,
    {hdri: relit})}}, nearest picks)``."""
    forms = tuple(sh_forms)
    for f in forms:
        check(f in SH_FORMS, "all_baselines()", "sh_forms", f"a sequence of {SH_FORMS}", forms)
    x, gc = lin_video[frames], ds.video_grabcut[frames]
    ex_lin = linearize_frames(ds.exemplar_encoded, cal)
    near, picks = [], []
    for t in range(len(frames)):
        o, k = bl.nearest_olat(x[t], gc[t], ex_lin, ds.exemplar_grabcut, ds.exemplar_olat)
        near.append(o)
        picks.append(int(k))
    near = np.stack(near)
    a = float(np.median(ds.interview_weights * ds.condition_power[:, None] / np.maximum(ds.probe_weights, 1e-30)))
    src = a * bl.sh_project_latlong(ds.probe_latlong)
    nrm = ds.video_normals[frames]
    sh_olat = np.stack([bl.sh_olat(x[t], nrm[t], src, ds.condition_dirs,
                                   ds.condition_power[:, None] * np.ones((1, 3))) for t in range(len(frames))])
    sh = {}
    if "olat" in forms:
        sh["olat"] = (sh_olat, {h: relit(sh_olat, w) for h, w in ws.items()})
    if "projection" in forms:
        cond_sh = bl.condition_sh(load_stage(ds.manifest["config"]["stage"]))
        sh_rel = {}
        for h, w in ws.items():
            dst = bl.sh_project_conditions(cond_sh, w, ds.condition_power)
            sh_rel[h] = np.stack([bl.sh_relight(x[t], nrm[t], src, dst) for t in range(len(frames))])
        sh["projection"] = (sh_olat, sh_rel)
    return {"nearest+flow": (near, {h: relit(near, w) for h, w in ws.items()}),
            "sh-lambert": {f: sh[f] for f in forms}}, picks


def _curve(sel: dict) -> dict:
    """A run's checkpoint evaluations on the choose frames: {"epochs": [...], "scores": [...]}."""
    return {"epochs": [int(e) for e in sel["epochs"]], "scores": [float(v) for v in sel["scores"]]}



def _span(idx) -> str:
    return f"{idx[0]}-{idx[-1]}" if idx else "none"
