"""Scoring chapter 5's predictions against the held-out ground truth (section 5.3).

Predicted OLAT sets are scored per condition (:func:`olat_scores`) and relit under an
HDRI (:func:`relit`, eq. 5.3 with :func:`hdri_weights`) against the held-out OLAT sets
relit the same way, with the masked PSNR / SSIM of :mod:`vhr.relight.metrics` and the
feature distance of eq. 5.2 (:func:`image_scores`). Each HDRI's per-condition weights
are divided by the condition powers and scaled once so that the exemplars relit with
them have their 99.5th foreground percentile at 0.7 (the normalized units of
:mod:`vhr.relight.capture`).
"""

from __future__ import annotations

import numpy as np

from vhr.relight.dataset import RelightDataset
from vhr.relight.metrics import feature_distance, psnr_images, ssim_images
from vhr.render.envmap import downsample, env_weights
from vhr.stage.presets import load_stage

__all__ = ["relit", "image_scores", "olat_scores", "hdri_weights"]


def relit(olat_t, w):
    """(T, C, H, W, 3), (C, 3) -> (T, H, W, 3)."""
    return np.einsum("ck,tchwk->thwk", w, olat_t, optimize=True)


def image_scores(pred, gt, mask, features: bool):
    """Masked PSNR / SSIM (and feature distance) of (N, H, W, 3) images with (N, H, W) masks."""
    out = {"psnr": float(psnr_images(pred, gt, mask).mean()), "ssim": float(np.nanmean(ssim_images(pred, gt, mask)))}
    if features:
        p, g = np.transpose(pred, (0, 3, 1, 2)), np.transpose(gt, (0, 3, 1, 2))
        out["feat"] = float(feature_distance(p, g, np.asarray(mask, np.float32)).mean())
    return out


def olat_scores(pred_t, gt_t, masks):
    """Means over frames and conditions of the OLAT PSNR / SSIM."""
    t, c = gt_t.shape[:2]
    ps, ss = [], []
    for i in range(t):
        r = image_scores(pred_t[i], gt_t[i], np.repeat(masks[i][None], c, 0), False)
        ps.append(r["psnr"])
        ss.append(r["ssim"])
    return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss))}


def hdri_weights(ds: RelightDataset, names) -> tuple[dict, dict]:
    """Per-HDRI normalized condition weights (C, 3) and their scale factors b_h."""
    dome = load_stage(ds.manifest["config"]["stage"])
    fg = ds.exemplar_alpha > 0.5
    ws, bs = {}, {}
    for h in names:
        w = env_weights(dome, downsample(h, 256)) / ds.condition_power[:, None]
        r = relit(ds.exemplar_olat, w)
        v = r[np.broadcast_to(fg[..., None], r.shape)]
        b = 0.7 / max(float(np.percentile(v, 99.5)), 1e-20)
        ws[h], bs[h] = (w * b).astype(np.float32), b
    return ws, bs
