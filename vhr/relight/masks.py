"""Foreground masks of chapter 5 (section 5.2.1): GrabCut as the method gets it, and IoU.

The seed removes the background of every frame with GrabCut; :func:`grabcut_mask` runs
``cv2.grabCut`` initialised from a box (the image less a margin) with a fixed RNG seed.
:func:`mask_iou` scores a mask against the exact coverage.
"""

from __future__ import annotations

import cv2
import numpy as np

from vhr.errors import check

__all__ = ["grabcut_mask", "mask_iou"]


def grabcut_mask(image_encoded: np.ndarray, margin: int | None = None, iters: int = 5) -> np.ndarray:
    """(H, W) bool foreground by ``cv2.grabCut`` initialised from a box (the image less a margin).

    ``image_encoded``: (H, W, 3) display-referred values in [0, 1] (a camcorder frame).
    """
    img = np.asarray(image_encoded, dtype=np.float64)
    check(img.ndim == 3 and img.shape[-1] == 3, "grabcut_mask()", "image_encoded", "of shape (H, W, 3)", img.shape)
    h, w = img.shape[:2]
    m = max(1, int(round(0.03 * min(h, w)))) if margin is None else int(margin)
    check(0 < m < min(h, w) // 2, "grabcut_mask()", "margin", f"in [1, {min(h, w) // 2 - 1}]", m)
    bgr = np.ascontiguousarray((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1])
    mask = np.zeros((h, w), np.uint8)
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(bgr, mask, (m, m, w - 2 * m, h - 2 * m), bgd, fgd, int(iters), cv2.GC_INIT_WITH_RECT)
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


def mask_iou(a, b) -> float:
    """Intersection over union of two masks (> 0.5 is foreground); 1.0 if both are empty."""
    a = np.asarray(a) > 0.5
    b = np.asarray(b) > 0.5
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else float(np.logical_and(a, b).sum() / u)
