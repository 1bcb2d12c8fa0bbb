"""Mesoscopic facial detail from textures (seed chapter 4).

Pipeline (Fig. 4.1): a 1K texture -> :mod:`~vhr.meso.texture2disp` (two pix2pix branches)
-> 1K medium (D_L) and high (D_H) frequency displacement -> D_L upsampled bicubically,
D_H by the patch super-resolution network (:mod:`~vhr.meso.superres`) stitched by image
quilting (:mod:`~vhr.meso.quilting`) -> summed (:func:`infer`) -> embossed onto the base
mesh (:mod:`~vhr.meso.emboss`). Training data come from the frequency split of
:mod:`~vhr.meso.separation` on the rendered samples of :mod:`~vhr.meso.dataset`;
:mod:`~vhr.meso.darkdeep` holds the "dark is deep" and "darker is deeper" baselines;
:mod:`~vhr.meso.settings` the model and training settings, :mod:`~vhr.meso.train` the
training loops and the model bundle, :mod:`~vhr.meso.model` the trained model;
:mod:`~vhr.meso.metrics`, :mod:`~vhr.meso.report` and :mod:`~vhr.meso.ceiling` (the
ground-truth oracles) serve :mod:`~vhr.meso.evaluate`; :mod:`~vhr.meso.refine` refines a
prediction in Mitsuba; :mod:`~vhr.meso.resample` resizes maps.

Only numpy is imported with the package; OpenCV, trimesh and torch are imported when first
needed (a missing torch raises an ImportError naming ``vhr[torch]``). The evaluation on
rendered digital humans is :mod:`~vhr.meso.evaluate` (``vhr meso evaluate``).
"""

from __future__ import annotations

import time

import numpy as np

from vhr.errors import check
from vhr.meso import superres, texture2disp
from vhr.meso.resample import resize

__all__ = ["infer", "resize"]


def _pow2(n: int) -> bool:
    return n >= 1 and (n & (n - 1)) == 0


def infer(texture: np.ndarray, t2d, sr, out_size: int | None = None, timings: dict | None = None,
          flip_average: bool = False) -> dict:
    """Displacement (mm) from a texture (Fig. 4.1, 4.2, 4.5).

    Parameters
    ----------
    texture: (n, n, 3) linear texture in [0, 1], n a power of two (1K in the seed).
    t2d: a Texture2Disp network (:func:`vhr.meso.texture2disp.build` / ``load``).
    sr: a super-resolution network (:func:`vhr.meso.superres.build` / ``load``).
    out_size: output side, a power of two; default ``sr.cfg.scale * n`` (4K from 1K).
    timings: if a dict is given, filled with wall-clock seconds per stage
        (``texture2disp``, ``medium_up``, ``sr_net``, ``quilting``, ``total``) and the
        process CPU seconds of the same (``cpu_texture2disp``, ..., ``cpu_total``).
    flip_average: Texture2Disp averages its prediction with the mirrored texture's
        (:func:`vhr.meso.texture2disp.predict`).

    Returns
    -------
    dict with ``total``, ``medium``, ``high``: (out_size, out_size) float32 maps in mm.
    D_L is upsampled bicubically; D_H goes through the SR network on overlapping patches
    and quilting (x ``scale``), then is resampled to ``out_size`` if that differs
    (area down, bicubic up).
    """
    t_start, c_start = time.perf_counter(), time.process_time()
    tex = np.asarray(texture, dtype=np.float32)
    check(tex.ndim == 3 and tex.shape[0] == tex.shape[1] and _pow2(tex.shape[0]), "infer()", "texture",
          "a square (n, n, 3) texture with n a power of two", tex.shape)
    n = tex.shape[0]
    out_size = sr.cfg.scale * n if out_size is None else int(out_size)
    check(_pow2(out_size), "infer()", "out_size", "a power of two", out_size)
    low, high = texture2disp.predict(t2d, tex, flip_average=flip_average)
    t1, c1 = time.perf_counter(), time.process_time()
    medium = resize(low, out_size)
    t2, c2 = time.perf_counter(), time.process_time()
    enc = t2d.cfg.encoding
    up = superres.upscale(sr, enc.encode_high(high))
    high_up = resize(enc.decode_high(up.image), out_size)
    t3, c3 = time.perf_counter(), time.process_time()
    if timings is not None:
        timings.update(texture2disp=t1 - t_start, medium_up=t2 - t1, sr_net=up.net_s, quilting=up.quilt_s,
                       total=t3 - t_start, cpu_texture2disp=c1 - c_start, cpu_medium_up=c2 - c1,
                       cpu_sr_net=up.net_cpu_s, cpu_quilting=up.quilt_cpu_s, cpu_total=c3 - c_start)
    return {"total": (medium + high_up).astype(np.float32), "medium": medium, "high": high_up}
