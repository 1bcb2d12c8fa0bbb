"""Settings of the chapter 5 evaluation (``vhr relight evaluate``): data, network, schedule.

:class:`EvalConfig` gathers the simulated capture (:class:`~vhr.relight.capture.DataConfig`),
the U-Net (:class:`~vhr.relight.unet.UNetConfig`, section 5.2.2) and the schedule
(:class:`~vhr.relight.train.TrainConfig`, section 5.2.3) and the protocol (the three-way
split of the video frames, the learning-rate grid, the training seeds).
:func:`default_config` is the setting that trains on 2 CPU cores, :func:`seed_config` the
seed's (a GPU run), :func:`fast_config` the ``--fast`` one; :func:`preset_config` picks one
by name.

The protocol (see :func:`split_frames`): the video's T frames are cut into three
contiguous blocks, in time order: ``transductive`` frames (seen unlabelled by the video
epochs, scored), ``choose`` frames (never trained on; their held-out OLAT sets choose the
learning rate and the checkpoint), ``inductive`` frames (never seen in training, scored).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from vhr.errors import check
from vhr.relight.capture import DataConfig

__all__ = ["EvalConfig", "fast_config", "default_config", "seed_config", "preset_config", "split_frames",
           "PRESETS", "cache_root", "HDRIS", "TRAINING_HDRIS", "SPLITS"]

HDRIS = ("courtyard", "forest", "sunset")
# the other built-in HDRIs (vhr.render.envmap.BUILTIN_HDRIS): the relighting term's training lightings
TRAINING_HDRIS = ("city", "interior", "night", "studio", "sunrise")
SPLITS = ("transductive", "choose", "inductive")
PRESETS = ("default", "seed", "fast")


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
    output_stride: the ``"ratio"`` head's quotient maps at 1/output_stride of the frame
        (:class:`~vhr.relight.unet.UNetConfig`; 1: the seed's full resolution).
    output: the U-Net's head, ``"ratio"`` (quotient images, default) or ``"olat"`` (the
        seed's direct sigmoid output); see :class:`~vhr.relight.unet.UNetConfig`.
    hdris: the three target environments. seed: the first training seed.
    split: (transductive, choose, inductive) frame counts, summing to ``data.frames``
        (:func:`split_frames`); None: all frames transductive and scored, nothing chosen
        (``vhr relight train``'s old behaviour).
    lrs: the Adam learning rates tried (each variant's chosen on the choose frames with
        the first seed; one value: no choice). ``lr`` is used when ``lrs`` is empty.
    seeds: training seeds (``seed`` .. ``seed + seeds - 1``); every score is their mean.
    select_every: epochs between checkpoint evaluations on the choose frames (0: once per
        cycle of ``supervised_epochs + video_epochs``); the best one is the variant's model.
    ema: decay per step of the weight average (:class:`~vhr.relight.train.TrainConfig`; 0:
        none); with it the averaged network is the one evaluated, chosen and scored.
    shift_px: largest random translation of the training images, in pixels
        (:class:`~vhr.relight.train.TrainConfig`; 0: none).
    relit_loss: weight of the losses' relighting term on the exemplars
        (:class:`~vhr.relight.losses.RelightLoss`; 0: off, the seed's losses).
    relit_hdris, relit_rotations: its training lightings, each built-in HDRI turned to
        ``relit_rotations`` headings (:func:`~vhr.relight.scoring.training_lightings`);
        none of them may be one of ``hdris``, the scored environments.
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
    output_stride: int = 1
    hdris: tuple = HDRIS
    seed: int = 0
    split: tuple | None = None
    lrs: tuple = ()
    seeds: int = 1
    select_every: int = 0
    ema: float = 0.0
    shift_px: int = 0
    relit_loss: float = 0.0
    relit_hdris: tuple = TRAINING_HDRIS
    relit_rotations: int = 4

    def __post_init__(self):
        w = "EvalConfig()"
        if self.split is not None:
            sp = tuple(int(v) for v in self.split)
            check(len(sp) == 3 and all(v >= 0 for v in sp) and sp[0] + sp[2] >= 1 and sum(sp) == self.data.frames,
                  w, "split", f"three counts (transductive, choose, inductive) >= 0 summing to data.frames = "
                  f"{self.data.frames}, with a scored frame", self.split)
            object.__setattr__(self, "split", sp)
        check(self.output_stride in (1, 2, 4) and (self.output_stride == 1 or self.output == "ratio"), w,
              "output_stride", "1, 2 or 4 (more than 1 only with output='ratio')", self.output_stride)
        m = self.output_stride * 2 ** (self.depth - 1)
        check(self.data.size % m == 0, w, "depth",
              f"such that the crop size {self.data.size} is divisible by output_stride * 2^(depth-1) "
              f"(output stride {self.output_stride}; depth {self.depth} needs a multiple of {m})", self.depth)
        object.__setattr__(self, "lrs", tuple(float(v) for v in self.lrs))
        check(all(v > 0 for v in self.lrs), w, "lrs", "learning rates > 0", self.lrs)
        check(isinstance(self.seeds, int) and self.seeds >= 1, w, "seeds", "an int >= 1", self.seeds)
        check(isinstance(self.select_every, int) and self.select_every >= 0, w, "select_every", "an int >= 0",
              self.select_every)
        check(0.0 <= self.ema < 1.0, w, "ema", "a decay in [0, 1) (0: no weight average)", self.ema)
        check(isinstance(self.shift_px, int) and self.shift_px >= 0, w, "shift_px", "an int >= 0 (0: no shifts)",
              self.shift_px)
        check(self.relit_loss >= 0.0, w, "relit_loss", ">= 0 (0: no relighting term)", self.relit_loss)
        object.__setattr__(self, "relit_hdris", tuple(str(h) for h in self.relit_hdris))
        check(self.relit_loss == 0.0 or (len(self.relit_hdris) >= 1 and not set(self.relit_hdris) & set(self.hdris)),
              w, "relit_hdris", f"at least one HDRI, none of the scored {tuple(self.hdris)}", self.relit_hdris)
        check(isinstance(self.relit_rotations, int) and self.relit_rotations >= 1, w, "relit_rotations",
              "an int >= 1", self.relit_rotations)

    @property
    def lr_grid(self) -> tuple:
        """The learning rates tried (``lrs``, or ``(lr,)``)."""
        return self.lrs or (float(self.lr),)

    @property
    def select_period(self) -> int:
        """Epochs between checkpoint evaluations (``select_every`` or one cycle)."""
        return self.select_every or (self.supervised_epochs + self.video_epochs)


def split_frames(cfg: EvalConfig) -> dict[str, list[int]]:
    """Frame indices of each part of the protocol: ``{"transductive": [...], "choose": [...],
    "inductive": [...]}``, contiguous blocks in that time order (``cfg.split`` counts; None:
    every frame transductive). The inductive block is the end of the video, at least the
    choose block's length away in time from the last frame trained on."""
    t = cfg.data.frames
    n = cfg.split if cfg.split is not None else (t, 0, 0)
    a, b = n[0], n[0] + n[1]
    return {"transductive": list(range(a)), "choose": list(range(a, b)), "inductive": list(range(b, t))}


