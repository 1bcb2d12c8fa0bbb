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


def grabcut_mask(image_encoded: np.ndarray, margin: int | None = None, iters: int = 5,
                 max_size: int | None = None) -> np.ndarray:
    """(H, W) bool foreground by ``cv2.grabCut`` initialised from a box (the image less a margin).

    ``image_encoded``: (H, W, 3) display-referred values in [0, 1] (a camcorder frame).
    ``max_size``: when the frame's longer side exceeds it, GrabCut runs on the frame shrunk
    (area average) to that size and its mask is scaled back (bilinear, then > 0.5): GrabCut's
    cost grows with the pixels, and at video rate it costs more than the network; the mask's
    edge is then as coarse as the shrunk frame's pixels. None: full resolution.
    """
    img = np.asarray(image_encoded, dtype=np.float64)
    check(img.ndim == 3 and img.shape[-1] == 3, "grabcut_mask()", "image_encoded", "of shape (H, W, 3)", img.shape)
    check(max_size is None or int(max_size) >= 16, "grabcut_mask()", "max_size", "None or an int >= 16", max_size)
    h, w = img.shape[:2]
    if max_size is not None and max(h, w) > int(max_size):
        f = int(max_size) / max(h, w)
        small = cv2.resize(np.clip(img, 0, 1).astype(np.float32), (max(1, round(w * f)), max(1, round(h * f))),
                           interpolation=cv2.INTER_AREA)
        ms = None if margin is None else max(1, int(round(int(margin) * f)))
        fg = grabcut_mask(small, ms, iters).astype(np.float32)
        return cv2.resize(fg, (w, h), interpolation=cv2.INTER_LINEAR) > 0.5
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
