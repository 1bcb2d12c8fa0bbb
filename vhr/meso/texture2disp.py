"""Texture2Disp: texture -> medium and high frequency displacement by two pix2pix branches (seed 4.4).

Seed 4.4: "We adopt the state-of-the-art image-to-image translation network using a
conditional GAN and U-net architecture with skip connections [pix2pix] ... a patch-based
discriminator ... Our texture-to-displacement network consists of two branches, each
fulfilled by the image-to-image translation network. The two subnetworks infer the
medium and high frequency displacement maps from the same input texture."

Architecture (pix2pix, Isola et al. 2017), sizes set by :class:`T2DConfig`:

* generator: a U-Net of ``depth`` down blocks (4x4 conv, stride 2, LeakyReLU 0.2, norm
  except on the first and the innermost) and ``depth`` up blocks (ReLU, 4x4 transposed
  conv, stride 2, norm, dropout on the innermost ``n_dropout`` ones), each up block's
  output concatenated with the mirror down block's (skips); widths ``ngf * 2**k`` capped at
  ``max_width``. Input: the texture mapped from [0, 1] to [-1, 1]. Output: the encoded band
  (:class:`vhr.meso.separation.Encoding`): the medium branch ends in a sigmoid (the seed's
  sigmoid encoding of D_L), the high branch is linear (64 D_H is not bounded).
* discriminator: PatchGAN on (texture, encoded band): ``n_disc_layers`` 4x4 stride-2
  convs from ``ndf`` channels, one stride-1 conv, a 1-channel logit map (70x70 receptive
  field for 3 layers).
* loss (generator): ``BCE(D(x, G(x)), 1) + lambda_l1 * |G(x) - y|_1``; discriminator:
  ``(BCE(D(x, y), 1) + BCE(D(x, G(x)), 0)) / 2`` (:func:`generator_loss`,
  :func:`discriminator_loss`).

Normalization: pix2pix uses batch norm with batches of one image, i.e. instance norm,
and keeps the test batch's statistics at test time; ``norm="instance"`` (the default)
gives exactly that in both training and eval mode.

The full size (``depth=8, ngf=64``) is pix2pix's 256x256 generator; a small one
(``depth=4, ngf=8``) trains at 128x128 on a CPU. Torch is imported lazily: without it the
functions raise an ImportError naming the ``vhr[torch]`` extra.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.meso.separation import Encoding

TORCH_HINT = "vhr.meso needs PyTorch for its networks: pip install 'vhr[torch]'"


def _torch():
    """Import torch or raise ImportError naming the extra."""
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - torch is present in the dev venv
        raise ImportError(TORCH_HINT) from exc
    return torch


@dataclass(frozen=True)
class T2DConfig:
    """Architecture of :class:`Texture2Disp` (both branches share it).

    Attributes
    ----------
    in_channels: texture channels (3).
    depth: U-Net levels; inputs must be multiples of 2**depth (8 for 256x256 pix2pix).
    ngf: generator width of the first level.
    max_width: cap on the generator widths (512 in pix2pix).
    ndf: discriminator width of the first layer.
    n_disc_layers: stride-2 layers of the PatchGAN (3: 70x70 receptive field).
    norm: "batch" (pix2pix), "instance" or "none".
    dropout: dropout probability in the innermost ``n_dropout`` up blocks (0.5 in pix2pix).
    n_dropout: how many up blocks (from the innermost) use dropout.
    lambda_l1: weight of the L1 term (100 in pix2pix).
    encoding_high_gain, encoding_low_scale_mm: the band encoding (4.6).
    """

    in_channels: int = 3  # texture channels
    depth: int = 8  # U-Net levels
    ngf: int = 64  # generator width, first level
    max_width: int = 512  # generator width cap (pix2pix 512)
    ndf: int = 64  # discriminator width, first layer
    n_disc_layers: int = 3  # PatchGAN stride-2 layers (3: 70x70)
    norm: str = "instance"  # "batch" (pix2pix), "instance" or "none"
    dropout: float = 0.5  # in the innermost n_dropout up blocks
    n_dropout: int = 3  # up blocks with dropout
    lambda_l1: float = 100.0  # L1 weight (pix2pix 100)
    encoding_high_gain: float = 64.0  # band encoding, seed 4.6
    encoding_low_scale_mm: float = 1.0  # band encoding, seed 4.6

    def __post_init__(self) -> None:
        w = "T2DConfig()"
        check(self.in_channels >= 1, w, "in_channels", ">= 1", self.in_channels)
        check(1 <= self.depth <= 10, w, "depth", "in [1, 10]", self.depth)
        check(self.ngf >= 1, w, "ngf", ">= 1", self.ngf)
        check(self.max_width >= self.ngf, w, "max_width", f">= ngf ({self.ngf})", self.max_width)
        check(self.ndf >= 1, w, "ndf", ">= 1", self.ndf)
        check(0 <= self.n_disc_layers <= 6, w, "n_disc_layers", "in [0, 6]", self.n_disc_layers)
        check(self.norm in ("batch", "instance", "none"), w, "norm", "'batch', 'instance' or 'none'", self.norm)
        check(0.0 <= self.dropout < 1.0, w, "dropout", "in [0, 1)", self.dropout)
        check(self.n_dropout >= 0, w, "n_dropout", ">= 0", self.n_dropout)
        check(self.lambda_l1 >= 0, w, "lambda_l1", ">= 0", self.lambda_l1)

    @property
    def multiple(self) -> int:
        """Input sides must be multiples of this (2**depth)."""
        return 2 ** self.depth

    @property
    def encoding(self) -> Encoding:
        return Encoding(high_gain=self.encoding_high_gain, low_scale_mm=self.encoding_low_scale_mm)

    @staticmethod
    def small() -> "T2DConfig":
        """A CPU-trainable size: 4 levels of 8..64 channels, 2-layer PatchGAN."""
        return T2DConfig(depth=4, ngf=8, max_width=64, ndf=8, n_disc_layers=2, dropout=0.0)


def config_from_dict(cls, d: dict, where: str):
    """``cls(**d)`` for a config stored in a checkpoint (lists back to tuples); InputError for
    fields ``cls`` does not have."""
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise InputError(f"{where}: 'config' must have only the fields of {cls.__name__}, got {sorted(unknown)}")
    vals = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
    return cls(**vals)


@functools.cache
def _nn():
    """Build the nn.Module classes once torch is needed."""
    torch = _torch()
    nn = torch.nn

    def norm_layer(kind: str, ch: int):
        if kind == "batch":
            return nn.BatchNorm2d(ch)
        if kind == "instance":
            return nn.InstanceNorm2d(ch, affine=True)
        return nn.Identity()

    class UNet(nn.Module):
        """pix2pix U-Net generator: (B, C_in, H, W) in [-1, 1] -> (B, 1, H, W)."""

        def __init__(self, cfg: T2DConfig, out_act: str):
            super().__init__()
            widths = [min(cfg.ngf * 2 ** k, cfg.max_width) for k in range(cfg.depth)]
            self.down = nn.ModuleList()
            cin = cfg.in_channels
            for k, w in enumerate(widths):
                layers = [] if k == 0 else [nn.LeakyReLU(0.2)]
                layers.append(nn.Conv2d(cin, w, 4, 2, 1, bias=not (0 < k < cfg.depth - 1 and cfg.norm == "batch")))
                if 0 < k < cfg.depth - 1:
                    layers.append(norm_layer(cfg.norm, w))
                self.down.append(nn.Sequential(*layers))
                cin = w
            self.up = nn.ModuleList()
            for k in reversed(range(cfg.depth)):  # k: the level this block outputs to
                inner = k == cfg.depth - 1
                cin = widths[k] if inner else 2 * widths[k]
                if k == 0:
                    layers = [nn.ReLU(), nn.ConvTranspose2d(cin, 1, 4, 2, 1)]
                else:
                    cout = widths[k - 1]
                    layers = [nn.ReLU(), nn.ConvTranspose2d(cin, cout, 4, 2, 1, bias=cfg.norm != "batch"),
                              norm_layer(cfg.norm, cout)]
                    if (cfg.depth - 1 - k) < cfg.n_dropout and cfg.dropout > 0:
                        layers.append(nn.Dropout(cfg.dropout))
                self.up.append(nn.Sequential(*layers))
            self.out_act = out_act

        def forward(self, x):
            skips = []
            for blk in self.down:
                x = blk(x)
                skips.append(x)
            x = skips.pop()
            for n, blk in enumerate(self.up):
                if n > 0:
                    x = torch.cat([x, skips.pop()], dim=1)
                x = blk(x)
            if self.out_act == "sigmoid":
                return torch.sigmoid(x)
            if self.out_act == "tanh":
                return torch.tanh(x)
            return x

    class PatchGAN(nn.Module):
        """PatchGAN on (texture, band): (B, C_in + 1, H, W) -> (B, 1, h, w) logits."""

        def __init__(self, cfg: T2DConfig):
            super().__init__()
            cin = cfg.in_channels + 1
            layers = []
            w = cfg.ndf
            for k in range(cfg.n_disc_layers):
                layers.append(nn.Conv2d(cin, w, 4, 2, 1, bias=k == 0 or cfg.norm != "batch"))
                if k > 0:
                    layers.append(norm_layer(cfg.norm, w))
                layers.append(nn.LeakyReLU(0.2))
                cin, w = w, min(w * 2, 8 * cfg.ndf)
            layers += [nn.Conv2d(cin, w, 4, 1, 1), norm_layer(cfg.norm, w) if cfg.n_disc_layers else nn.Identity(),
                       nn.LeakyReLU(0.2), nn.Conv2d(w, 1, 4, 1, 1)]
            self.net = nn.Sequential(*layers)

        def forward(self, x, y):
            return self.net(torch.cat([x, y], dim=1))

    class Texture2DispNet(nn.Module):
        """Two pix2pix branches: ``low`` (medium, D_L) and ``high`` (D_H), with discriminators."""

        def __init__(self, cfg: T2DConfig):
            super().__init__()
            self.cfg = cfg
            self.gen_low = UNet(cfg, "sigmoid")
            self.gen_high = UNet(cfg, "linear")
            self.disc_low = PatchGAN(cfg)
            self.disc_high = PatchGAN(cfg)

        def forward(self, x):
            """(B, C, H, W) textures in [-1, 1] -> (encoded D_L, encoded D_H), each (B, 1, H, W)."""
            return self.gen_low(x), self.gen_high(x)

        def generators(self):
            return list(self.gen_low.parameters()) + list(self.gen_high.parameters())

        def discriminators(self):
            return list(self.disc_low.parameters()) + list(self.disc_high.parameters())

    return {"UNet": UNet, "PatchGAN": PatchGAN, "Texture2DispNet": Texture2DispNet}


def build(cfg: T2DConfig | None = None, seed: int = 0):
    """A new :class:`Texture2DispNet` (torch module) with weights N(0, 0.02) as pix2pix, seeded."""
    torch = _torch()
    cfg = cfg or T2DConfig()
    gen = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng(devices=[]):  # module construction draws from the global RNG
        net = _nn()["Texture2DispNet"](cfg)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                m.weight.normal_(0.0, 0.02, generator=gen)
                if m.bias is not None:
                    m.bias.zero_()
            elif isinstance(m, (torch.nn.BatchNorm2d, torch.nn.InstanceNorm2d)) and m.weight is not None:
                m.weight.normal_(1.0, 0.02, generator=gen)
                m.bias.zero_()
    return net


def texture_to_tensor(texture: np.ndarray):
    """(H, W, 3) or (N, H, W, 3) linear texture in [0, 1] -> (N, 3, H, W) float32 tensor in [-1, 1]."""
    torch = _torch()
    t = np.asarray(texture, dtype=np.float32)
    if t.ndim == 3:
        t = t[None]
    check(t.ndim == 4, "texture_to_tensor()", "texture", "(H, W, C) or (N, H, W, C)", t.shape)
    return torch.from_numpy(np.ascontiguousarray(t.transpose(0, 3, 1, 2) * 2.0 - 1.0))


def generator_loss(net, x, y_low, y_high, fake_low, fake_high):
    """pix2pix generator loss over both branches: sum of BCE(D(x, G(x)), 1) + lambda_l1 |G(x) - y|_1.

    Returns (loss tensor, dict of float parts ``adv_low, l1_low, adv_high, l1_high``).
    """
    torch = _torch()
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    parts = {}
    total = 0.0
    for name, fake, real, disc in (("low", fake_low, y_low, net.disc_low),
                                   ("high", fake_high, y_high, net.disc_high)):
        logits = disc(x, fake)
        adv = bce(logits, torch.ones_like(logits))
        l1 = torch.mean(torch.abs(fake - real))
        parts[f"adv_{name}"] = float(adv.detach())
        parts[f"l1_{name}"] = float(l1.detach())
        total = total + adv + net.cfg.lambda_l1 * l1
    return total, parts


def discriminator_loss(net, x, y_low, y_high, fake_low, fake_high):
    """pix2pix discriminator loss, both branches: (BCE(D(x, y), 1) + BCE(D(x, G(x)), 0)) / 2, fakes detached."""
    torch = _torch()
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    total = 0.0
    for real, fake, disc in ((y_low, fake_low, net.disc_low), (y_high, fake_high, net.disc_high)):
        lr = disc(x, real)
        lf = disc(x, fake.detach())
        total = total + 0.5 * (bce(lr, torch.ones_like(lr)) + bce(lf, torch.zeros_like(lf)))
    return total


def predict(net, texture: np.ndarray, flip_average: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) texture in [0, 1] -> (D_L, D_H) in mm, each (H, W) float32, at the texture's size.

    The texture is padded (mirrored) to a multiple of 2**depth and the result cropped.
    The networks run in eval mode without gradients; a saturated sigmoid output is
    clipped to [1e-7, 1 - 1e-7] before the logit (|D_L| <= 16.1 low_scale_mm).
    ``flip_average``: also predict from the left-right mirrored texture and average the two
    (mm) after mirroring that one back (test-time augmentation matching training's ``flip``; the
    face chart is mirror-symmetric about its centre column).
    """
    torch = _torch()
    cfg: T2DConfig = net.cfg
    tex = np.asarray(texture, dtype=np.float32)
    check(tex.ndim == 3 and tex.shape[2] == cfg.in_channels, "predict()", "texture",
          f"an (H, W, {cfg.in_channels}) image", tex.shape)
    H, W = tex.shape[:2]
    m = cfg.multiple
    ph, pw = (-H) % m, (-W) % m
    if ph or pw:
        tex = np.pad(tex, ((0, ph), (0, pw), (0, 0)), mode="symmetric")
    x = texture_to_tensor(tex)
    if flip_average:
        x = torch.cat([x, x.flip(-1)])
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            e_low, e_high = net(x)
    finally:
        net.train(was)
    enc = cfg.encoding
    low = enc.decode_low(np.clip(e_low[:, 0].numpy().astype(np.float64), 1e-7, 1 - 1e-7))
    high = enc.decode_high(e_high[:, 0].numpy())
    if flip_average:                                 # the mirrored pass, mirrored back onto the padded grid
        return tuple(0.5 * (a[0] + a[1, :, ::-1])[:H, :W] for a in (low, high))
    return low[0, :H, :W], high[0, :H, :W]