def fast_config() -> EvalConfig:
    """``--fast`` (sized for the issue's 10 minutes on 2 CPU cores, 3 seeds; what it takes is
    in docs/relight.md): 96 x 96 crops, 6
    exemplars (16 spp), 16 video frames (4 spp) at 6 frames/s (every 4th frame of the 24
    frames/s performance, so the 16 frames span 2.5 s of motion) split 6 / 4 / 6
    (transductive / choose / inductive); the default's depth-5 U-Net (widths 16 .. 128, 1 x 1
    head) with the ratio head at output stride 2; 144 epochs (24 cycles of 5 + 1) at batch
    1, L1 losses; Adam at the seed's lr 1e-3 (not chosen: a grid does not fit the budget); a
    moving average of the weights (decay 0.99), the averaged network's checkpoint chosen
    on the choose frames at the end of every cycle; 3 training seeds.

    Sizes chosen for the time budget (measured in docs/relight.md, under 10 minutes cold on
    an idle 2-core machine), not on scored frames; the size, the network, the stride, the
    average and the schedule's length from the choose frames' curves
    (``benchmarks/relight_curve.py fast size=96 depth=5 base_width=16 max_width=128
    epochs=216``, seed 0, in docs/relight.md): at 64 x 64 with widths 8 .. 64 ``full`` ran
    level with the SH baseline; a step of these small networks costs mostly its overhead,
    so the larger crop and network cost little more per epoch. No random shifts of the
    training images (the default's): on the same frames they cost more than they gave
    within 144 epochs (``... fast shift_px=N``: 27.24 at 0, 26.77 at 6, 26.72 at 12)."""
    return EvalConfig(data=DataConfig(size=96, exemplars=6, frames=16, spp=16, video_spp=4, texture_res=256,
                                      probe_res=256, probe_spp=32, fps=6.0),
                      depth=5, base_width=16, max_width=128, head_kernel=1, output_stride=2, epochs=144,
                      supervised_epochs=5, video_epochs=1, batch_size=1, lr=1e-3, lrs=(), features=False,
                      split=(6, 4, 6), seeds=3, ema=0.99)


