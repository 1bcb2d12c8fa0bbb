"""End-to-end evaluation of chapter 5 on the simulated capture (``vhr relight evaluate``).

Steps: build (or load from the cache) the data set (:mod:`vhr.relight.capture`); fit the
camcorder's dual gamma on the exemplars (:mod:`vhr.relight.calibration`); train the U-Net
with the semi-supervised schedule (:mod:`vhr.relight.variants`); predict the OLAT sets of
the video frames and score them against the held-out ground truth, and the frames relit
under three HDRIs (:mod:`vhr.relight.scoring`: masked PSNR / SSIM with the exact alpha
mask, + the feature distance of the relit frames), for the full method, two ablations
(supervised only: no video epochs; no dual gamma: a single gamma 2.2) and two baselines
(:mod:`vhr.relight.baselines`; the SH baseline is relit with the order-2 SH projection of
the same 41-condition lighting the ground truth is relit with, so it is not charged for
the HDRI's detail that the stage's conditions cannot reproduce). The report and the results record:
:mod:`vhr.relight.report`.

Units: see :mod:`vhr.relight.capture` (normalized OLATs; the relit ground truth is the
held-out OLAT set relit with the HDRI's per-condition weights, scaled once per HDRI so
the exemplars' 99.5th foreground percentile is 0.7; relit images are clipped to [0, 1]).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vhr.relight import baselines as bl
from vhr.relight import require_torch
from vhr.relight.calibration import fit_calibration, linearize_frames
from vhr.relight.capture import build_dataset
from vhr.relight.config import EvalConfig, cache_root
from vhr.relight.dataset import load_dataset, load_heldout
from vhr.relight.scoring import hdri_weights, image_scores, olat_scores, relit
from vhr.stage.presets import load_stage

torch = require_torch()

from vhr.relight.infer import predict_olat  # noqa: E402
from vhr.relight.variants import train_variant  # noqa: E402

__all__ = ["evaluate", "METHODS"]

METHODS = ("full", "supervised-only", "no-dual-gamma", "nearest+flow", "sh-lambert")


def evaluate(cfg: EvalConfig, root=None, show_progress: bool = True, log_fn=print) -> dict:
    """Run the whole evaluation; return a dict of results (see :func:`vhr.relight.report.format_report`)."""
    t0 = time.perf_counter()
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

    models = {}
    for variant, c in (("full", cal), ("supervised-only", cal), ("no-dual-gamma", cal1)):
        t1 = time.perf_counter()
        models[variant], _ = train_variant(ds, c, cfg, variant, show_progress=show_progress)
        times[f"train {variant}"] = time.perf_counter() - t1
        log_fn(f"trained {variant} in {times[f'train {variant}']:.1f} s")

    t1 = time.perf_counter()
    gt = load_heldout(path)                          # evaluation only
    alpha = ds.video_alpha > 0.5
    lin = linearize_frames(ds.video_encoded, cal)
    lin1 = linearize_frames(ds.video_encoded, cal1)
    preds = {"full": predict_olat(models["full"], lin, ds.video_grabcut),
             "supervised-only": predict_olat(models["supervised-only"], lin, ds.video_grabcut),
             "no-dual-gamma": predict_olat(models["no-dual-gamma"], lin1, ds.video_grabcut)}
    ex_lin = linearize_frames(ds.exemplar_encoded, cal)
    near, picks = [], []
    for t in range(ds.n_frames):
        o, k = bl.nearest_olat(lin[t], ds.video_grabcut[t], ex_lin, ds.exemplar_grabcut, ds.exemplar_olat)
        near.append(o)
        picks.append(k)
    preds["nearest+flow"] = np.stack(near)
    # SH baseline: interview irradiance from the probe's lat-long map (in the normalized units)
    a = float(np.median(ds.interview_weights * ds.condition_power[:, None] / np.maximum(ds.probe_weights, 1e-30)))
    src = a * bl.sh_project_latlong(ds.probe_latlong)
    preds["sh-lambert"] = np.stack([bl.sh_olat(lin[t], ds.video_normals[t], src, ds.condition_dirs,
                                               ds.condition_power[:, None] * np.ones((1, 3)))
                                    for t in range(ds.n_frames)])
    times["predict"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    ws, _ = hdri_weights(ds, cfg.hdris)
    cond_sh = bl.condition_sh(load_stage(ds.manifest["config"]["stage"]))
    rows = {}
    for name in METHODS:
        r = {"olat": olat_scores(preds[name], gt, alpha), "relit": {}}
        for h in cfg.hdris:
            g = np.clip(relit(gt, ws[h]), 0, 1)
            if name == "sh-lambert":   # the SH projection of the 41-condition lighting the ground truth uses
                dst = bl.sh_project_conditions(cond_sh, ws[h], ds.condition_power)
                p = np.stack([bl.sh_relight(lin[t], ds.video_normals[t], src, dst) for t in range(ds.n_frames)])
            else:
                p = relit(preds[name], ws[h])
            # the feature distance (slow on the CPU) on the first HDRI only
            r["relit"][h] = image_scores(np.clip(p, 0, 1), g, alpha, features=h == cfg.hdris[0])
        r["relit_mean"] = {k: float(np.mean([r["relit"][h][k] for h in cfg.hdris])) for k in ("psnr", "ssim")}
        r["relit_mean"]["feat"] = r["relit"][cfg.hdris[0]]["feat"]
        rows[name] = r
    times["metrics"] = time.perf_counter() - t1
    times["total"] = time.perf_counter() - t0
    return {"rows": rows, "calibration": cal.to_dict(), "calibration_single": cal1.to_dict(),
            "hidden": {"g1": hid["g1"], "g2": hid["g2"]}, "gamma_errors": [e1, e2], "grabcut_iou": iou["mean"],
            "nearest_picks": picks, "times": times, "dataset": str(path), "config": asdict(cfg),
            "torch_threads": torch.get_num_threads()}
