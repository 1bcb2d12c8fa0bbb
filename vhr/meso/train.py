"""Training loops for Texture2Disp (both branches) and the super-resolution network (seed 4.4-4.6).

Both loops checkpoint after every epoch (atomically): model, optimizers, the global torch
RNG (dropout), the data-order generator, the epoch and the loss history. A run resumed
from a checkpoint continues exactly as the uninterrupted run with the same seed would
(CPU, deterministic kernels): the global RNG is seeded (or restored) inside
``torch.random.fork_rng`` so the caller's RNG state is left untouched.

Texture2Disp (4.4, 4.6): ground-truth displacement D (mm) is split into D_L, D_H
(:func:`vhr.meso.separation.split`, the 29-at-4K Gaussian scaled to the resolution) and
encoded (:class:`~vhr.meso.separation.Encoding`); per batch the discriminators step on
real vs detached fake, then the generators on adversarial + lambda L1 (pix2pix; Adam,
lr 2e-4, betas (0.5, 0.999) as in pix2pix; the seed gives no optimizer settings).

Super-resolution (4.5): HR maps (the encoded D_H at the output resolution) are box-
downsampled by 4 and random 64x64 / 256x256 pairs drawn each step; MSE loss (ESPCN),
Adam lr 1e-3.

The model bundle (:func:`train_model`, with :class:`vhr.meso.settings.Settings`): both
networks trained on a :func:`vhr.meso.dataset.load_split` window, the targets being the
displacement minus the atlas prior (the training mean's D_L at about three input texels,
:func:`hr_split_size`); Texture2Disp at the input resolution (the targets box-downsampled),
the SR network on the encoded D_H at the window's; saved for :func:`vhr.meso.model.load_model`.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.meso import separation, superres, texture2disp
from vhr.meso.model import MODEL_KIND
from vhr.meso.resample import area_down
from vhr.meso.settings import PRIOR_STATS, Settings
from vhr.meso.superres import sample_pairs
from vhr.meso.texture2disp import (
    _torch,
    discriminator_loss,
    generator_loss,
    read_checkpoint,
    texture_to_tensor,
)
from vhr.progress import progress


@dataclass(frozen=True)
class T2DTrainConfig:
    """Texture2Disp training settings.

    Attributes
    ----------
    epochs: passes over the pairs.
    lr, betas: Adam (pix2pix: 2e-4, (0.5, 0.999)).
    batch_size: pairs per step (1 in pix2pix).
    seed: seeds the data order and the global torch RNG (dropout).
    split_size: Gaussian width for the D_L/D_H split; None: 29 at 4K scaled (4.6).
    crop: pix2pix's random jitter: each step trains on one random ``crop`` x ``crop`` window
        of the pairs (a multiple of the U-Net's 2**depth; None or >= the maps' size: whole maps).
    flip: also mirror each step's batch left-right with probability 1/2 (pix2pix).
    ema: decay of an exponential moving average of the generators' weights, updated after every
        step (0: off); the network returned holds the average (Polyak averaging), the checkpoint
        both the raw weights and the average.
    """

    epochs: int = 200
    lr: float = 2e-4
    betas: tuple[float, float] = (0.5, 0.999)
    batch_size: int = 1
    seed: int = 0
    split_size: int | None = None
    crop: int | None = None
    flip: bool = False
    ema: float = 0.0

    def __post_init__(self) -> None:
        check(0.0 <= self.ema < 1.0, "T2DTrainConfig()", "ema", "in [0, 1)", self.ema)
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        check(self.epochs >= 1, "T2DTrainConfig()", "epochs", ">= 1", self.epochs)
        check(self.lr > 0, "T2DTrainConfig()", "lr", "> 0", self.lr)
        check(self.batch_size >= 1, "T2DTrainConfig()", "batch_size", ">= 1", self.batch_size)
        if self.crop is not None:
            check(int(self.crop) >= 1, "T2DTrainConfig()", "crop", ">= 1 or None", self.crop)
            object.__setattr__(self, "crop", int(self.crop))
        object.__setattr__(self, "flip", bool(self.flip))


@dataclass(frozen=True)
class SRTrainConfig:
    """Super-resolution training settings.

    Attributes
    ----------
    epochs: epochs of ``steps_per_epoch`` steps.
    steps_per_epoch: optimizer steps per epoch.
    batch_size: patch pairs per step.
    lr: Adam learning rate.
    seed: seeds the patch positions.
    """

    epochs: int = 100
    steps_per_epoch: int = 100
    batch_size: int = 16
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.epochs >= 1, "SRTrainConfig()", "epochs", ">= 1", self.epochs)
        check(self.steps_per_epoch >= 1, "SRTrainConfig()", "steps_per_epoch", ">= 1", self.steps_per_epoch)
        check(self.batch_size >= 1, "SRTrainConfig()", "batch_size", ">= 1", self.batch_size)
        check(self.lr > 0, "SRTrainConfig()", "lr", "> 0", self.lr)


def _same_except_epochs(a: dict, b: dict) -> dict:
    norm = lambda v: list(v) if isinstance(v, (list, tuple)) else v  # noqa: E731
    return {k: (a.get(k), b.get(k)) for k in set(a) | set(b)
            if k != "epochs" and norm(a.get(k)) != norm(b.get(k))}


def data_digest(*arrays) -> str:
    """A digest of the training arrays (float32 values and shapes), kept in the checkpoints so that
    a run resumes only on the data it started with (a changed prior changes the targets)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=np.float32)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def _resume(path, kind: str, net, train_cfg, where: str, digest: str | None = None):
    ck = read_checkpoint(path, kind, where)
    stored = ck.get("data_digest")                 # None: a checkpoint from before the digest, unchecked
    if digest is not None and stored is not None and stored != digest:
        raise InputError(f"{where}: 'checkpoint' {path} was trained on other data (other maps or another atlas "
                         f"prior); remove it or train into another folder")
    if ck["model_config"] != asdict(net.cfg):
        diff = {k: (ck["model_config"].get(k), v) for k, v in asdict(net.cfg).items()
                if ck["model_config"].get(k) != v}
        raise InputError(f"{where}: 'net' must have the checkpoint's architecture; differs in (stored, given): {diff}")
    stored = {**asdict(type(train_cfg)()), **ck["train_config"]}   # settings added since: their defaults
    diff = _same_except_epochs(stored, asdict(train_cfg))
    if diff:
        raise InputError(f"{where}: 'cfg' must match the checkpoint's training settings (epochs aside); "
                         f"differs in (stored, given): {diff}")
    return ck


