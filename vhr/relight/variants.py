"""Training the evaluation's variants of the chapter 5 network on a simulated data set.

From a :class:`~vhr.relight.dataset.RelightDataset` and a
:class:`~vhr.relight.calibration.Calibration`: the training tensors (exemplars relit
with the calibrated interview lighting, eq. 5.3; the video linearized, eq. 5.1), the
U-Net (section 5.2.2) with its sigmoid head started at the exemplars' mean OLAT (or
quotient) values, the losses (eq. 5.5) and the semi-supervised schedule (5.2.3) of
:func:`vhr.relight.train.run_training`. Variants: ``"full"``, ``"supervised-only"`` (the
same supervised epochs, no video epochs) and ``"no-dual-gamma"`` (trained on a
single-gamma calibration). Checkpoints are cached under the data set by a hash of the
settings, so a rerun with the same settings is free.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vhr.errors import check
from vhr.io.atomic import write_text
from vhr.io.run_clock import RunClock
from vhr.relight import require_torch
from vhr.relight.calibration import Calibration, linearize_frames
from vhr.relight.config import EvalConfig
from vhr.relight.dataset import RelightDataset

torch = require_torch()

from vhr.relight.losses import EfficientNetFeatures, RelightLoss  # noqa: E402
from vhr.relight.render_layer import RelightRenderer  # noqa: E402
from vhr.relight.scoring import training_lightings  # noqa: E402
from vhr.relight.train import TrainConfig, TrainData, run_training  # noqa: E402
from vhr.relight.unet import UNet, UNetConfig, load_unet, save_unet  # noqa: E402

__all__ = ["VARIANTS", "to_train_data", "exemplar_ratios", "init_head_bias", "train_variant", "selection_of"]

VARIANTS = ("full", "supervised-only", "no-dual-gamma")
CLOCK = "clock.json"    # a run's training-time ledger (vhr.io.run_clock), in its checkpoint folder
# UNetConfig fields added after runs were cached, with the value that reproduces the old
# network: at that value a field stays out of the run's cache key, so older runs keep theirs
KEY_LATER_FIELDS = {"output_stride": 1}
TRAIN_KEY_LATER_FIELDS = {"ema": 0.0, "lambda_relit": 0.0, "shift_px": 0}      # the same for TrainConfig


def to_train_data(ds: RelightDataset, calib: Calibration, video: bool = True):
    """:class:`~vhr.relight.train.TrainData` of a data set (GrabCut masks; video linearized)."""
    olat = np.ascontiguousarray(np.transpose(ds.exemplar_olat, (0, 1, 4, 2, 3)))
    w = calib.weights
    relit = np.einsum("ck,echwk->ekhw", w, ds.exemplar_olat, optimize=True).astype(np.float32)
    vid = np.transpose(linearize_frames(ds.video_encoded, calib), (0, 3, 1, 2)) if video else None
    return TrainData(olat, relit, ds.exemplar_grabcut, vid, ds.video_grabcut if video else None)


def exemplar_ratios(ds: RelightDataset, weights) -> tuple[np.ndarray, float]:
    """Quotients OLAT_i / frame of the exemplars (frame = OLATs relit with ``weights`` (C, 3)):
    their foreground mean (C, 3) and a ``ratio_max`` (1.5 x their 99.9th percentile)."""
    fg = (ds.exemplar_grabcut > 0.5) & (ds.exemplar_alpha > 0.5)
    relit = np.einsum("ck,echwk->ehwk", np.asarray(weights, np.float32), ds.exemplar_olat, optimize=True)
    ok = fg[..., None] & (relit > 1e-3 * float(np.percentile(relit[fg], 99)))
    ok = np.broadcast_to(ok.all(-1, keepdims=True), relit.shape)
    r = ds.exemplar_olat / np.maximum(relit, 1e-12)[:, None]          # (E, C, H, W, 3)
    mean = np.stack([[r[:, c, ..., k][ok[..., k]].mean() for k in range(3)] for c in range(ds.n_conditions)])
    rmax = 1.5 * float(np.percentile(r[np.broadcast_to(ok[:, None], r.shape)], 99.9))
    return mean.astype(np.float32), rmax


def _unet_config(cfg: EvalConfig, c: int, ratio_max: float = 1.0):
    return UNetConfig(depth=cfg.depth, base_width=cfg.base_width, max_width=cfg.max_width, out_conditions=c,
                      output=cfg.output, head_kernel=cfg.head_kernel, output_stride=cfg.output_stride,
                      ratio_max=float(ratio_max) if cfg.output == "ratio" else 1.0)


def init_head_bias(model, ds: RelightDataset, weights=None) -> None:
    """Start the sigmoid output at each condition's mean foreground OLAT value (logit), so
    short schedules do not spend their epochs pulling 0.5 down to the ~1e-2 of an OLAT;
    with the ``"ratio"`` head at the exemplars' mean quotient OLAT_i / frame under
    ``weights`` (C, 3) (the calibrated interview lighting)."""
    fg = ds.exemplar_grabcut > 0.5
    if model.config.output == "ratio":
        mean = exemplar_ratios(ds, weights)[0] / model.config.ratio_max
    else:
        mean = np.stack([ds.exemplar_olat[:, c][fg].mean(0) for c in range(ds.n_conditions)])  # (C, 3)
    mean = np.clip(mean, 1e-3, 0.9)
    with torch.no_grad():
        model.head.bias.copy_(torch.as_tensor(np.log(mean / (1 - mean)).reshape(-1), dtype=torch.float32))


def _selection_path(ckdir):
    return None if ckdir is None else Path(ckdir) / "selection.json"


def train_variant(ds: RelightDataset, calib: Calibration, cfg: EvalConfig, variant: str,
                  show_progress: bool = True, checkpoint_dir=None, *, lr: float | None = None,
                  seed: int | None = None, video_frames=None, selector=None, select_key: str = ""):
    """Train (or resume from the cache under the data set) one variant; return (network, its dir).

    ``checkpoint_dir``: where ``last.pt``, ``final.pt`` and ``calibration.json`` go (default
    ``<data set>/models/<variant>-<hash>``, so a re-run with the same settings is free).
    ``lr``, ``seed``: override ``cfg.lr`` / ``cfg.seed``. ``video_frames``: indices of the
    video frames the video epochs see (None: all).
    ``selector``: ``selector(model) -> score`` (higher is better), evaluated every
    ``cfg.select_period`` epochs and at the end; the network returned is then the best
    evaluated checkpoint (``best.pt``; the scores in ``selection.json``), not the last.
    ``select_key`` names what the selector scores (it joins the cache key).
    """
    check(variant in VARIANTS, "train_variant()", "variant",
          "full, supervised-only or no-dual-gamma", variant)
    lr = float(cfg.lr if lr is None else lr)
    seed = int(cfg.seed if seed is None else seed)
    sup_only = variant == "supervised-only"
    cycle = cfg.supervised_epochs + cfg.video_epochs
    every = cfg.select_period if selector is not None else 10
    if sup_only:   # the same number of supervised epochs as the full schedule, no video epochs
        full, rest = divmod(cfg.epochs, cycle)
        epochs, video_epochs = max(1, full * cfg.supervised_epochs + min(rest, cfg.supervised_epochs)), 0
        # checkpoints evaluated after the same supervised epochs as the full schedule's
        sel_every = max(1, round(every * cfg.supervised_epochs / cycle)) if selector is not None else 10
    else:
        epochs, video_epochs, sel_every = cfg.epochs, cfg.video_epochs, every
    tcfg = TrainConfig(epochs=epochs, supervised_epochs=cfg.supervised_epochs, video_epochs=video_epochs,
                       lr=lr, batch_size=cfg.batch_size, seed=seed, checkpoint_every=sel_every, ema=cfg.ema,
                       lambda_relit=cfg.relit_loss, shift_px=cfg.shift_px)
    data = to_train_data(ds, calib, video=not sup_only)
    if video_frames is not None and not sup_only:
        idx = torch.as_tensor(list(video_frames), dtype=torch.long)
        check(len(idx) >= 1 or cfg.video_epochs == 0, "train_variant()", "video_frames",
              "at least one frame index when video_epochs > 0", list(video_frames))
        data = TrainData(data.exemplar_olat, data.exemplar_input, data.exemplar_mask, data.video[idx],
                         data.video_mask[idx])
    torch.manual_seed(seed)
    rmax = exemplar_ratios(ds, calib.weights)[1] if cfg.output == "ratio" else 1.0
    model = UNet(_unet_config(cfg, ds.n_conditions, rmax))
    init_head_bias(model, ds, calib.weights)
    extractor = EfficientNetFeatures() if cfg.features else False
    relit_w, relit_key = None, None
    if tcfg.lambda_relit > 0:
        relit_w = training_lightings(ds, cfg.relit_hdris, cfg.relit_rotations)
        relit_key = [list(cfg.relit_hdris), cfg.relit_rotations]
    loss = RelightLoss(RelightRenderer(calib.weights, backend=tcfg.render_backend), extractor=extractor,
                       lambda_rec=tcfg.lambda_rec, lambda_render=tcfg.lambda_render, l1=tcfg.l1,
                       lambda_relit=tcfg.lambda_relit, relit_weights=relit_w)
    vf = None if video_frames is None or sup_only else [int(v) for v in video_frames]
    arch = {k: v for k, v in asdict(model.config).items() if KEY_LATER_FIELDS.get(k, object()) != v}
    tkey = {k: v for k, v in asdict(tcfg).items() if TRAIN_KEY_LATER_FIELDS.get(k, object()) != v}
    tag = hashlib.sha1(json.dumps([tkey, arch, cfg.features, calib.to_dict()]
                                  + ([vf, select_key if selector is not None else None]
                                     if vf is not None or selector is not None else [])
                                  + ([relit_key] if relit_key is not None else []),
                                  sort_keys=True, default=str).encode()).hexdigest()[:12]
    ckdir = Path(checkpoint_dir) if checkpoint_dir is not None else (
        Path(ds.path) / "models" / f"{variant}-{tag}" if ds.path is not None else None)
    sel_path = _selection_path(ckdir)
    sel = {"epochs": [], "scores": [], "best_epoch": None, "best_score": None, "complete": False}
    if selector is not None and sel_path is not None and sel_path.is_file():
        sel = json.loads(sel_path.read_text())
    if selector is not None and sel.get("complete") and (ckdir / "best.pt").is_file():
        model = load_unet(ckdir / "best.pt")
        model.eval()
        return model, ckdir
    best = {"state": None}
    # with a weight average the averaged network is the one scored, kept and returned
    net = copy.deepcopy(model) if tcfg.ema > 0 else model

    def on_epoch_end(done, record):
        if done % sel_every and done != tcfg.epochs:
            return
        score = float(selector(net))
        model.train()
        if done in sel["epochs"]:          # re-run after a resume
            k = sel["epochs"].index(done)
            del sel["epochs"][k], sel["scores"][k]
        sel["epochs"].append(int(done))
        sel["scores"].append(score)
        if sel["best_score"] is None or score > sel["best_score"]:
            sel["best_score"], sel["best_epoch"] = score, int(done)
            best["state"] = copy.deepcopy(net.state_dict())
            if ckdir is not None:
                save_unet(net, ckdir / "best.pt")
        if ckdir is not None:
            write_text(sel_path, json.dumps(sel, indent=1))

    # the run's own training time over every invocation that trained it (read back by evaluate)
    with RunClock(ckdir / CLOCK) if ckdir is not None else contextlib.nullcontext():
        run_training(model, data, calib.weights, tcfg, checkpoint_dir=ckdir, resume=ckdir is not None, loss=loss,
                     show_progress=show_progress, on_epoch_end=on_epoch_end if selector is not None else None,
                     averaged=net if net is not model else None)
    model = net
    if ckdir is not None:
        write_text(ckdir / "calibration.json", json.dumps(
            {**calib.to_dict(), "stage": ds.manifest.get("config", {}).get("stage", "ndt-931"),
             "size": list(ds.size), "variant": variant, "train_config": asdict(tcfg)}, indent=1))
    if selector is not None:
        if best["state"] is not None:
            model.load_state_dict(best["state"])
        elif ckdir is not None and (ckdir / "best.pt").is_file():   # the best was before a resume
            model = load_unet(ckdir / "best.pt")
        sel["complete"] = True
        if ckdir is not None:
            save_unet(model, ckdir / "best.pt")
            write_text(sel_path, json.dumps(sel, indent=1))
    model.eval()
    return model, ckdir


def selection_of(ckdir) -> dict | None:
    """The checkpoint scores of a run trained with a selector (``selection.json``), or None."""
    p = _selection_path(ckdir)
    return json.loads(p.read_text()) if p is not None and p.is_file() else None
