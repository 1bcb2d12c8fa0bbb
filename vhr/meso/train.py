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
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.meso import separation
from vhr.meso.texture2disp import _torch, discriminator_loss, generator_loss, read_checkpoint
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
    """

    epochs: int = 200
    lr: float = 2e-4
    betas: tuple[float, float] = (0.5, 0.999)
    batch_size: int = 1
    seed: int = 0
    split_size: int | None = None
    crop: int | None = None
    flip: bool = False

    def __post_init__(self) -> None:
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


def _resume(path, kind: str, net, train_cfg, where: str):
    ck = read_checkpoint(path, kind, where)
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


def _save(path, payload: dict) -> None:
    torch = _torch()
    from vhr.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def prepare_texture2disp(textures: np.ndarray, disps_mm: np.ndarray, enc: separation.Encoding,
                         split_size: int | None = None):
    """Tensors (x (N, 3, H, W) in [-1, 1], e_L (N, 1, H, W), e_H (N, 1, H, W)) from textures
    (N, H, W, 3) in [0, 1] and displacement maps (N, H, W) in mm."""
    torch = _torch()
    from vhr.meso.texture2disp import texture_to_tensor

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


T2D_KIND = "vhr.meso.train.Texture2Disp"
SR_KIND = "vhr.meso.train.SuperRes"


def train_texture2disp(net, textures: np.ndarray, disps_mm: np.ndarray, cfg: T2DTrainConfig = T2DTrainConfig(),
                       checkpoint=None, stop_after: int | None = None) -> list[dict]:
    """Train both branches of a Texture2Disp network (pix2pix, 4.4) on texture/displacement pairs.

    checkpoint: a file path; if it exists the run resumes from it (same architecture and
        settings, ``epochs`` may grow), and it is rewritten after every epoch.
    stop_after: stop after this many epochs in total (to test interruptions).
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
    start, history = 0, []
    ck = None
    if checkpoint is not None and Path(checkpoint).exists():
        ck = _resume(checkpoint, T2D_KIND, net, cfg, "train_texture2disp()")
        net.load_state_dict(ck["model"])
        opt_g.load_state_dict(ck["opt_g"])
        opt_d.load_state_dict(ck["opt_d"])
        order.set_state(ck["rng_order"])
        start, history = int(ck["epoch"]), list(ck["history"])
    end = cfg.epochs if stop_after is None else min(cfg.epochs, int(stop_after))
    net.train()
    with torch.random.fork_rng(devices=[]):
        if ck is not None:
            torch.set_rng_state(ck["rng_torch"])
        else:
            torch.manual_seed(cfg.seed)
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
                parts["d"] = float(loss_d.detach())
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + v
                steps += 1
            for p in net.discriminators():
                p.requires_grad_(True)
            history.append({"epoch": epoch + 1, **{k: v / steps for k, v in sums.items()}})
            if checkpoint is not None:
                _save(checkpoint, {
                    "kind": T2D_KIND, "model_config": asdict(net.cfg), "train_config": asdict(cfg),
                    "model": net.state_dict(), "opt_g": opt_g.state_dict(), "opt_d": opt_d.state_dict(),
                    "rng_torch": torch.get_rng_state(), "rng_order": order.get_state(),
                    "epoch": epoch + 1, "history": history})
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
    from vhr.meso.superres import sample_pairs

    maps = [np.asarray(m, dtype=np.float32) for m in hr_maps]
    check(len(maps) >= 1, "train_superres()", "hr_maps", "at least one map", len(maps))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, history = 0, []
    ck = None
    if checkpoint is not None and Path(checkpoint).exists():
        ck = _resume(checkpoint, SR_KIND, net, cfg, "train_superres()")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        gen.set_state(ck["rng_order"])
        start, history = int(ck["epoch"]), list(ck["history"])
    end = cfg.epochs if stop_after is None else min(cfg.epochs, int(stop_after))
    net.train()
    with torch.random.fork_rng(devices=[]):
        if ck is not None:
            torch.set_rng_state(ck["rng_torch"])
        else:
            torch.manual_seed(cfg.seed)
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
                _save(checkpoint, {
                    "kind": SR_KIND, "model_config": asdict(net.cfg), "train_config": asdict(cfg),
                    "model": net.state_dict(), "opt": opt.state_dict(), "rng_torch": torch.get_rng_state(),
                    "rng_order": gen.get_state(), "epoch": epoch + 1, "history": history})
    return history
