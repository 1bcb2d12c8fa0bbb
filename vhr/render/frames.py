"""What each camera frame of a dome sequence saw, rendered (the dome-to-simulator bridge)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.hardware.bridge import unique_patterns
from vhr.render.olat import render_patterns
from vhr.stage.patterns import Pattern


def render_frames(parts, dome, camera, patterns: Sequence[Pattern | None], spp: int = 16, seed: int = 0) -> np.ndarray:
    """(F, H, W, 3) float32: each frame rendered under its pattern (black for None, e.g. from
    :func:`vhr.hardware.bridge.frame_patterns`), with one ``render_patterns`` call over the
    distinct patterns (identical patterns rendered once)."""
    uniq, index = unique_patterns(patterns)
    h, w = camera.height, camera.width
    if not uniq:
        return np.zeros((len(patterns), h, w, 3), np.float32)
    imgs = np.asarray(render_patterns(parts, dome, camera, uniq, spp=spp, seed=seed), dtype=np.float32)
    check(imgs.shape[0] == len(uniq), "render_frames()", "render_patterns", f"{len(uniq)} images", imgs.shape)
    out = np.zeros((len(patterns),) + imgs.shape[1:], np.float32)
    out[index >= 0] = imgs[index[index >= 0]]
    return out
