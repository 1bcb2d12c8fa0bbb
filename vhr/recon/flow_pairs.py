"""Synthetic image pairs with a known optical flow: the ground truth that validates a flow
method (:func:`vhr.recon.warp.compute_flow`, seed 3.4.1) before it meets a face.

- :func:`textured_pair`: band-limited noise and its copy under a uniform sub-pixel shift;
- :func:`varying_pair`: the same moved by a horizontal flow that varies along y (the case a
  flow solved at half resolution cannot follow).

Used by ``tests/test_recon_warp.py`` and ``benchmarks/recon_flow.py``.
"""

from __future__ import annotations

import cv2
import numpy as np


def textured_pair(size: int, shift: tuple[float, float], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A (size, size) band-limited noise texture and its copy shifted by ``shift`` = (du, dv) px.

    ``image1(p + shift) = image0(p)``, so the true flow from image0 to image1 is ``shift``.
    """
    pad = int(np.ceil(max(abs(shift[0]), abs(shift[1])))) + 8
    big = rng.random((size + 2 * pad, size + 2 * pad)).astype(np.float32)
    big = cv2.GaussianBlur(big, (0, 0), 1.5)
    u, v = np.meshgrid(np.arange(size, dtype=np.float32), np.arange(size, dtype=np.float32))
    img0 = big[pad:pad + size, pad:pad + size].copy()
    img1 = cv2.remap(big, u + pad - np.float32(shift[0]), v + pad - np.float32(shift[1]), cv2.INTER_CUBIC)
    return img0, img1


def varying_pair(size: int, period: float, rng: np.random.Generator,
                 amplitude: float = 1.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image0, image1, u): band-limited noise and its copy moved by a horizontal flow that
    varies along y, ``u = amplitude sin(2 pi y / period)``, so ``image1(p + (u, 0)) ~ image0(p)``
    (the case where a flow solved at half resolution cannot follow)."""
    tex = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 1.2)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    u = (amplitude * np.sin(2 * np.pi * yy / period)).astype(np.float32)
    return tex, cv2.remap(tex, xx - u, yy, cv2.INTER_CUBIC), u
