"""The trained mesoscopic model on disk and in memory: :class:`Model`, :func:`load_model` (seed 4.2).

A bundle (written by :func:`vhr.meso.train.train_model`, kind :data:`MODEL_KIND`) holds the
Texture2Disp network, the SR network (absent for the ``single`` ablation), the atlas prior
(:attr:`vhr.meso.settings.Settings.prior`), the settings, the face window and the input and
output sizes. :meth:`Model.predict` runs the pipeline of Fig. 4.1 on one input texture:
Texture2Disp (averaged with the mirrored texture's prediction where the settings say so), D_L bicubic, D_H by the SR network with quilting (:func:`vhr.meso.infer`), or
bicubic for the ``no_sr`` ablation, its residual soft-thresholded by the bundle's
``shrink_mm`` (:mod:`vhr.meso.shrink`, fitted on validation by ``vhr meso evaluate``; 0 for a
bundle fresh from training), plus the prior.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vhr.errors import InputError, check
from vhr.meso import infer, resize, superres, texture2disp
from vhr.meso.shrink import soft_threshold
from vhr.meso.texture2disp import T2DConfig, config_from_dict, load_state, read_checkpoint

MODEL_KIND = "vhr.meso.model"


@dataclass(eq=False)
class Model:
    """A loaded :func:`vhr.meso.train.train_model` bundle: ``t2d`` and ``sr`` networks (``sr``
    None for the ``single`` ablation) and ``meta`` (the bundle's metadata, ``prior_mm`` as a
    numpy array)."""

    t2d: object
    sr: object | None
    meta: dict

    @property
    def input_size(self) -> int:
        return int(self.meta["input_size"])

    @property
    def output_size(self) -> int:
        return int(self.meta["output_size"])

    @property
    def prior(self) -> np.ndarray:
        """(output_size, output_size) mm: the atlas prior added to the networks' output
        (:attr:`vhr.meso.settings.Settings.prior`; zeros for a model trained without it)."""
        return self.meta["prior_mm"]

    @property
    def flip_average(self) -> bool:
        """Whether Texture2Disp averages with the mirrored texture (:attr:`vhr.meso.settings.Settings.t2d_flip_average`
        of the bundle's training; False for bundles written before the setting)."""
        return bool(self.meta.get("settings", {}).get("t2d_flip_average", False))

    @property
    def shrink_mm(self) -> float:
        """The soft threshold (mm) on the networks' residual from the prior (:mod:`vhr.meso.shrink`;
        0: none, as :func:`vhr.meso.train.train_model` writes a bundle)."""
        return float(self.meta.get("shrink_mm", 0.0))

    def with_shrink(self, tau: float) -> "Model":
        """The same networks with the soft threshold ``tau`` (mm)."""
        check(float(tau) >= 0.0, "Model.with_shrink()", "tau", ">= 0 (mm)", tau)
        return replace(self, meta={**self.meta, "shrink_mm": float(tau)})

    def predict(self, texture_in: np.ndarray, use_sr: bool = True, timings: dict | None = None) -> np.ndarray:
        """(n, n, 3) input texture -> (n scale, n scale) total displacement (mm)."""
        tex = np.asarray(texture_in, dtype=np.float32)
        check(tex.ndim == 3 and tex.shape[2] == 3, "Model.predict()", "texture", "an (H, W, 3) texture", tex.shape)
        check(tex.shape[:2] == (self.input_size, self.input_size), "Model.predict()", "texture",
              f"{self.input_size}x{self.input_size} texels (the model's input size)", tex.shape[:2])
        fa = self.flip_average
        if self.sr is not None and use_sr:
            net = infer(tex, self.t2d, self.sr, out_size=self.output_size, timings=timings, flip_average=fa)["total"]
        else:
            low, high = texture2disp.predict(self.t2d, tex, flip_average=fa)
            net = resize(low, self.output_size)
            if not self.meta.get("single"):
                net = net + resize(high, self.output_size)
        if self.shrink_mm > 0:
            net = soft_threshold(net, self.shrink_mm)
        return net + self.prior


def load_model(path) -> Model:
    """Load a bundle written by :func:`vhr.meso.train.train_model`; InputError for a missing
    file, another kind of checkpoint or weights that do not fit the stored architecture."""
    where = "meso.load_model()"
    ck = read_checkpoint(path, MODEL_KIND, where)
    for k in ("t2d", "input_size", "output_size"):
        if k not in ck:
            raise InputError(f"{where}: 'path' must be a complete {MODEL_KIND} checkpoint, got one without {k!r}")
    t2d = texture2disp.build(config_from_dict(T2DConfig, ck["t2d"]["config"], where))
    load_state(t2d, ck["t2d"]["state"], where)
    sr = None
    if ck.get("sr") is not None:
        sr = superres.build(config_from_dict(superres.SRConfig, ck["sr"]["config"], where))
        load_state(sr, ck["sr"]["state"], where)
    meta = {k: v for k, v in ck.items() if k not in ("t2d", "sr", "prior_mm")}
    n_out = int(ck["output_size"])
    prior = ck.get("prior_mm")
    prior = np.zeros((n_out, n_out), np.float32) if prior is None else prior.numpy().astype(np.float32)
    if prior.shape != (n_out, n_out):
        raise InputError(f"{where}: 'path' must hold a {n_out}x{n_out} prior map, got {prior.shape}")
    meta["prior_mm"] = prior
    if sr is not None and ck["input_size"] * sr.cfg.scale != ck["output_size"]:
        raise InputError(f"{where}: 'path' must have output_size = input_size x SR scale, got {ck['output_size']}")
    return Model(t2d, sr, meta)


__all__ = ["MODEL_KIND", "Model", "load_model"]
