"""Patch-based x4 super-resolution of the high-frequency displacement (seed 4.5).

Seed 4.5: "We build our super-resolution network based upon ... sub-pixel convolution
[ESPCN, Shi et al. 2016]. During the training, we downsample the 4K ground-truth
displacement maps {D_hr} to obtain its corresponding 1K-resolution training set {D_lr}.
We then randomly pick pairs of a 64x64 patch from D_lr and their corresponding 256x256
patch from D_hr ... At test time, we first divide the input image into a regular grid,
with each of the block forming a 64x64 patch image. We then upsample each patch to
256x256 resolution using the super-resolution network. Finally, to ensure consistency
between patch boundaries, we stitch the resulting upsampled patches using image quilting."

Network (:class:`SRConfig`): ESPCN: conv 5x5 (64) tanh, conv 3x3 (32) tanh, conv 3x3
(scale**2), pixel shuffle; replicate padding so the patch size is kept. With
``residual=True`` (default; not in ESPCN) the network predicts the difference to the
bicubic upsampling, which trains much faster from few samples. It works on the encoded
band (64 D_H, :class:`vhr.meso.separation.Encoding`).

The grid (:func:`upscale`) is regular with ``overlap`` texels between neighbouring
64x64 patches (16 by default; the seed gives no number), so the upsampled patches
overlap by ``scale * overlap`` and the quilting cuts have room.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.meso import quilting
from vhr.meso.resample import area_down
from vhr.meso.texture2disp import _torch, load_network, save_network


@dataclass(frozen=True)
class SRConfig:
    """Architecture of the super-resolution network.

    Attributes
    ----------
    scale: upsampling factor (4: 64x64 -> 256x256).
    widths: channels of the hidden layers ((64, 32) in ESPCN).
    kernels: kernel sizes of the layers, one more than ``widths`` ((5, 3, 3)).
    residual: add the bicubic upsampling of the input to the output.
    patch: low-resolution patch side (64).
    overlap: low-resolution overlap between grid patches (16).
    """

    scale: int = 4
    widths: tuple[int, ...] = (64, 32)
    kernels: tuple[int, ...] = (5, 3, 3)
    residual: bool = True
    patch: int = 64
    overlap: int = 16

    def __post_init__(self) -> None:
        w = "SRConfig()"
        object.__setattr__(self, "widths", tuple(int(x) for x in self.widths))
        object.__setattr__(self, "kernels", tuple(int(x) for x in self.kernels))
        check(self.scale >= 2, w, "scale", ">= 2", self.scale)
        check(len(self.widths) >= 1 and min(self.widths) >= 1, w, "widths", "a non-empty tuple of ints >= 1",
              self.widths)
        check(len(self.kernels) == len(self.widths) + 1 and all(k % 2 == 1 for k in self.kernels), w,
              "kernels", f"{len(self.widths) + 1} odd sizes", self.kernels)
        check(self.patch >= 4, w, "patch", ">= 4", self.patch)
        check(0 <= self.overlap < self.patch, w, "overlap", f"in [0, {self.patch})", self.overlap)

    @staticmethod
    def small() -> "SRConfig":
        """A tiny version for tests: (16, 8) channels, 16x16 patches with 4 overlap."""
        return SRConfig(widths=(16, 8), patch=16, overlap=4)


@functools.cache
def _nn():
    torch = _torch()
    nn = torch.nn

    class ESPCN(nn.Module):
        """(B, 1, h, w) -> (B, 1, scale h, scale w)."""

        def __init__(self, cfg: SRConfig):
            super().__init__()
            self.cfg = cfg
            layers = []
            cin = 1
            for w, k in zip(cfg.widths, cfg.kernels[:-1]):
                layers += [nn.Conv2d(cin, w, k, padding=k // 2, padding_mode="replicate"), nn.Tanh()]
                cin = w
            k = cfg.kernels[-1]
            layers += [nn.Conv2d(cin, cfg.scale ** 2, k, padding=k // 2, padding_mode="replicate"),
                       nn.PixelShuffle(cfg.scale)]
            self.net = nn.Sequential(*layers)

        def forward(self, x):
            y = self.net(x)
            if self.cfg.residual:
                y = y + nn.functional.interpolate(x, scale_factor=self.cfg.scale, mode="bicubic",
                                                  align_corners=False)
            return y

    return {"ESPCN": ESPCN}


def build(cfg: SRConfig | None = None, seed: int = 0):
    """A new ESPCN module, seeded (PyTorch's default init drawn from a seeded generator)."""
    torch = _torch()
    cfg = cfg or SRConfig()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        net = _nn()["ESPCN"](cfg)
    if cfg.residual:  # start at the bicubic upsampling: the last layer's output starts at 0
        with torch.no_grad():
            last = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)][-1]
            last.weight.mul_(0.1)
            last.bias.zero_()
    return net


