"""Validation of :func:`vhr.recon.inverse.refine`'s inputs, and the images resized to the
render width (``RefineConfig.max_width``)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from vhr.errors import check
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def check_inputs(vertices, faces, cameras, images, dome, pattern, fixed, where: str):
    """``(v (V, 3) float64, f (F, 3) int64, cameras list, images list of float32, fixed)``
    after checking each; raises :class:`vhr.errors.InputError` naming ``where`` and the parameter."""
    v = np.asarray(vertices, dtype=np.float64)
    check(v.ndim == 2 and v.shape[1] == 3 and len(v) >= 3, where, "vertices", "a (V, 3) array with V >= 3",
          v.shape)
    check(bool(np.isfinite(v).all()), where, "vertices", "finite", "NaN/Inf")
    f = np.asarray(faces)
    check(f.ndim == 2 and f.shape[1] == 3 and len(f) >= 1, where, "faces", "an (F, 3) integer array", f.shape)
    check(np.issubdtype(f.dtype, np.integer), where, "faces", "an integer array", str(f.dtype))
    check(f.min() >= 0 and f.max() < len(v), where, "faces", f"vertex ids in [0, {len(v) - 1}]",
          (int(f.min()), int(f.max())))
    cameras = list(cameras)
    check(len(cameras) >= 1 and all(isinstance(c, Camera) for c in cameras), where, "cameras",
          "a non-empty list of vhr.stage.camera.Camera", [type(c).__name__ for c in cameras][:3])
    images = list(images)
    check(len(images) == len(cameras), where, "images", f"one image per camera ({len(cameras)})", len(images))
    imgs = [np.asarray(im, dtype=np.float32) for im in images]
    nd = {im.ndim for im in imgs}
    check(nd <= {2, 3} and len(nd) == 1, where, "images", "all (H, W) or all (H, W, 3) arrays",
          sorted({im.shape for im in imgs}))
    for k, (im, c) in enumerate(zip(imgs, cameras)):
        check(im.shape[:2] == (c.height, c.width) and (im.ndim == 2 or im.shape[2] == 3), where, f"images[{k}]",
              f"of camera {c.name!r}'s size ({c.height}, {c.width}[, 3])", im.shape)
        check(bool(np.isfinite(im).all()), where, f"images[{k}]", "finite", "NaN/Inf")
    check(sum(float(im.sum()) for im in imgs) > 0, where, "images", "not all black", 0.0)
    check(isinstance(dome, Dome), where, "dome", "a vhr.stage.dome.Dome", type(dome).__name__)
    check(isinstance(pattern, Pattern), where, "pattern", "a vhr.stage.patterns.Pattern", type(pattern).__name__)
    check(pattern.n_leds == dome.n_leds, where, "pattern", f"a pattern of the dome's {dome.n_leds} LEDs",
          pattern.n_leds)
    check(pattern.weights.max() > 0, where, "pattern", "a pattern with some LED on", "all off")
    if fixed is not None:
        fx = np.asarray(fixed)
        check(fx.shape == (len(v),) and fx.dtype == bool, where, "fixed", f"a ({len(v)},) bool array",
              (fx.shape, str(fx.dtype)))
        fixed = fx
    return v, f.astype(np.int64), cameras, imgs, fixed


def check_masks(masks: Sequence[np.ndarray], cameras: Sequence[Camera], where: str) -> list[np.ndarray]:
    """Per-view loss masks as float32, each of its camera's size, finite, non-negative, not all zero."""
    masks = [np.asarray(m, np.float32) for m in masks]
    check(len(masks) == len(cameras), where, "masks", f"one mask per camera ({len(cameras)})", len(masks))
    for k, (m, c) in enumerate(zip(masks, cameras)):
        check(m.shape == (c.height, c.width) and np.isfinite(m).all() and m.min() >= 0, where,
              f"masks[{k}]", f"a finite, non-negative ({c.height}, {c.width}) array", m.shape)
    check(sum(float(m.sum()) for m in masks) > 0, where, "masks", "some non-zero pixels", 0.0)
    return masks


def downscale(cameras: list[Camera], imgs: list[np.ndarray], max_width: int):
    """Cameras no wider than ``max_width`` (:meth:`Camera.scaled`) and their images
    area-averaged to the new size (cv2 INTER_AREA)."""
    out_c, out_i = [], []
    for c, im in zip(cameras, imgs):
        if c.width <= max_width:
            out_c.append(c)
            out_i.append(im)
            continue
        cs = c.scaled(max_width)
        out_c.append(cs)
        out_i.append(cv2.resize(im, (cs.width, cs.height), interpolation=cv2.INTER_AREA).astype(np.float32))
    return out_c, out_i