def _restore(checkpoint, kind: str, net, cfg, optimizers: dict, order, where: str, digest: str | None = None):
    """(checkpoint dict or None, start epoch, history): the run so far, restored into ``net``,
    the ``optimizers`` (checkpoint key -> optimizer) and the data-order generator ``order``
    when ``checkpoint`` exists; a fresh start otherwise."""
    if checkpoint is None or not Path(checkpoint).exists():
        return None, 0, []
    ck = _resume(checkpoint, kind, net, cfg, where, digest)
    net.load_state_dict(ck["model"])
    for key, opt in optimizers.items():
        opt.load_state_dict(ck[key])
    order.set_state(ck["rng_order"])
    return ck, int(ck["epoch"]), list(ck["history"])


@contextlib.contextmanager
def _global_rng(ck: dict | None, seed: int):
    """The global torch RNG inside ``fork_rng``: restored from ``ck`` or seeded with ``seed``."""
    torch = _torch()
    with torch.random.fork_rng(devices=[]):
        if ck is not None:
            torch.set_rng_state(ck["rng_torch"])
        else:
            torch.manual_seed(seed)
        yield


def _save(path, kind: str, net, cfg, optimizers: dict, order, epoch: int, history: list,
          digest: str | None = None) -> None:
    """Checkpoint a run after ``epoch`` epochs (atomically): everything :func:`_restore` reads."""
    torch = _torch()
    payload = {"kind": kind, "model_config": asdict(net.cfg), "train_config": asdict(cfg), "data_digest": digest,
               "model": net.state_dict(),
               **{k: o.state_dict() for k, o in optimizers.items()}, "rng_torch": torch.get_rng_state(),
               "rng_order": order.get_state(), "epoch": epoch, "history": history}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def prepare_texture2disp(textures: np.ndarray, disps_mm: np.ndarray, enc: separation.Encoding,
                         split_size: int | None = None):
    """Tensors (x (N, 3, H, W) in [-1, 1], e_L (N, 1, H, W), e_H (N, 1, H, W)) from textures
    (N, H, W, 3) in [0, 1] and displacement maps (N, H, W) in mm."""
    torch = _torch()
    tex = np.asarray(textures, dtype=np.float32)
    d = np.asarray(disps_mm, dtype=np.float32)
    check(tex.ndim == 4 and d.shape == tex.shape[:3], "prepare_texture2disp()", "textures/disps_mm",
          "(N, H, W, 3) and (N, H, W)", (tex.shape, d.shape))
    lows, highs = [], []
    for k in range(len(d)):
        e_l, e_h = enc.encode(separation.split(d[k], split_size))
        lows.append(e_l)
        highs.append(e_h)
    return (texture_to_tensor(tex), torch.from_numpy(np.stack(lows)[:, None]),
            torch.from_numpy(np.stack(highs)[:, None]))


