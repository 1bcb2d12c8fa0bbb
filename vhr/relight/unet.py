"""The reflectance-field U-Net of the seed's section 5.2.2 (figure 5.1).

Encoder: ``depth`` blocks. Block 0 is a 7x7 convolution with a leaky ReLU and no batch
norm; blocks 1 .. depth-1 are a 3x3 convolution, batch norm, leaky ReLU and a blur
pooling (Zhang 2019, "Making convolutional networks shift-invariant again": a fixed
[1, 2, 1] x [1, 2, 1] / 16 binomial low-pass, then stride 2) that halves the
resolution; channels grow as ``min(base_width * 2^i, max_width)``.

Decoder: ``depth`` blocks. Blocks 1 .. depth-1 are a bilinear 2x upsampling, a 3x3
convolution, batch norm and ReLU, and end by concatenating the encoder activation of the
same resolution (the skip connection); the last block is a 3x3 convolution followed by a
sigmoid that outputs ``out_conditions * channels`` maps, returned as
(B, out_conditions, channels, H, W).

Resolution: the first (7x7) block keeps full resolution, so a network of depth N halves
the resolution N - 1 times and needs H and W divisible by ``2^(N-1)``; with the seed's
depth 10 the 512x512 crops of 5.2.1 reach exactly a 1x1 bottleneck (a blur pooling in
all 10 blocks would need 1024x1024 input). Inputs of another size raise
:class:`~vhr.errors.InputError` (no silent padding: pad or crop the crops yourself, the
seed pads its crops to 512x512).

Output stride (an option of vhr, not the seed's; ``UNetConfig.output_stride``): with the
quotient head the whole network can run at 1/2 or 1/4 of the frame's resolution, its
input the frame's pixels folded into channels (``pixel_unshuffle``), the quotient maps
upsampled bilinearly and multiplied by the full-resolution frame. The quotient
OLAT_i / frame cancels the albedo and texture, which come from the frame itself; what is
left, how each light changes the shading, varies more slowly. At 512 x 512 the
full-resolution level is most of the cost on a CPU (its 123 head maps, their sigmoid and
sum are memory traffic, not arithmetic); ``benchmarks/relight_infer.py`` times both.

Checkpoints (:func:`save_unet`, :func:`load_unet`) store the :class:`UNetConfig` beside
the weights; loading into a network of another architecture raises InputError naming
the fields that differ.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields

from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.relight import require_torch

torch = require_torch()
nn = torch.nn
F = torch.nn.functional

__all__ = ["UNetConfig", "UNet", "BlurPool2d", "save_unet", "load_unet", "inference_copy", "CHECKPOINT_KIND"]

CHECKPOINT_KIND = "vhr.relight.unet"
CHECKPOINT_FORMAT = 1
OUTPUTS = ("olat", "ratio")


@dataclass(frozen=True)
class UNetConfig:
    """Architecture of :class:`UNet` (section 5.2.2).

    Attributes
    ----------
    depth: encoder blocks = decoder blocks (seed: 10). H and W must be divisible by
        ``2^(depth-1)``.
    base_width: channels of the first block; block i has ``min(base_width 2^i, max_width)``.
    max_width: channel cap.
    in_conditions: lighting conditions in the input (1: the flat-lit interview frame);
        input tensor (B, in_conditions * channels, H, W).
    out_conditions: OLAT conditions predicted (seed: 41); output
        (B, out_conditions, channels, H, W) in (0, 1).
    channels: colour channels per condition (3).
    negative_slope: slope of the encoder's leaky ReLU.
    output: ``"olat"`` (the seed's 5.2.2: the sigmoid is the OLAT image) or ``"ratio"``
        (the sigmoid times ``ratio_max`` is a per-pixel, per-channel quotient
        OLAT_i / frame and the network returns it times the input frame, so the frame's
        own detail passes through and the network predicts only how each light changes
        it; see :meth:`UNet.forward`). Needs ``in_conditions == 1``.
    ratio_max: the largest quotient the ``"ratio"`` head can output (its sigmoid's scale).
    head_kernel: kernel size of the last convolution (seed: 3; 1 costs a ninth: at full
        resolution with 123 outputs it is most of the network's arithmetic).
    output_stride: 1 (the seed) or 2, 4: with the ``"ratio"`` head, the network runs at
        1/output_stride of the frame's resolution (its input the frame's pixels folded
        into channels by ``pixel_unshuffle``, so no pixel is dropped) and predicts the
        quotient maps there; they are upsampled bilinearly to the frame and multiply it.
        The frame's own detail still comes from the frame; only how each light changes
        it is predicted at the coarser grid. H and W must then be divisible by
        ``output_stride * 2^(depth-1)``.
    """

    depth: int = 10  # encoder / decoder blocks (seed 10)
    base_width: int = 32  # channels of the first block
    max_width: int = 512  # channel cap
    in_conditions: int = 1  # input images (1: the frame)
    out_conditions: int = 41  # predicted OLAT conditions
    channels: int = 3  # colour channels per condition
    negative_slope: float = 0.2  # encoder leaky ReLU
    output: str = "olat"  # "olat" (seed) or "ratio"
    ratio_max: float = 1.0  # "ratio" head scale
    head_kernel: int = 3  # last convolution (seed 3)
    output_stride: int = 1  # quotient maps at 1/output_stride of the frame (1: the seed)

    def __post_init__(self):
        where = "UNetConfig()"
        check(isinstance(self.depth, int) and self.depth >= 1, where, "depth", "an int >= 1",
              self.depth)
        check(isinstance(self.base_width, int) and self.base_width >= 1, where, "base_width",
              "an int >= 1", self.base_width)
        check(isinstance(self.max_width, int) and self.max_width >= self.base_width, where,
              "max_width", f"an int >= base_width ({self.base_width})", self.max_width)
        for name in ("in_conditions", "out_conditions", "channels"):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, where, name, "an int >= 1", v)
        check(self.negative_slope >= 0, where, "negative_slope", ">= 0", self.negative_slope)
        check(self.output in OUTPUTS, where, "output", f"one of {OUTPUTS}", self.output)
        check(self.output != "ratio" or self.in_conditions == 1, where, "in_conditions",
              "1 with output='ratio' (the quotient multiplies the one input frame)", self.in_conditions)
        check(float(self.ratio_max) > 0, where, "ratio_max", "> 0", self.ratio_max)
        check(self.head_kernel in (1, 3, 5), where, "head_kernel", "1, 3 or 5", self.head_kernel)
        check(self.output_stride in (1, 2, 4), where, "output_stride", "1, 2 or 4", self.output_stride)
        check(self.output_stride == 1 or self.output == "ratio", where, "output_stride",
              "1 with output='olat' (only quotient maps are predicted at a coarser grid)", self.output_stride)

    @property
    def widths(self) -> tuple[int, ...]:
        """Channels of encoder block i, i = 0 .. depth-1."""
        return tuple(min(self.base_width * 2 ** i, self.max_width) for i in range(self.depth))

    @property
    def multiple(self) -> int:
        """H and W must be divisible by this (``output_stride * 2^(depth-1)``)."""
        return self.output_stride * 2 ** (self.depth - 1)


class BlurPool2d(nn.Module):
    """Anti-aliased downsampling (Zhang 2019): binomial [1, 2, 1]^2 / 16 low-pass, stride 2.

    Depthwise and fixed (a non-persistent buffer, not a parameter); reflect padding.
    (B, C, H, W) -> (B, C, ceil(H/2), ceil(W/2)).
    """

    def __init__(self, channels: int):
        super().__init__()
        k = torch.tensor([1.0, 2.0, 1.0])
        k2 = (k[:, None] * k[None, :]) / 16.0
        self.register_buffer("kernel", k2.expand(channels, 1, 3, 3).clone(), persistent=False)
        self.channels = channels

    def forward(self, x):
        pad = "reflect" if min(x.shape[-2:]) > 1 else "replicate"
        x = F.pad(x, (1, 1, 1, 1), mode=pad)
        return F.conv2d(x, self.kernel.to(x.dtype), stride=2, groups=self.channels)


class UNet(nn.Module):
    """Input frame (B, in_conditions*channels, H, W) -> OLAT set (B, C, channels, H, W).

    See the module docstring for the blocks; ``config`` is a :class:`UNetConfig`. With
    ``output="ratio"`` the sigmoid maps s (B, C, channels, H, W) become
    ``OLAT = ratio_max * s * x``: the quotient-image form of the same network (an
    option of vhr, not the seed's: with a few exemplars and a short CPU schedule the
    direct form must relearn the albedo and texture of every frame through the
    bottleneck, the quotient form carries them from the input).
    """

    def __init__(self, config: UNetConfig | None = None):
        super().__init__()
        self.config = cfg = config or UNetConfig()
        w = cfg.widths
        cin = cfg.in_conditions * cfg.channels * cfg.output_stride ** 2
        slope = cfg.negative_slope
        enc = [nn.Sequential(nn.Conv2d(cin, w[0], 7, padding=3), nn.LeakyReLU(slope))]
        for i in range(1, cfg.depth):
            enc.append(nn.Sequential(
                nn.Conv2d(w[i - 1], w[i], 3, padding=1, bias=False), nn.BatchNorm2d(w[i]),
                nn.LeakyReLU(slope), BlurPool2d(w[i])))
        self.encoder = nn.ModuleList(enc)
        dec = []
        for j in range(cfg.depth - 1, 0, -1):
            c_in = w[j] if j == cfg.depth - 1 else 2 * w[j]
            dec.append(nn.Sequential(
                nn.Conv2d(c_in, w[j - 1], 3, padding=1, bias=False), nn.BatchNorm2d(w[j - 1]),
                nn.ReLU()))
        self.decoder = nn.ModuleList(dec)
        c_last = 2 * w[0] if cfg.depth > 1 else w[0]
        self.head = nn.Conv2d(c_last, cfg.out_conditions * cfg.channels, cfg.head_kernel,
                              padding=cfg.head_kernel // 2)

    def check_input(self, x) -> None:
        """Raise InputError unless ``x`` is (B, in_conditions*channels, H, W) with H, W % 2^(depth-1) == 0."""
        cfg = self.config
        cin = cfg.in_conditions * cfg.channels
        check(x.ndim == 4 and x.shape[1] == cin, "UNet.forward()", "x",
              f"of shape (B, {cin}, H, W)", tuple(x.shape))
        h, w = x.shape[-2:]
        check(h % cfg.multiple == 0 and w % cfg.multiple == 0, "UNet.forward()", "x",
              f"of H and W divisible by output_stride * 2^(depth-1) = {cfg.multiple} for depth {cfg.depth}, "
              f"output_stride {cfg.output_stride} (pad or crop the input)", tuple(x.shape))

    def _decode(self, x):
        """The decoder's last activation (B, 2 * widths[0], H, W), the head's input."""
        self.check_input(x)
        cfg = self.config
        skips = []
        h = F.pixel_unshuffle(x, cfg.output_stride) if cfg.output_stride > 1 else x
        for block in self.encoder:
            h = block(h)
            skips.append(h)
        d = skips[-1]
        for k, block in enumerate(self.decoder):
            skip = skips[cfg.depth - 2 - k]
            d = F.interpolate(d, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            d = torch.cat([block(d), skip], dim=1)
        return d

    def _upsample(self, m, x):
        """Maps ``m`` at the network's grid to the frame ``x``'s (bilinear; identity at stride 1)."""
        if self.config.output_stride == 1:
            return m
        return F.interpolate(m, size=x.shape[-2:], mode="bilinear", align_corners=False)

    def forward(self, x):
        cfg = self.config
        out = self._upsample(torch.sigmoid(self.head(self._decode(x))), x)
        b, _, hh, ww = out.shape
        out = out.reshape(b, cfg.out_conditions, cfg.channels, hh, ww)
        if cfg.output == "ratio":   # OLAT_i = frame * r_i, r_i in (0, ratio_max)
            out = out * (cfg.ratio_max * x[:, None])
        return out

    def relit(self, x, weights):
        """``sum_i weights[i, k] OLAT_i[k]`` (eq. 5.3) of the predicted OLAT set, (B, channels, H, W).

        weights: (out_conditions, channels), or (B, out_conditions, channels) per image.
        Equals ``einsum("bik,bikhw->bkhw", weights, forward(x))`` without forming the
        (B, C, channels, H, W) set: the head's maps, channels-last, times a
        block-diagonal (C * channels, channels) weight matrix in one batched product
        (the ``"ratio"`` head's factor ``ratio_max * x`` applied once, to the sum; with
        ``output_stride`` > 1 the sum is formed at the network's grid and upsampled once,
        which equals upsampling every map because bilinear interpolation is linear)."""
        cfg = self.config
        b = x.shape[0]
        w = torch.as_tensor(weights, dtype=x.dtype, device=x.device)
        check(w.shape[-2:] == (cfg.out_conditions, cfg.channels) and w.ndim in (2, 3)
              and (w.ndim == 2 or w.shape[0] == b), "UNet.relit()", "weights",
              f"of shape ({cfg.out_conditions}, {cfg.channels}) or ({b}, {cfg.out_conditions}, {cfg.channels})",
              tuple(w.shape))
        s = torch.sigmoid(self.head(self._decode(x)))                    # (B, C * ch, H, W)
        _, n, hh, ww = s.shape
        wb = (w.expand(b, *w.shape[-2:])[..., None] * torch.eye(cfg.channels, dtype=x.dtype, device=x.device))
        s = s.permute(0, 2, 3, 1).reshape(b, hh * ww, n)                # a view when s is channels-last
        out = torch.bmm(s, wb.reshape(b, n, cfg.channels)).reshape(b, hh, ww, cfg.channels).permute(0, 3, 1, 2)
        out = self._upsample(out, x)
        if cfg.output == "ratio":
            out = out * (cfg.ratio_max * x)
        return out


def inference_copy(model: UNet, channels_last: bool = True) -> UNet:
    """A copy of ``model`` for inference (seed 5.2.4): eval mode, each convolution's batch norm
    folded into its weights and bias (the same function up to float rounding), and the
    weights channels-last (feed it channels-last input: ``x.contiguous(memory_format=
    torch.channels_last)``). The copy cannot be trained or saved as a checkpoint."""
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    m = copy.deepcopy(model).eval()
    for seq in [*m.encoder, *m.decoder]:
        mods = list(seq)
        for i in range(len(mods) - 1):
            if isinstance(mods[i], nn.Conv2d) and isinstance(mods[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(mods[i], mods[i + 1])
                seq[i + 1] = nn.Identity()
    for p in m.parameters():
        p.requires_grad_(False)
    return m.to(memory_format=torch.channels_last) if channels_last else m


def checkpoint_dict(model: UNet) -> dict:
    """The dictionary :func:`save_unet` writes: kind, format, config, state_dict."""
    return {"kind": CHECKPOINT_KIND, "format": CHECKPOINT_FORMAT,
            "config": asdict(model.config), "state_dict": model.state_dict()}


def save_unet(model: UNet, path: str | os.PathLike) -> None:
    """Write ``model`` with its config to ``path`` (atomic)."""
    with atomic_path(path) as tmp:
        torch.save(checkpoint_dict(model), tmp)


def _config_from(ckpt: object, where: str) -> UNetConfig:
    if not (isinstance(ckpt, dict) and ckpt.get("kind") == CHECKPOINT_KIND
            and isinstance(ckpt.get("config"), dict) and "state_dict" in ckpt):
        raise InputError(f"{where}: 'checkpoint' must be a vhr U-Net checkpoint "
                         f"(kind {CHECKPOINT_KIND!r}), got {type(ckpt).__name__} "
                         f"with keys {sorted(ckpt)[:6] if isinstance(ckpt, dict) else '-'}")
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{where}: 'checkpoint' must have format {CHECKPOINT_FORMAT}, "
                         f"got {ckpt.get('format')!r}")
    names = {f.name for f in fields(UNetConfig)}
    unknown = set(ckpt["config"]) - names
    if unknown:
        raise InputError(f"{where}: 'checkpoint' config must have fields of UNetConfig, "
                         f"got unknown {sorted(unknown)}")
    return UNetConfig(**ckpt["config"])


def load_state_checked(model: UNet, ckpt: dict, where: str = "load_unet()") -> UNet:
    """Load a checkpoint dict into ``model``; InputError if the architectures differ."""
    saved = _config_from(ckpt, where)
    if saved != model.config:
        diff = {f.name: (getattr(saved, f.name), getattr(model.config, f.name))
                for f in fields(UNetConfig) if getattr(saved, f.name) != getattr(model.config, f.name)}
        raise InputError(f"{where}: 'checkpoint' must have the network's architecture; "
                         f"fields differ (saved, expected): {diff}")
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise InputError(f"{where}: 'checkpoint' state_dict must match its config "
                         f"{saved}, got: {str(exc).splitlines()[0]}") from exc
    return model


def load_unet(path: str | os.PathLike, config: UNetConfig | None = None,
              map_location: str = "cpu") -> UNet:
    """Load a network saved by :func:`save_unet`.

    ``config``: the architecture the caller expects; a checkpoint of another one raises
    InputError naming the differing fields. None builds the saved architecture.
    """
    where = "load_unet()"
    if not os.path.exists(path):
        raise InputError(f"{where}: 'path' must be an existing checkpoint file, got {str(path)!r}")
    ckpt = torch.load(path, map_location=map_location, weights_only=True)
    model = UNet(config or _config_from(ckpt, where))
    return load_state_checked(model, ckpt, where)
