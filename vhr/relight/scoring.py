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

__all__ = ["relit", "image_scores", "olat_scores", "hdri_weights", "training_lightings", "frame_scores", "eval_extractor",
           "EVAL_FEATURE_LAYERS", "summarize"]

# EfficientNet-Lite0 blocks of the evaluation's feature distance: the ends of stages 5 and 6
# (112 and 192 channels, strides 16 and 32), which no loss uses (the losses' default
# layers are blocks 0, 2, 4, 7: vhr.relight.losses.EfficientNetFeatures)
EVAL_FEATURE_LAYERS = (10, 14)
_EVAL_EXTRACTOR = None


def eval_extractor():
    """The evaluation's feature network (cached): EfficientNet-Lite0 at :data:`EVAL_FEATURE_LAYERS`."""
    global _EVAL_EXTRACTOR
    if _EVAL_EXTRACTOR is None:
        from vhr.relight.losses import EfficientNetFeatures

        _EVAL_EXTRACTOR = EfficientNetFeatures(layers=EVAL_FEATURE_LAYERS)
    return _EVAL_EXTRACTOR


def frame_scores(pred_olat, gt_olat, pred_relit: dict, gt_relit: dict, mask, feat_hdri=None) -> dict:
    """Per-frame scores of (T, C, H, W, 3) predicted OLAT sets and their relit frames.

    gt_olat (T, C, H, W, 3); pred_relit / gt_relit: {hdri: (T, H, W, 3)} the predicted frames
    relit (clipped to [0, 1] here) and the ground truth relit and clipped; mask (T, H, W). Returns per-frame (T,) arrays: ``olat_psnr``,
    ``olat_ssim`` (means over the conditions), ``relit_psnr`` / ``relit_ssim``
    ({hdri: (T,)}), and ``feat`` (T,) on ``feat_hdri`` (the feature distance of
    :func:`eval_extractor`; None: not computed)."""
    t, c = gt_olat.shape[:2]
    out = {"olat_psnr": np.empty(t), "olat_ssim": np.empty(t), "relit_psnr": {}, "relit_ssim": {}}
    for i in range(t):
        m = np.repeat(mask[i][None], c, 0)
        out["olat_psnr"][i] = float(psnr_images(pred_olat[i], gt_olat[i], m).mean())
        out["olat_ssim"][i] = float(np.nanmean(ssim_images(pred_olat[i], gt_olat[i], m)))
    for h in gt_relit:
        p = np.clip(pred_relit[h], 0, 1)
        out["relit_psnr"][h] = psnr_images(p, gt_relit[h], mask)
        out["relit_ssim"][h] = ssim_images(p, gt_relit[h], mask)
        if h == feat_hdri:
            pp, gg = np.transpose(p, (0, 3, 1, 2)), np.transpose(gt_relit[h], (0, 3, 1, 2))
            out["feat"] = feature_distance(pp, gg, np.asarray(mask, np.float32), extractor=eval_extractor()).numpy()
    return out


def summarize(values) -> dict:
    """Mean, sample standard deviation (ddof 1; 0 for one value), min and max of per-seed values."""
    v = np.asarray(values, np.float64)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "values": [float(x) for x in v]}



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


def _normalized(ds: RelightDataset, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Condition weights (C, 3) scaled so that the exemplars relit with them have their 99.5th
    foreground percentile at 0.7, and the scale b."""
    fg = ds.exemplar_alpha > 0.5
    r = relit(ds.exemplar_olat, w)
    v = r[np.broadcast_to(fg[..., None], r.shape)]
    b = 0.7 / max(float(np.percentile(v, 99.5)), 1e-20)
    return (w * b).astype(np.float32), b


def hdri_weights(ds: RelightDataset, names) -> tuple[dict, dict]:
    """Per-HDRI normalized condition weights (C, 3) and their scale factors b_h."""
    dome = load_stage(ds.manifest["config"]["stage"])
    ws, bs = {}, {}
    for h in names:
        ws[h], bs[h] = _normalized(ds, env_weights(dome, downsample(h, 256)) / ds.condition_power[:, None])
    return ws, bs


def training_lightings(ds: RelightDataset, names, rotations: int) -> np.ndarray:
    """(len(names) * rotations, C, 3) normalized condition weights (as :func:`hdri_weights`) of
    each HDRI turned about the vertical axis by 360 k / ``rotations`` degrees, k = 0 ..
    rotations - 1: the lightings of the losses' relighting term
    (:class:`~vhr.relight.losses.RelightLoss`), never the scored environments."""
    dome = load_stage(ds.manifest["config"]["stage"])
    out = []
    for h in names:
        img = downsample(h, 256)
        for k in range(int(rotations)):
            w = env_weights(dome, img, rotate_deg=360.0 * k / int(rotations)) / ds.condition_power[:, None]
            out.append(_normalized(ds, w)[0])
    return np.stack(out)