class _WeightAverage:
    """Exponential moving average of a list of parameters (Polyak averaging), checkpointed with
    the optimizers (``state_dict`` / ``load_state_dict``). Hand-written: torch's
    ``optim.swa_utils.AveragedModel`` deep-copies the whole module, discriminators included."""

    def __init__(self, params, decay: float):
        self.params, self.decay = list(params), float(decay)
        self.shadow = [p.detach().clone() for p in self.params]

    def update(self) -> None:
        torch = _torch()
        with torch.no_grad():
            for s, p in zip(self.shadow, self.params):
                s.mul_(self.decay).add_(p.detach(), alpha=1.0 - self.decay)

    def copy_to_params(self) -> None:
        torch = _torch()
        with torch.no_grad():
            for s, p in zip(self.shadow, self.params):
                p.copy_(s)

    def state_dict(self) -> dict:
        return {"shadow": [s.clone() for s in self.shadow]}

    def load_state_dict(self, d: dict) -> None:
        self.shadow = [s.clone() for s in d["shadow"]]


T2D_KIND = "vhr.meso.train.Texture2Disp"
SR_KIND = "vhr.meso.train.SuperRes"


def train_texture2disp(net, textures: np.ndarray, disps_mm: np.ndarray, cfg: T2DTrainConfig = T2DTrainConfig(),
                       checkpoint=None, stop_after: int | None = None) -> list[dict]:
    """Train both branches of a Texture2Disp network (pix2pix, 4.4) on texture/displacement pairs.

    checkpoint: a file path; if it exists the run resumes from it (same architecture,
        settings and data, :func:`data_digest`; ``epochs`` may grow), and it is rewritten after every epoch.
    stop_after: stop after this many epochs in total (to test interruptions).
    With ``cfg.ema`` the generators end holding the average of their weights.
    Returns the per-epoch mean losses (also kept in the checkpoint).
    """
    torch = _torch()
    x, y_low, y_high = prepare_texture2disp(textures, disps_mm, net.cfg.encoding, cfg.split_size)
    n = x.shape[0]
    crop = None
    if cfg.crop is not None and cfg.crop < min(x.shape[2], x.shape[3]):
        check(cfg.crop % net.cfg.multiple == 0, "train_texture2disp()", "cfg.crop",
              f"a multiple of the U-Net's {net.cfg.multiple}", cfg.crop)
        crop = cfg.crop
    opt_g = torch.optim.Adam(net.generators(), lr=cfg.lr, betas=cfg.betas)
    opt_d = torch.optim.Adam(net.discriminators(), lr=cfg.lr, betas=cfg.betas)
    order = torch.Generator().manual_seed(cfg.seed)
    opts = {"opt_g": opt_g, "opt_d": opt_d}
    avg = _WeightAverage(net.generators(), cfg.ema) if cfg.ema > 0 else None
    if avg is not None:
        opts["ema_g"] = avg
    digest = data_digest(textures, disps_mm)
    ck, start, history = _restore(checkpoint, T2D_KIND, net, cfg, opts, order, "train_texture2disp()", digest)
    end = cfg.epochs if stop_after is None else min(cfg.epochs, int(stop_after))
    net.train()
    with _global_rng(ck, cfg.seed):
        for epoch in progress(range(start, end), desc="texture2disp", total=max(0, end - start)):
            perm = torch.randperm(n, generator=order)
            sums: dict[str, float] = {}
            steps = 0
            for b in range(0, n, cfg.batch_size):
                idx = perm[b:b + cfg.batch_size]
                xb, lb, hb = x[idx], y_low[idx], y_high[idx]
                if crop is not None:
                    r0 = int(torch.randint(0, x.shape[2] - crop + 1, (1,), generator=order))
                    c0 = int(torch.randint(0, x.shape[3] - crop + 1, (1,), generator=order))
                    xb, lb, hb = (t[:, :, r0:r0 + crop, c0:c0 + crop] for t in (xb, lb, hb))
                if cfg.flip and float(torch.rand(1, generator=order)) < 0.5:
                    xb, lb, hb = (t.flip(-1) for t in (xb, lb, hb))
                f_low, f_high = net(xb)
                # discriminators: real vs detached fake
                for p in net.discriminators():
                    p.requires_grad_(True)
                opt_d.zero_grad(set_to_none=True)
                loss_d = discriminator_loss(net, xb, lb, hb, f_low, f_high)
                loss_d.backward()
                opt_d.step()
                # generators: adversarial + lambda L1 (discriminators frozen)
                for p in net.discriminators():
                    p.requires_grad_(False)
                opt_g.zero_grad(set_to_none=True)
                loss_g, parts = generator_loss(net, xb, lb, hb, f_low, f_high)
                loss_g.backward()
                opt_g.step()
                if avg is not None:
                    avg.update()
                parts["d"] = float(loss_d.detach())
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + v
                steps += 1
            for p in net.discriminators():
                p.requires_grad_(True)
            history.append({"epoch": epoch + 1, **{k: v / steps for k, v in sums.items()}})
            if checkpoint is not None:
                _save(checkpoint, T2D_KIND, net, cfg, opts, order, epoch + 1, history, digest)
    if avg is not None:
        avg.copy_to_params()                  # the checkpoint keeps the raw weights to resume from
    return history


