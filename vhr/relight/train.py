"""The semi-supervised training schedule of the seed's section 5.2.3 (figure 5.2).

Two data sets: the exemplars (a few static poses with ground-truth OLAT sets and their
synthetic relit images under the calibrated interview lighting; seed: 6) and frames of
the interview video (seed: 100). Training alternates

- ``supervised_epochs`` epochs over the exemplars with both losses,
  L = lambda1 L_rec + lambda2 L_render (eq. 5.5), then
- ``video_epochs`` epochs over the video frames with the rendering loss only (eq. 5.4),

(seed: 100 and 4) until ``epochs`` (seed: 1040 = 10 cycles of 104), with Adam, lr 1e-3,
betas (0.9, 0.999). The network input is the image with its background masked out (the
seed removes the background with GrabCut, 5.2.1).

Checkpoints every ``checkpoint_every`` epochs (``<checkpoint_dir>/last.pt``, written
atomically) hold the model (with its :class:`~vhr.relight.unet.UNetConfig`), the
optimizer, the RNG states (torch, numpy, python and the shuffling generator), the
epoch and phase counters, the loss history and the :class:`TrainConfig`.
``resume=True`` continues from ``last.pt``; on the CPU a run killed after any epoch and
resumed ends with weights bit-identical to an uninterrupted run with the same seed
(tested). ``epochs`` may be raised on resume; every other setting must match.

``ema`` > 0 also keeps an exponential moving average of the weights and batch-norm
statistics (Polyak averaging; not in the seed): the averaged network is what the run
produces (``final.pt``, :attr:`TrainResult.averaged`), and it is saved in ``last.pt``.
"""

from __future__ import annotations

import copy
import os
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.progress import progress
from vhr.relight import require_torch

torch = require_torch()

from vhr.relight.losses import RelightLoss  # noqa: E402
from vhr.relight.render_layer import BACKENDS, RelightRenderer  # noqa: E402
from vhr.relight.unet import UNet, checkpoint_dict, load_state_checked, save_unet  # noqa: E402

__all__ = ["TrainConfig", "TrainData", "TrainResult", "run_training", "phase_of_epoch",
           "CHECKPOINT_NAME"]

