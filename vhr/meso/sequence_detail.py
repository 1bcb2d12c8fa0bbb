"""Detail enhancement over a performance: seed 3.3.6, "darker is deeper", against "dark is deep".

Seed 3.3.6: "we compute the difference between the texture of each frame and the texture
of the personalized template, and then filter it with an orientation-sensitive filter to
remove fine pores but retain wrinkles. We call this the wrinkle map, and we employ it as a
medium-frequency displacement, in addition to the high-frequency displacement obtained from
a high-pass filter of all texture details."

:func:`detail_sequence` takes the per-frame face-chart textures (extracted with the final,
phase-5 meshes, so a texel is the same skin point in every frame) and the personalized
template's index, and returns per-frame displacement maps (:func:`vhr.meso.darkdeep.
darker_is_deeper`). Its settings are fitted on the frames a caller chooses settings on
(``choose``) and scored once on the others (``score``), against the exact displacement:

* darker is deeper: both scales by least squares and the high-pass width (of
  ``HIGHPASS_SIZES``) by the lowest mean absolute error on the ``choose`` frames;
* dark is deep (Beeler et al. 2010), the seed's comparison: its high-pass width and scale
  fitted for the same L1 on the same frames (:func:`vhr.meso.darkdeep.fit_dark_is_deep`);
* the zero map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.meso.darkdeep import (
    DarkerIsDeeper,
    DarkIsDeepFit,
    dark_is_deep,
    darker_is_deeper,
    fit_dark_is_deep,
    fit_darker_is_deeper,
)

HIGHPASS_SIZES = (3, 5, 7, 9, 11, 15)


@dataclass(frozen=True, eq=False)
class SequenceDetail:
    """The result of :func:`detail_sequence`.

    medium, high, total: (N, H, W) float32 mm, the darker-is-deeper displacement of every
    frame (total = medium + high); dark_is_deep: (N, H, W) float32 mm, the baseline's;
    params / baseline: the fitted settings; l1: {"darker_is_deeper", "dark_is_deep", "zero"}:
    mean absolute error (mm) over the ``score`` frames' evaluated texels (NaN without
    ground truth); choose / score: the frame indices used for each.
    """

    medium: np.ndarray
    high: np.ndarray
    total: np.ndarray
    dark_is_deep: np.ndarray
    params: DarkerIsDeeper
    baseline: DarkIsDeepFit
    l1: dict
    choose: tuple
    score: tuple


def _l1(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, frames) -> float:
    e = [np.abs(pred[i] - gt[i])[mask[i]] for i in frames]
    e = np.concatenate(e) if e else np.zeros(0)
    return float(e.mean()) if len(e) else float("nan")


def detail_sequence(textures: np.ndarray, template_index: int, gt_mm: np.ndarray, mask: np.ndarray, *,
                    choose, score, sizes=HIGHPASS_SIZES) -> SequenceDetail:
    """Seed 3.3.6 over a sequence (module docstring).

    textures: (N, H, W, 3) linear face-chart textures; template_index: the personalized
    template frame; gt_mm: (N, H, W) exact displacement (mm) to fit and score against;
    mask: (N, H, W) or (H, W) bool, the texels that count (seen skin); choose / score:
    disjoint frame indices (settings are fitted on ``choose`` only)."""
    where = "detail_sequence()"
    tex = np.asarray(textures, np.float32)
    check(tex.ndim == 4 and tex.shape[-1] == 3 and len(tex) >= 2, where, "textures", "an (N >= 2, H, W, 3) array",
          tex.shape)
    n = len(tex)
    check(isinstance(template_index, (int, np.integer)) and 0 <= int(template_index) < n, where, "template_index",
          f"a frame index in [0, {n})", template_index)
    gt = np.asarray(gt_mm, np.float32)
    check(gt.shape == tex.shape[:3], where, "gt_mm", f"an array of shape {tex.shape[:3]}", gt.shape)
    m = np.asarray(mask, bool)
    m = np.broadcast_to(m, tex.shape[:3]) if m.shape == tex.shape[1:3] else m
    check(m.shape == tex.shape[:3], where, "mask", f"an (H, W) or {tex.shape[:3]} bool array", np.shape(mask))
    choose = tuple(int(i) for i in choose)
    score = tuple(int(i) for i in score)
    check(len(choose) >= 1 and all(0 <= i < n for i in choose), where, "choose", f">= 1 frame index in [0, {n})",
          choose)
    check(all(0 <= i < n for i in score) and not set(choose) & set(score), where, "score",
          "frame indices disjoint from choose", score)
    k = int(template_index)
    fit_data = {"total": gt[list(choose)], "tex_in": tex[list(choose)], "eval": m[list(choose)],
                "seed": list(choose)}
    best, best_l1 = None, np.inf
    for s in sizes:
        p = fit_darker_is_deeper(fit_data, lambda _i: tex[k], int(s))
        pred = np.stack([darker_is_deeper(tex[i], tex[k], p)["total"] for i in choose])
        l1 = _l1(pred, gt[list(choose)], m[list(choose)], range(len(choose)))
        if l1 < best_l1:
            best, best_l1 = p, l1
    maps = [darker_is_deeper(tex[i], tex[k], best) for i in range(n)]
    medium = np.stack([r["medium"] for r in maps])
    high = np.stack([r["high"] for r in maps])
    total = np.stack([r["total"] for r in maps])
    base = fit_dark_is_deep(fit_data, sizes=sizes)
    did = np.stack([dark_is_deep(tex[i], base.scale, base.size) for i in range(n)])
    l1 = {"darker_is_deeper": _l1(total, gt, m, score), "dark_is_deep": _l1(did, gt, m, score),
          "zero": _l1(np.zeros_like(gt), gt, m, score)}
    return SequenceDetail(medium, high, total, did, best, base, l1, choose, score)