def train_superres(net, hr_maps, cfg: SRTrainConfig = SRTrainConfig(), checkpoint=None,
                   stop_after: int | None = None) -> list[dict]:
    """Train the SR network on random (patch, 4 patch) pairs from HR maps (4.5).

    hr_maps: sequence of (H, W) high-resolution maps in the network's units (the encoded
        band, 64 D_H); each is box-downsampled by ``scale`` for its inputs.
    checkpoint, stop_after: as in :func:`train_texture2disp`.
    Returns the per-epoch mean MSE.
    """
    torch = _torch()
    maps = [np.asarray(m, dtype=np.float32) for m in hr_maps]
    check(len(maps) >= 1, "train_superres()", "hr_maps", "at least one map", len(maps))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    digest = data_digest(*maps)
    ck, start, history = _restore(checkpoint, SR_KIND, net, cfg, {"opt": opt}, gen, "train_superres()", digest)
    end = cfg.epochs if stop_after is None else min(cfg.epochs, int(stop_after))
    net.train()
    with _global_rng(ck, cfg.seed):
        for epoch in progress(range(start, end), desc="superres", total=max(0, end - start)):
            total = 0.0
            for _ in range(cfg.steps_per_epoch):
                k = int(torch.randint(0, len(maps), (1,), generator=gen))
                lo, hi = sample_pairs(maps[k], cfg.batch_size, net.cfg, generator=gen)
                opt.zero_grad(set_to_none=True)
                loss = torch.mean((net(lo) - hi) ** 2)
                loss.backward()
                opt.step()
                total += float(loss.detach())
            history.append({"epoch": epoch + 1, "mse": total / cfg.steps_per_epoch})
            if checkpoint is not None:
                _save(checkpoint, SR_KIND, net, cfg, {"opt": opt}, gen, epoch + 1, history, digest)
    return history