CHECKPOINT_KIND = "vhr.relight.train"
CHECKPOINT_FORMAT = 1
CHECKPOINT_NAME = "last.pt"
SUPERVISED, VIDEO = "supervised", "video"


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`run_training` (section 5.2.3).

    Attributes
    ----------
    epochs: total epochs (seed: 1040).
    supervised_epochs: exemplar epochs per cycle, both losses (seed: 100).
    video_epochs: video epochs per cycle, rendering loss only (seed: 4); 0 disables them.
    lr, betas: Adam (seed: 1e-3, (0.9, 0.999)).
    batch_size: images per optimizer step (the last batch of an epoch may be smaller).
    lambda_rec, lambda_render: lambda1, lambda2 of eq. 5.5 (not given in the seed).
    l1: weight of the photometric L1 term in each image term of the losses.
    seed: seeds torch, numpy, python and the shuffling generator.
    checkpoint_every: epochs between checkpoints (the last epoch is always saved).
    render_backend: ``"drjit"`` or ``"torch"`` for eq. 5.3.
    shift_px: largest random translation (pixels, each axis) of a batch's images, masks and
        OLAT sets together, zero-filled (0: none; drawn from the shuffling generator).
    lambda_relit: weight of the losses' relighting term on the exemplars (0: off; its
        lightings are given to the :class:`~vhr.relight.losses.RelightLoss`).
    ema: decay per optimizer step of the weight average (0: none). The decay at step t
        (from 0) is ``min(ema, (1 + t) / (10 + t))``, as TensorFlow's
        ``ExponentialMovingAverage`` with ``num_updates``: early on the average spans about
        the last (10 + t) / 9 steps, so it forgets the start; later ``1 / (1 - ema)`` steps.
    """

    epochs: int = 1040
    supervised_epochs: int = 100
    video_epochs: int = 4
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    batch_size: int = 1
    lambda_rec: float = 1.0
    lambda_render: float = 1.0
    l1: float = 1.0
    seed: int = 0
    checkpoint_every: int = 10
    render_backend: str = "drjit"
    ema: float = 0.0
    lambda_relit: float = 0.0
    shift_px: int = 0

    def __post_init__(self):
        w = "TrainConfig()"
        check(isinstance(self.epochs, int) and self.epochs >= 1, w, "epochs", "an int >= 1",
              self.epochs)
        check(isinstance(self.supervised_epochs, int) and self.supervised_epochs >= 1, w,
              "supervised_epochs", "an int >= 1", self.supervised_epochs)
        check(isinstance(self.video_epochs, int) and self.video_epochs >= 0, w,
              "video_epochs", "an int >= 0", self.video_epochs)
        check(self.lr > 0, w, "lr", "> 0", self.lr)
        check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), w, "betas",
              "two values in [0, 1)", self.betas)
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        check(isinstance(self.batch_size, int) and self.batch_size >= 1, w, "batch_size",
              "an int >= 1", self.batch_size)
        check(isinstance(self.checkpoint_every, int) and self.checkpoint_every >= 1, w,
              "checkpoint_every", "an int >= 1", self.checkpoint_every)
        check(self.render_backend in BACKENDS, w, "render_backend", f"one of {BACKENDS}",
              self.render_backend)
        check(0.0 <= self.ema < 1.0, w, "ema", "a decay in [0, 1) (0: no weight average)", self.ema)
        check(self.lambda_relit >= 0.0, w, "lambda_relit", ">= 0 (0: no relighting term)", self.lambda_relit)
        check(isinstance(self.shift_px, int) and self.shift_px >= 0, w, "shift_px", "an int >= 0 (0: no shifts)",
              self.shift_px)


def shifted(x, dy: int, dx: int):
    """``x`` (..., H, W) translated by (dy, dx) pixels, zero-filled where it moved in from outside."""
    if dy == 0 and dx == 0:
        return x
    h, w = x.shape[-2:]
    out = torch.zeros_like(x)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[..., yd, xd] = x[..., ys, xs]
    return out


def phase_of_epoch(epoch: int, cfg: TrainConfig) -> str:
    """``"supervised"`` for the first ``supervised_epochs`` of every cycle, else ``"video"``."""
    cycle = cfg.supervised_epochs + cfg.video_epochs
    return SUPERVISED if epoch % cycle < cfg.supervised_epochs else VIDEO


def _tensor(x, name, ndim, shape_txt):
    t = torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x)
    check(t.ndim == ndim, "TrainData()", name, f"of shape {shape_txt}", tuple(t.shape))
    return t.to(torch.float32).contiguous()


@dataclass(frozen=True)
class TrainData:
    """Training tensors (NumPy arrays are converted to float32 tensors).

    Attributes
    ----------
    exemplar_olat: (E, C, 3, H, W) ground-truth OLAT sets of the exemplar poses, linear.
    exemplar_input: (E, 3, H, W) the exemplars relit with the interview lighting (eq. 5.3).
    exemplar_mask: (E, H, W) foreground masks.
    video: (T, 3, H, W) interview frames, linearized (eq. 5.1); T may be 0.
    video_mask: (T, H, W) foreground masks.
    """

    exemplar_olat: object
    exemplar_input: object
    exemplar_mask: object
    video: object = None
    video_mask: object = None

    def __post_init__(self):
        s = object.__setattr__
        s(self, "exemplar_olat", _tensor(self.exemplar_olat, "exemplar_olat", 5, "(E, C, 3, H, W)"))
        e, c, k, h, w = self.exemplar_olat.shape
        check(k == 3 and e >= 1, "TrainData()", "exemplar_olat", "of shape (E>=1, C, 3, H, W)",
              tuple(self.exemplar_olat.shape))
        s(self, "exemplar_input", _tensor(self.exemplar_input, "exemplar_input", 4, "(E, 3, H, W)"))
        s(self, "exemplar_mask", _tensor(self.exemplar_mask, "exemplar_mask", 3, "(E, H, W)"))
        check(tuple(self.exemplar_input.shape) == (e, 3, h, w), "TrainData()",
              "exemplar_input", f"of shape ({e}, 3, {h}, {w})", tuple(self.exemplar_input.shape))
        check(tuple(self.exemplar_mask.shape) == (e, h, w), "TrainData()", "exemplar_mask",
              f"of shape ({e}, {h}, {w})", tuple(self.exemplar_mask.shape))
        if self.video is None:
            s(self, "video", torch.zeros(0, 3, h, w))
            s(self, "video_mask", torch.zeros(0, h, w))
        s(self, "video", _tensor(self.video, "video", 4, "(T, 3, H, W)"))
        t = self.video.shape[0]
        check(tuple(self.video.shape[1:]) == (3, h, w), "TrainData()", "video",
              f"of shape (T, 3, {h}, {w})", tuple(self.video.shape))
        s(self, "video_mask", _tensor(self.video_mask, "video_mask", 3, "(T, H, W)"))
        check(tuple(self.video_mask.shape) == (t, h, w), "TrainData()", "video_mask",
              f"of shape ({t}, {h}, {w})", tuple(self.video_mask.shape))

    @property
    def conditions(self) -> int:
        return int(self.exemplar_olat.shape[1])


@dataclass(frozen=True)
class TrainResult:
    """``history``: one dict per epoch run in this process or restored (epoch, phase,
    loss, rec, render; means over the epoch's steps); ``epochs_done``; ``checkpoint``:
    path of ``last.pt`` or None; ``averaged``: the weight-averaged network (``ema`` > 0)
    or None."""

    history: list = field(default_factory=list)
    epochs_done: int = 0
    checkpoint: Path | None = None
    averaged: UNet | None = None


def _rng_state(shuffle: torch.Generator) -> dict:
    name, keys, pos, has_gauss, gauss = np.random.get_state(legacy=True)
    return {"torch": torch.get_rng_state(), "shuffle": shuffle.get_state(),
            "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)),
                      "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)},
            "python": random.getstate()}


def _set_rng_state(state: dict, shuffle: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    shuffle.set_state(state["shuffle"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    random.setstate(state["python"])


def _config_diff(saved: dict, cfg: TrainConfig) -> dict:
    now = asdict(cfg)
    old = {k: saved.get(k, TrainConfig.__dataclass_fields__[k].default) for k in now}  # later fields: defaults
    return {k: (old[k], now[k]) for k in now
            if k != "epochs" and (tuple(old[k]) if isinstance(old[k], (list, tuple)) else old[k]) != now[k]}


def _ema_update(avg: UNet, model: UNet, decay: float) -> None:
    """``avg`` <- decay * avg + (1 - decay) * model, parameters and float buffers (batch-norm
    running statistics); integer buffers are copied. Written here rather than with
    ``torch.optim.swa_utils.AveragedModel``: its EMA function has one fixed decay (no
    warm-up), and its wrapper adds ``n_averaged`` and a ``module.`` prefix to the state
    dict, where the checkpoints hold a plain :class:`~vhr.relight.unet.UNet`."""
    with torch.no_grad():
        pa, pm = list(avg.parameters()), list(model.parameters())
        torch._foreach_lerp_(pa, pm, 1.0 - decay)
        for ba, bm in zip(avg.buffers(), model.buffers()):
            if ba.is_floating_point():
                ba.lerp_(bm, 1.0 - decay)
            else:
                ba.copy_(bm)


def _save(path: Path, model, opt, shuffle, done, cfg, history, avg=None, steps=0) -> None:
    ckpt = {"kind": CHECKPOINT_KIND, "format": CHECKPOINT_FORMAT,
            "model": checkpoint_dict(model), "optimizer": opt.state_dict(),
            **({"averaged": checkpoint_dict(avg), "ema_steps": int(steps)} if avg is not None else {}),
            "rng": _rng_state(shuffle), "epochs_done": int(done),
            "phase": phase_of_epoch(done - 1, cfg) if done else None,
            "next_phase": phase_of_epoch(done, cfg), "history": list(history),
            "train_config": asdict(cfg)}
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)


def _load(path: Path, model, opt, shuffle, cfg, avg=None) -> tuple[int, list, int]:
    where = "run_training()"
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not (isinstance(ckpt, dict) and ckpt.get("kind") == CHECKPOINT_KIND
            and ckpt.get("format") == CHECKPOINT_FORMAT):
        raise InputError(f"{where}: 'checkpoint_dir' must hold a vhr training checkpoint "
                         f"(kind {CHECKPOINT_KIND!r}, format {CHECKPOINT_FORMAT}), got {str(path)!r}")
    diff = _config_diff(ckpt["train_config"], cfg)
    if diff:
        raise InputError(f"{where}: 'cfg' must match the checkpoint's TrainConfig to resume "
                         f"(only 'epochs' may change); differ (saved, given): {diff}")
    load_state_checked(model, ckpt["model"], where)
    if avg is not None:
        load_state_checked(avg, ckpt["averaged"], where)
    opt.load_state_dict(ckpt["optimizer"])
    _set_rng_state(ckpt["rng"], shuffle)
    return int(ckpt["epochs_done"]), list(ckpt["history"]), int(ckpt.get("ema_steps", 0))


def run_training(model: UNet, data: TrainData, weights, cfg: TrainConfig | None = None, *,
                 checkpoint_dir: str | os.PathLike | None = None, resume: bool = False,
                 loss: RelightLoss | None = None,
                 on_epoch_end: Callable[[int, dict], None] | None = None,
                 show_progress: bool = True, averaged: UNet | None = None) -> TrainResult:
    """Train ``model`` with the schedule of 5.2.3 (see the module docstring).

    Parameters
    ----------
    model: a :class:`~vhr.relight.unet.UNet` with ``out_conditions`` = C of the data.
    data: :class:`TrainData`.
    weights: (C,) or (C, 3) calibrated interview lighting (eq. 5.3).
    cfg: :class:`TrainConfig` (default: the seed's schedule).
    checkpoint_dir: where ``last.pt`` goes (and ``final.pt``, the network alone, at the
        end); None: no checkpoints.
    resume: continue from ``<checkpoint_dir>/last.pt`` if it exists (else start fresh).
    loss: a :class:`~vhr.relight.losses.RelightLoss`; None builds one with the default
        EfficientNet-Lite0 features, ``cfg``'s lambdas and the calibrated renderer.
    on_epoch_end: called as ``on_epoch_end(epochs_done, record)`` after every epoch
        (after its checkpoint); an exception there stops training (as a kill would).
    show_progress: a ``vhr.progress`` bar over the epochs.
    averaged: with ``cfg.ema`` > 0, the network that holds the weight average (a copy of
        ``model``'s architecture; its weights are replaced by ``model``'s at the start, or
        restored on resume), so ``on_epoch_end`` can evaluate it; None: one is made.
    """
    where = "run_training()"
    cfg = cfg or TrainConfig()
    check(isinstance(model, UNet), where, "model", "a vhr.relight.unet.UNet", type(model).__name__)
    check(model.config.out_conditions == data.conditions and model.config.channels == 3
          and model.config.in_conditions == 1, where, "model",
          f"a UNet with out_conditions = {data.conditions}, in_conditions = 1, channels = 3",
          model.config)
    h, w = data.exemplar_olat.shape[-2:]
    check(h % model.config.multiple == 0 and w % model.config.multiple == 0, where, "data",
          f"of H, W divisible by {model.config.multiple} for depth {model.config.depth}", (h, w))
    if cfg.video_epochs > 0 and data.video.shape[0] == 0:
        raise InputError(f"{where}: 'data.video' must hold frames when video_epochs > 0, got none")
    if resume and checkpoint_dir is None:
        raise InputError(f"{where}: 'checkpoint_dir' must be given with resume=True, got None")
    if loss is None:
        check(cfg.lambda_relit == 0.0, where, "loss", "a RelightLoss holding the training lightings when "
              "cfg.lambda_relit > 0", None)
        loss = RelightLoss(RelightRenderer(weights, backend=cfg.render_backend),
                           lambda_rec=cfg.lambda_rec, lambda_render=cfg.lambda_render, l1=cfg.l1)

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2 ** 32)
    random.seed(cfg.seed)
    shuffle = torch.Generator().manual_seed(cfg.seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=cfg.betas)
    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir is not None else None
    start, history = 0, []
    avg = None
    if cfg.ema > 0:
        check(averaged is None or (isinstance(averaged, UNet) and averaged.config == model.config), where,
              "averaged", "None or a UNet with the model's UNetConfig", getattr(averaged, "config", averaged))
        avg = averaged if averaged is not None else copy.deepcopy(model)
        avg.load_state_dict(model.state_dict())
        avg.eval()
    ema_steps = 0
    if resume and ckpt_path.exists():
        start, history, ema_steps = _load(ckpt_path, model, opt, shuffle, cfg, avg)

    epochs = range(start, cfg.epochs)
    bar = progress(epochs, desc="relight train", total=len(epochs)) if show_progress else epochs
    for epoch in bar:
        ph = phase_of_epoch(epoch, cfg)
        model.train()
        if ph == SUPERVISED:
            src_img, src_mask, src_gt = data.exemplar_input, data.exemplar_mask, data.exemplar_olat
        else:
            src_img, src_mask, src_gt = data.video, data.video_mask, None
        order = torch.randperm(src_img.shape[0], generator=shuffle)
        sums = {"loss": 0.0, "rec": 0.0, "render": 0.0}
        steps = 0
        for b0 in range(0, len(order), cfg.batch_size):
            idx = order[b0: b0 + cfg.batch_size]
            img, m = src_img[idx], src_mask[idx]
            gt = src_gt[idx] if src_gt is not None else None
            if cfg.shift_px > 0:   # one translation per batch (the generator is checkpointed)
                dy, dx = (int(v) for v in torch.randint(-cfg.shift_px, cfg.shift_px + 1, (2,), generator=shuffle))
                img, m = shifted(img, dy, dx), shifted(m, dy, dx)
                gt = shifted(gt, dy, dx) if gt is not None else None
            pred = model(img * m[:, None])
            terms = loss(pred, img, m, gt)
            opt.zero_grad(set_to_none=True)
            terms.total.backward()
            opt.step()
            if avg is not None:
                _ema_update(avg, model, min(cfg.ema, (1 + ema_steps) / (10 + ema_steps)))
                ema_steps += 1
            steps += 1
            sums["loss"] += float(terms.total.detach())
            sums["render"] += float(terms.render.detach())
            sums["rec"] += float(terms.rec.detach()) if terms.rec is not None else 0.0
        record = {"epoch": epoch, "phase": ph, **{k: v / steps for k, v in sums.items()}}
        history.append(record)
        done = epoch + 1
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(phase=ph, loss=f"{record['loss']:.4g}")
        if ckpt_path is not None and (done % cfg.checkpoint_every == 0 or done == cfg.epochs):
            _save(ckpt_path, model, opt, shuffle, done, cfg, history, avg, ema_steps)
        if on_epoch_end is not None:
            on_epoch_end(done, record)
    if ckpt_path is not None:
        save_unet(avg if avg is not None else model, ckpt_path.parent / "final.pt")
    done = max(start, cfg.epochs)
    return TrainResult(history=history, epochs_done=done, checkpoint=ckpt_path, averaged=avg)