def seed_config() -> EvalConfig:
    """The seed's setting (``--preset seed``, a GPU run): 512 x 512, 6 exemplars, 100 frames
    (split 50 / 20 / 30), depth 10 (widths 32 .. 512), 1040 epochs (10 cycles of 100 + 4) at
    batch 2, Adam lr 1e-3, EfficientNet-Lite0 feature losses, the ratio head, 3 seeds."""
    return EvalConfig(split=(50, 20, 30), lrs=(1e-3,), seeds=3, select_every=26)


def default_config() -> EvalConfig:
    """The default (``vhr relight evaluate``): sized for 2 CPU cores, 3 hours and 12 GB (what it
    takes is measured in docs/relight.md, "Cost"): 128 x 128, 6 exemplars (16 spp), 32
    video frames (8 spp, 12 frames/s) split 14 / 6 / 12, a depth-5 U-Net (widths 16 .. 128,
    1 x 1 head) at output stride 2 (the frame folded into 12 channels at half resolution,
    the quotient maps predicted there and upsampled: what lets the default run at video
    rate at 512 x 512, ``benchmarks/relight_infer.py``), 528 epochs (48 cycles of 10 + 1)
    at batch 2, L1 losses, Adam lr from {1e-3, 3e-4} per variant on the choose frames,
    a moving average of the weights (decay 0.99; the averaged network is evaluated, chosen
    and scored), 3 seeds. The schedule's length was set on the choose frames and the
    budget: the choose frames' relit PSNR of ``full`` (seed 0) levels off by about epoch
    264 (``benchmarks/relight_curve.py default epochs=528``), and 528 epochs keep the whole
    evaluation within 3 hours on a machine twice as loaded as the one that measured it.
    The average was chosen on the same frames (``... default ema=0.99``: the successive
    checkpoints' 2-4 dB swings become a steady rise), and so were the training images'
    random shifts of up to 24 px (``... default shift_px=N``, N in 0, 8, 16, 24; the head
    moves within the fixed crop through the video, and six exemplars show it at six
    places)."""
    return EvalConfig(data=DataConfig(size=128, exemplars=6, frames=32, spp=16, video_spp=8, texture_res=512,
                                      probe_res=256, probe_spp=32, fps=12.0),
                      depth=5, base_width=16, max_width=128, head_kernel=1, output_stride=2, epochs=528,
                      supervised_epochs=10,
                      video_epochs=1, batch_size=2, lr=1e-3, lrs=(1e-3, 3e-4), features=False,
                      split=(14, 6, 12), seeds=3, ema=0.99, shift_px=24)


def preset_config(name: str) -> EvalConfig:
    """:func:`default_config`, :func:`seed_config` or :func:`fast_config` by name."""
    check(name in PRESETS, "preset_config()", "name", f"one of {PRESETS}", name)
    return {"default": default_config, "seed": seed_config, "fast": fast_config}[name]()
