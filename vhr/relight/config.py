"""Settings of the chapter 5 evaluation (``vhr relight evaluate``): data, network, schedule.

:class:`EvalConfig` gathers the simulated capture (:class:`~vhr.relight.capture.DataConfig`),
the U-Net (:class:`~vhr.relight.unet.UNetConfig`, section 5.2.2) and the schedule
(:class:`~vhr.relight.train.TrainConfig`, section 5.2.3); :func:`default_config` is the
seed's setting, :func:`fast_config` the ``--fast`` one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from vhr.relight.capture import DataConfig

__all__ = ["EvalConfig", "fast_config", "default_config", "cache_root", "HDRIS"]

HDRIS = ("courtyard", "forest", "sunset")


def cache_root() -> Path:
    """``$VHR_CACHE_DIR/relight`` (default ``~/.cache/vhr/relight``)."""
    return Path(os.environ.get("VHR_CACHE_DIR", Path.home() / ".cache" / "vhr")) / "relight"


@dataclass(frozen=True)
class EvalConfig:
    """Settings of :func:`vhr.relight.evaluate.evaluate`: the data (``data``), the network and the schedule.

    depth, base_width, max_width: :class:`~vhr.relight.unet.UNetConfig`. epochs,
    supervised_epochs, video_epochs, batch_size, lr: :class:`~vhr.relight.train.TrainConfig`.
    features: the EfficientNet-Lite0 feature terms in the losses (False: L1 only).
    head_kernel: the last convolution's kernel size.
    output: the U-Net's head, ``"ratio"`` (quotient images, default) or ``"olat"`` (the
        seed's direct sigmoid output); see :class:`~vhr.relight.unet.UNetConfig`.
    hdris: the three target environments. seed: training seed.
    """

    data: DataConfig = field(default_factory=DataConfig)
    depth: int = 10
    base_width: int = 32
    max_width: int = 512
    epochs: int = 1040
    supervised_epochs: int = 100
    video_epochs: int = 4
    batch_size: int = 2
    lr: float = 1e-3
    features: bool = True
    output: str = "ratio"
    head_kernel: int = 3
    hdris: tuple = HDRIS
    seed: int = 0


def fast_config() -> EvalConfig:
    """``--fast``: 128 x 128, 6 exemplars (16 spp), 8 video frames (4 spp), depth 5, the
    ratio head, 120 epochs (10 cycles of 11 + 1) at batch 1, Adam lr 3e-4, L1 losses.

    lr 3e-4 rather than the seed's 1e-3: the seed's rate scored a lower relit PSNR of the
    full method on this configuration's 120 epochs."""
    return EvalConfig(data=DataConfig(size=128, exemplars=6, frames=8, spp=16, video_spp=4, texture_res=256,
                                      probe_res=256, probe_spp=32),
                      depth=5, base_width=16, max_width=128, epochs=120, supervised_epochs=11, video_epochs=1,
                      batch_size=1, lr=3e-4, features=False)


def default_config() -> EvalConfig:
    """The seed's setting: 512 x 512, 6 exemplars, 100 frames, depth 10, 1040 epochs."""
    return EvalConfig()
