"""Resampling of square maps between the mesoscopic pipeline's resolutions (seed 4.5).

:func:`area_down`: box downsampling by an integer factor (the low-resolution D_lr of 4.5,
the network input from the atlas window); :func:`resize`: bicubic up, area down (OpenCV),
the upsampling of D_L and of the baselines (Fig. 4.1).
"""

from __future__ import annotations

import numpy as np


def area_down(img: np.ndarray, factor: int) -> np.ndarray:
    """Box downsampling of an (H, W[, C]) array by an integer factor (H, W multiples of it),
    float32 (means taken in float64)."""
    a = np.asarray(img, dtype=np.float32)
    if factor == 1:
        return a.copy()
    H, W = a.shape[:2]
    sh = (H // factor, factor, W // factor, factor) + a.shape[2:]
    return a.reshape(sh).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def resize(img: np.ndarray, size: int) -> np.ndarray:
    """Resize a square (n, n) map to (size, size): bicubic up, area down (OpenCV)."""
    import cv2  # lazy: keeps ``import vhr.meso`` free of OpenCV

    img = np.asarray(img, dtype=np.float32)
    if img.shape[0] == size and img.shape[1] == size:
        return img.copy()
    interp = cv2.INTER_CUBIC if size > img.shape[0] else cv2.INTER_AREA
    return cv2.resize(img, (size, size), interpolation=interp)


__all__ = ["area_down", "resize"]