KIND = "vhr.meso.Texture2Disp"


def save_network(net, path, kind: str) -> None:
    """Write a network's weights with its config (``net.cfg``) inside, tagged ``kind`` (atomically)."""
    torch = _torch()

    with atomic_path(path) as tmp:
        torch.save({"kind": kind, "config": asdict(net.cfg), "state": net.state_dict()}, tmp)


def load_network(path, kind: str, config_cls, build_fn, config, where: str):
    """Load a :func:`save_network` checkpoint of ``kind``: the network ``build_fn(cfg)`` with the
    stored ``config_cls`` config and weights; InputError for another kind, or for an
    architecture that is not ``config`` when that is given."""
    ck = read_checkpoint(path, kind, where)
    cfg = config_from_dict(config_cls, ck["config"], where)
    check_config(cfg, config, where)
    net = build_fn(cfg)
    load_state(net, ck["state"], where)
    return net


def save(net, path) -> None:
    """Write the weights with the config inside (atomically)."""
    save_network(net, path, KIND)


def read_checkpoint(path, kind: str, where: str) -> dict:
    """torch.load a vhr checkpoint (weights only) and check its ``kind``."""
    torch = _torch()
    p = Path(path)
    check(p.is_file(), where, "path", "an existing checkpoint file", str(p))
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input
        raise InputError(f"{where}: 'path' must be a vhr checkpoint, got {str(p)!r} ({exc})") from exc
    if not isinstance(ck, dict) or ck.get("kind") != kind:
        got = ck.get("kind") if isinstance(ck, dict) else type(ck).__name__
        raise InputError(f"{where}: 'path' must be a {kind} checkpoint, got {got!r}")
    return ck


def check_config(stored, expected, where: str) -> None:
    """InputError naming the fields where a checkpoint's architecture differs from ``expected``."""
    if expected is not None and stored != expected:
        diff = {k: (getattr(stored, k), getattr(expected, k)) for k in asdict(stored)
                if getattr(stored, k) != getattr(expected, k)}
        raise InputError(f"{where}: 'config' must match the checkpoint's architecture; "
                         f"differs in (stored, requested): {diff}")


def load(path, config: T2DConfig | None = None):
    """Load a :func:`save` checkpoint; the network is built from the config stored in it.

    Raises InputError when the file is not a Texture2Disp checkpoint or when ``config``
    is given and is not the stored architecture.
    """
    return load_network(path, KIND, T2DConfig, build, config, "texture2disp.load()")


def load_state(module, state: dict, where: str) -> None:
    """``module.load_state_dict(state)`` with mismatches reported as InputError."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise InputError(f"{where}: 'state' must fit the network's architecture, got a mismatch ({first})") from exc
