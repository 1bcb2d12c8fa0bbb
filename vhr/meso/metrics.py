"""Scores of a predicted displacement window against the ground truth (seed 4.7).

Per prediction (:func:`metrics`): the L1 (mm) over the ``eval`` texels and over the
pigment-only ones, and, where the split has a ``wrinkle`` mask
(:func:`vhr.meso.ceiling.wrinkle_masks`), over the wrinkle texels and the other ("flat") ones;
the L1 per band, each map split by the subject's own Gaussian (the seed's 29 taps at 4K, its
sigma scaled to the atlas resolution: :func:`bands`); the normal-map angular error in degrees
(:func:`vhr.meso.emboss.normal_map` with the face's median texel size in mm). :func:`pool`
turns the per-sample sums into means over every texel of a split.
"""

from __future__ import annotations

import numpy as np

from vhr.meso.emboss import angular_error_deg, normal_map

SIGMA_4K = 0.3 * ((29 - 1) * 0.5 - 1) + 0.8  # OpenCV's sigma of the seed's 29-tap kernel (skin.split_bands)


def bands(d: np.ndarray, atlas_res: int) -> tuple[np.ndarray, np.ndarray]:
    """(medium, high) of a displacement window with the subject's split (29 taps at 4K scaled)."""
    import cv2  # lazy, as everywhere in vhr.meso: keeps the package import light

    sigma = SIGMA_4K * atlas_res / 4096.0
    d = np.asarray(d, dtype=np.float32)
    med = cv2.GaussianBlur(d, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) if sigma > 0.05 else d.copy()
    return med, d - med


def metrics(pred: np.ndarray, gt: dict, i: int, atlas_res: int, texel_mm: float) -> dict:
    """Per-sample sums for the pooled metrics of one prediction (window resolution) against
    sample ``i`` of a :func:`vhr.meso.dataset.load_split` dict; ``err`` and ``ang_map``: the
    (side, side) absolute error (mm) and angular error (degrees) maps."""
    ev, pig = gt["eval"][i], gt["pigment"][i]
    err = np.abs(pred - gt["total"][i])
    pm, ph = bands(pred, atlas_res)
    em = np.abs(pm - gt["medium"][i])
    eh = np.abs(ph - gt["high"][i])
    ang = angular_error_deg(normal_map(pred, texel_mm), normal_map(gt["total"][i], texel_mm))
    has = "wrinkle" in gt                       # without the mask both parts stay empty
    wr = gt["wrinkle"][i] & ev if has else np.zeros_like(ev)
    fl = ev & ~wr if has else wr
    return {"n_wr": int(wr.sum()), "l1_wr": float(err[wr].sum()), "n_flat": int(fl.sum()),
            "l1_flat": float(err[fl].sum()), "n": int(ev.sum()), "n_pig": int(pig.sum()), "l1": float(err[ev].sum()), "l1_pig": float(err[pig].sum()),
            "l1_medium": float(em[ev].sum()), "l1_high": float(eh[ev].sum()), "ang": float(ang[ev].sum()),
            "ang_pig": float(ang[pig].sum()), "err": err, "ang_map": ang}


def pool(rows: list[dict]) -> dict:
    """Means over every texel of a list of :func:`metrics` results: ``l1_mm``, ``l1_pigment_mm``,
    ``l1_medium_mm``, ``l1_high_mm``, ``l1_wrinkle_mm``, ``l1_flat_mm`` (0 without a ``wrinkle``
    mask), ``angular_deg``, ``angular_pigment_deg``, and the counts ``texels``, ``pigment_texels`` and
    ``wrinkle_texels``."""
    n = max(1, sum(r["n"] for r in rows))
    npg = max(1, sum(r["n_pig"] for r in rows))
    nwr, nfl = (max(1, sum(r.get(k, 0) for r in rows)) for k in ("n_wr", "n_flat"))
    return {"l1_mm": sum(r["l1"] for r in rows) / n, "l1_pigment_mm": sum(r["l1_pig"] for r in rows) / npg,
            "l1_medium_mm": sum(r["l1_medium"] for r in rows) / n, "l1_high_mm": sum(r["l1_high"] for r in rows) / n,
            "l1_wrinkle_mm": sum(r.get("l1_wr", 0.0) for r in rows) / nwr,
            "l1_flat_mm": sum(r.get("l1_flat", 0.0) for r in rows) / nfl,
            "angular_deg": sum(r["ang"] for r in rows) / n, "angular_pigment_deg": sum(r["ang_pig"] for r in rows) / npg,
            "texels": sum(r["n"] for r in rows), "pigment_texels": sum(r["n_pig"] for r in rows),
            "wrinkle_texels": sum(r.get("n_wr", 0) for r in rows)}


__all__ = ["SIGMA_4K", "bands", "metrics", "pool"]