def downsample(hr: np.ndarray, scale: int = 4) -> np.ndarray:
    """Box (area) downsampling of an (H, W) map by ``scale`` (H, W multiples of it): the D_lr of 4.5."""
    hr = np.asarray(hr, dtype=np.float32)
    check(hr.ndim == 2 and hr.shape[0] % scale == 0 and hr.shape[1] % scale == 0, "downsample()", "hr",
          f"an (H, W) map with H, W multiples of {scale}", hr.shape)
    return area_down(hr, scale)


def sample_pairs(hr: np.ndarray, n: int, cfg: SRConfig, generator=None):
    """``n`` random (patch x patch, scale*patch x scale*patch) pairs from one HR map (4.5).

    Returns torch tensors (n, 1, p, p) and (n, 1, s p, s p); positions drawn with the torch
    ``generator`` (so a checkpointed generator state reproduces them).
    """
    torch = _torch()
    hr = np.asarray(hr, dtype=np.float32)
    lr = downsample(hr, cfg.scale)
    p, s = cfg.patch, cfg.scale
    check(min(lr.shape) >= p, "sample_pairs()", "hr", f"at least {p * s} texels a side", hr.shape)
    ys = torch.randint(0, lr.shape[0] - p + 1, (n,), generator=generator).numpy()
    xs = torch.randint(0, lr.shape[1] - p + 1, (n,), generator=generator).numpy()
    lo = np.stack([lr[y:y + p, x:x + p] for y, x in zip(ys, xs)])[:, None]
    hi = np.stack([hr[y * s:(y + p) * s, x * s:(x + p) * s] for y, x in zip(ys, xs)])[:, None]
    return torch.from_numpy(lo), torch.from_numpy(hi)


@dataclass(frozen=True, eq=False)
class Upscaled:
    """Result of :func:`upscale`.

    Attributes
    ----------
    image: (scale H, scale W) float32 stitched result.
    net_s: seconds in the network; quilt_s: seconds in the quilting (wall clock).
    net_cpu_s, quilt_cpu_s: the same in process CPU time.
    n_patches: number of patches.
    """

    image: np.ndarray
    net_s: float
    quilt_s: float
    n_patches: int
    net_cpu_s: float = 0.0
    quilt_cpu_s: float = 0.0


def upscale(net, lr: np.ndarray, batch: int = 64, stitch: str = "quilt") -> Upscaled:
    """Super-resolve an (H, W) map: grid of overlapping patches, network, quilting (4.5).

    ``stitch="quilt"`` cuts the overlaps by minimum-error seams (:mod:`vhr.meso.quilting`);
    ``"average"`` blends them with equal weights (for comparison).
    """

    torch = _torch()
    cfg: SRConfig = net.cfg
    lr = np.asarray(lr, dtype=np.float32)
    check(lr.ndim == 2 and min(lr.shape) >= cfg.patch, "upscale()", "lr",
          f"an (H, W) map, H, W >= {cfg.patch}", lr.shape)
    check(stitch in ("quilt", "average"), "upscale()", "stitch", "'quilt' or 'average'", stitch)
    patches, ys, xs = quilting.cut_patches(lr, cfg.patch, cfg.overlap)
    ny, nx = patches.shape[:2]
    flat = torch.from_numpy(np.ascontiguousarray(patches.reshape(ny * nx, 1, cfg.patch, cfg.patch)))
    t0, c0 = time.perf_counter(), time.process_time()
    was = net.training
    net.eval()
    outs = []
    try:
        with torch.no_grad():
            for k in range(0, len(flat), batch):
                outs.append(net(flat[k:k + batch]).numpy())
    finally:
        net.train(was)
    s, P = cfg.scale, cfg.patch * cfg.scale
    hp = np.concatenate(outs).reshape(ny, nx, P, P)
    t1, c1 = time.perf_counter(), time.process_time()
    shape = (lr.shape[0] * s, lr.shape[1] * s)
    if stitch == "quilt":
        img = quilting.quilt(hp, ys * s, xs * s, shape).image
    else:
        acc = np.zeros(shape, np.float64)
        cnt = np.zeros(shape, np.float64)
        for i in range(ny):
            for j in range(nx):
                acc[ys[i] * s:ys[i] * s + P, xs[j] * s:xs[j] * s + P] += hp[i, j]
                cnt[ys[i] * s:ys[i] * s + P, xs[j] * s:xs[j] * s + P] += 1
        img = (acc / cnt).astype(np.float32)
    t2, c2 = time.perf_counter(), time.process_time()
    return Upscaled(image=img, net_s=t1 - t0, quilt_s=t2 - t1, n_patches=ny * nx, net_cpu_s=c1 - c0,
                    quilt_cpu_s=c2 - c1)


KIND = "vhr.meso.SuperRes"


def save(net, path) -> None:
    """Write the weights with the config inside (atomically)."""
    save_network(net, path, KIND)


def load(path, config: SRConfig | None = None):
    """Load a :func:`save` checkpoint; InputError for another kind or architecture."""
    return load_network(path, KIND, SRConfig, build, config, "superres.load()")
