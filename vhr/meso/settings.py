"""Model and training settings of the mesoscopic pipeline (seed 4.4-4.6): :class:`Settings`.

One frozen dataclass holds every choice of :func:`vhr.meso.train.train_model` and
:func:`vhr.meso.evaluate.evaluate`: the super-resolution factor, the Texture2Disp (pix2pix)
and SR network sizes and schedules, and the atlas prior. :meth:`Settings.fast` and
:meth:`Settings.evaluation` are the two measured configurations (``vhr meso evaluate
--fast`` and the default); ``Settings()`` is the seed's x4 with pix2pix's optimizer.
Their scores are in ``docs/results.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from vhr.errors import check

# the per-texel statistics of the training maps an atlas prior can be (Settings.prior_stat)
PRIOR_STATS = ("mean", "median")


@dataclass(frozen=True)
class Settings:
    """Model and training settings of :func:`vhr.meso.train.train_model` / :func:`vhr.meso.evaluate.evaluate`.

    Attributes
    ----------
    scale: super-resolution factor (input = window / scale).
    t2d_epochs: pix2pix epochs; t2d_width: ``ngf`` of the small U-Net; t2d_batch: pairs per step
        (1 in pix2pix; instance norm makes larger batches only average the gradients).
    t2d_crop, t2d_flip: pix2pix's random jitter (random ``t2d_crop`` windows of the input
        maps, left-right mirroring; :class:`vhr.meso.train.T2DTrainConfig`); None: whole maps.
    t2d_low_scale_mm: the sigmoid scale of the D_L encoding (4.6): the medium band of the
        rendered subjects spans about +-1 mm with most texels near 0, so a scale below 1 mm
        keeps the network's resolution where the texels are.
    t2d_lambda_l1: weight of pix2pix's L1 term against the adversarial one (100 in pix2pix).
    t2d_lr: Adam's learning rate (2e-4 in pix2pix).
    t2d_ema: decay of the moving average of the generators' weights the model keeps
        (:class:`vhr.meso.train.T2DTrainConfig` ``ema``; 0: the last step's weights).
    t2d_flip_average: at inference, average Texture2Disp's prediction with that of the mirrored
        texture, mirrored back (test-time augmentation matching ``t2d_flip``; chosen for the default
        evaluation on its validation identities, ``docs/meso.md``).
    sr_epochs, sr_steps, sr_batch: SR training; sr_patch, sr_overlap: low-res patch grid.
    seed: seeds the networks and the data order.
    prior: the networks learn the residual from the training set's per-texel mean
        displacement, low-passed to the input's texel size (the "atlas prior", stored in the
        bundle and added back at inference; the mean's finer detail is the training
        identities' own pores). The seed relies on the shared UV space for this ("the
        displacement data parameterized in a common 2D texture space ... helps the network to
        encapsulate the geometric characteristics of each facial region", 4.3); the small CPU
        U-Nets here do not learn where the folds sit by themselves, so the prior is handed to them.
    prior_stat: the per-texel statistic of the training maps behind the prior: "mean", or
        "median" (the L1-optimal map without input: an expression wrinkle that only some training
        expressions have stays out of it, where the mean keeps a faint copy of it on every face;
        chosen for the default evaluation on its validation identities, ``docs/meso.md``).
    """

    scale: int = 4
    t2d_epochs: int = 200
    t2d_width: int = 16
    t2d_batch: int = 1
    t2d_crop: int | None = None
    t2d_flip: bool = False
    t2d_low_scale_mm: float = 0.25
    t2d_lambda_l1: float = 100.0
    t2d_lr: float = 2e-4
    t2d_ema: float = 0.0
    t2d_flip_average: bool = False
    sr_epochs: int = 40
    sr_steps: int = 100
    sr_batch: int = 16
    sr_patch: int = 32
    sr_overlap: int = 8
    seed: int = 0
    prior: bool = True
    prior_stat: str = "mean"

    def __post_init__(self) -> None:
        check(self.prior_stat in PRIOR_STATS, "Settings()", "prior_stat", " or ".join(map(repr, PRIOR_STATS)),
              self.prior_stat)

    @staticmethod
    def fast() -> "Settings":
        """``vhr meso evaluate --fast``: a small U-Net (``ngf`` 16) trained for 400 epochs of 3
        whole inputs a step, mirrored at random, at Adam lr 1e-3 with the L1 term weighted 1000
        (a heavier adversarial term makes a briefly trained network hallucinate medium-band
        detail, which costs L1); SR x2."""
        return Settings(scale=2, t2d_epochs=400, t2d_width=16, t2d_batch=3, t2d_crop=None, t2d_flip=True,
                        t2d_lambda_l1=1000.0, t2d_lr=1e-3, sr_epochs=12, sr_steps=40, sr_batch=8, sr_patch=16,
                        sr_overlap=4)

    @staticmethod
    def evaluation() -> "Settings":
        """The default ``vhr meso evaluate`` and ``vhr meso train``, at the seed's sampling: SR x4
        (seed 4.5) from the face window's input at about 0.5 mm per texel to its 2K face chart
        at about 0.12 mm; the --fast U-Net and optimizer on whole 256 px inputs, 160 epochs (about
        1600 steps of 3 pairs on the default data's 30 training pairs, as --fast has); the SR network on
        32-texel patches (128 output texels) overlapping by 8, 20 epochs of 100 steps of 16;
        Texture2Disp keeps the moving average of its weights (decay 0.995, about 20 epochs) and
        averages its prediction with the mirrored texture's, and the atlas prior is the training
        median (the three chosen on the default data's validation identities, ``docs/meso.md``)."""
        return replace(Settings.fast(), scale=4, t2d_epochs=160, sr_epochs=20, sr_steps=100, sr_batch=16,
                       sr_patch=32, sr_overlap=8, t2d_ema=0.995, t2d_flip_average=True, prior_stat="median")


__all__ = ["PRIOR_STATS", "Settings"]