# ----------------------------------------------------------------------------- the model bundle
def _sr_config(st: Settings, n_in: int) -> superres.SRConfig:
    patch = min(st.sr_patch, n_in)
    return superres.SRConfig(scale=st.scale, widths=(32, 16), patch=patch, overlap=min(st.sr_overlap, patch // 4))


def _t2d_config(st: Settings) -> texture2disp.T2DConfig:
    return texture2disp.T2DConfig(depth=4, ngf=st.t2d_width, max_width=8 * st.t2d_width, ndf=8, n_disc_layers=2,
                                  dropout=0.0, encoding_low_scale_mm=st.t2d_low_scale_mm,
                                  lambda_l1=st.t2d_lambda_l1)


def hr_split_size(scale: int) -> int:
    """The D_L / D_H split width of the training targets: an odd width of about three SR input texels."""
    k = 3 * scale
    return k + 1 if k % 2 == 0 else k


def atlas_prior(total: np.ndarray, scale: int, stat: str = "mean") -> np.ndarray:
    """The atlas prior (:attr:`vhr.meso.settings.Settings.prior`) of (N, H, W) training maps (mm):
    their per-texel ``stat`` (:attr:`vhr.meso.settings.Settings.prior_stat`) low-passed to about
    three input texels (:func:`hr_split_size`): the statistic's finer detail is the training
    identities' own pores. (H, W) float32."""
    check(stat in PRIOR_STATS, "atlas_prior()", "stat", " or ".join(map(repr, PRIOR_STATS)), stat)
    m = np.median(total, axis=0) if stat == "median" else np.asarray(total).mean(0)
    return separation.split(m.astype(np.float32), hr_split_size(scale)).low


def input_targets(total: np.ndarray, prior: np.ndarray, scale: int) -> np.ndarray:
    """Texture2Disp's (N, H / scale, W / scale) targets: the (N, H, W) maps less the prior, box-downsampled."""
    return area_down((total - prior).transpose(1, 2, 0), scale).transpose(2, 0, 1)


def t2d_train_config(st: Settings, single: bool = False) -> T2DTrainConfig:
    """The :class:`T2DTrainConfig` of :func:`train_model` for ``st`` (``single``: split size 1)."""
    return T2DTrainConfig(epochs=st.t2d_epochs, seed=st.seed, split_size=1 if single else 3, batch_size=st.t2d_batch,
                          crop=st.t2d_crop, flip=st.t2d_flip, lr=st.t2d_lr, ema=st.t2d_ema)


def train_model(data: dict, out, st: Settings, single: bool = False, spent_s: float = 0.0) -> dict:
    """Train Texture2Disp (+ SR unless ``single``) on a :func:`vhr.meso.dataset.load_split`
    dict; save a bundle (:func:`vhr.meso.model.load_model` reads it).

    Resumable: the loops checkpoint every epoch beside ``out`` (``<out>.t2d.train``,
    ``<out>.sr.train``); a rerun continues them. ``single``: the ablation, one branch on
    the unseparated displacement (split size 1: D_L = D, D_H = 0), no SR network.
    ``spent_s``: training seconds already spent on these checkpoints by earlier calls, added to
    the bundle's ``train_s`` (:func:`vhr.meso.seeds.train_seed` passes a reused bundle's own).
    Returns the bundle's metadata.
    """
    torch = _torch()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_in = data["tex_in"].shape[1]
    prior = atlas_prior(data["total"], st.scale, st.prior_stat) if st.prior else np.zeros(data["total"].shape[1:], np.float32)
    target = data["total"] - prior
    disp_in = input_targets(data["total"], prior, st.scale)
    cfg = _t2d_config(st)
    net = texture2disp.build(cfg, seed=st.seed)
    tcfg = t2d_train_config(st, single)
    t0 = time.perf_counter()
    hist = train_texture2disp(net, data["tex_in"], disp_in, tcfg, checkpoint=f"{out}.t2d.train")
    payload = {"kind": MODEL_KIND, "format": 1, "single": bool(single), "settings": asdict(st),
               "input_size": int(n_in), "output_size": int(n_in * st.scale), "window": list(data["window"]),
               "atlas_res": int(data["atlas_res"]), "mm_per_texel": data["mm_per_texel"],
               "prior_mm": torch.from_numpy(prior),
               "t2d": {"config": asdict(cfg), "state": net.state_dict()}, "t2d_history": hist[-1:] if hist else []}
    if not single:
        scfg = _sr_config(st, n_in)
        sr = superres.build(scfg, seed=st.seed)
        size = hr_split_size(st.scale)
        maps = [cfg.encoding.encode_high(separation.split(d, size).high) for d in target]
        scfg_t = SRTrainConfig(epochs=st.sr_epochs, steps_per_epoch=st.sr_steps, batch_size=st.sr_batch,
                               seed=st.seed)
        shist = train_superres(sr, maps, scfg_t, checkpoint=f"{out}.sr.train")
        payload["sr"] = {"config": asdict(scfg), "state": sr.state_dict()}
        payload["sr_history"] = shist[-1:] if shist else []
    payload["train_s"] = float(spent_s) + time.perf_counter() - t0
    with atomic_path(out) as tmp:
        torch.save(payload, tmp)
    return {k: v for k, v in payload.items() if k not in ("t2d", "sr", "prior_mm")}
