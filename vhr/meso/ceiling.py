"""How much displacement an input texel can hold, before any dataset is rendered (seed 4.3-4.5).

Texture2Disp sees the texture at the atlas's face window divided by the super-resolution
factor, and predicts D_L and D_H there; detail finer than that input texel has to come from
the SR network, which sees only the predicted D_H. For stochastic detail (pores, fine
creases: :func:`vhr.subject.skin.make_skin`) whose phase the coarse map does not fix, the
L1-optimal upsampling is close to a smooth interpolation, so the exact map box-downsampled
to the input grid and bicubic back up (the evaluation's ``oracle_input_res`` row) bounds
what the whole method can reach. :func:`texel_ceiling` scores that oracle for any atlas
resolution and SR factor from the subject generator alone, as a share of the zero map's L1: a goal "at most 1/k of the zero map" is out
of reach for any method where the ratio is above 1/k. At coarse inputs (several mm) the
ratio can exceed 1: bicubic interpolation of the box means of sparse pits overshoots, and the
zero map is then the better answer (the bound is min(ratio, 1)).

The mask is the skin of the face region (the evaluation also drops texels no camera sees
well, which needs renders), and pigment-only texels are :func:`vhr.meso.dataset.pigment_mask`.

The evaluation's ground-truth references (:data:`ORACLES`, :func:`oracle_predictions`: what
a perfect prediction of some of the subject's detail components would score, not methods):
``oracle_wrinkles`` knows the wrinkles and raised moles exactly and nothing of the pores and
creases; ``oracle_input_res`` is the input-texel oracle above (:func:`input_res_oracle`).
The same components split the evaluated texels into "wrinkle" texels (:func:`wrinkle_masks`:
wrinkles or raised moles deeper than :data:`WRINKLE_MM`) and "flat" ones, so the scores say where
a method's error lies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

import vhr.subject as vs
from vhr.errors import check
from vhr.meso.dataset import EXPRESSIONS, face_mm_per_texel, face_window, pigment_mask, skin_mask
from vhr.meso.resample import area_down, resize
from vhr.progress import progress
from vhr.subject.skin import make_skin, surface_maps

ORACLES = ("oracle_wrinkles", "oracle_input_res")
# texels where the wrinkles and raised moles are deeper than this (mm) are the metrics' "wrinkle" texels
WRINKLE_MM = 0.01


@dataclass(frozen=True)
class CeilingRow:
    """One SR factor of :func:`texel_ceiling` (L1 in mm, means over the maps' masked texels).

    factor: the SR factor (1: the atlas itself, error 0); input_texel_mm: the input's texel
    on the face; l1_mm, l1_pigment_mm: the oracle's L1 overall and on pigment-only skin;
    ratio, ratio_pigment: the same divided by the zero map's.
    """

    factor: int
    input_texel_mm: float
    l1_mm: float
    l1_pigment_mm: float
    ratio: float
    ratio_pigment: float


@dataclass(frozen=True)
class Ceiling:
    """Result of :func:`texel_ceiling`: ``rows`` per factor; ``zero_mm`` and
    ``zero_pigment_mm``: the zero map's L1 (the mean absolute displacement); ``res``, the atlas
    side; ``mm_per_texel``: the atlas texel on the face (median); ``samples``: (seed, expression)."""

    res: int
    mm_per_texel: float
    zero_mm: float
    zero_pigment_mm: float
    rows: tuple[CeilingRow, ...]
    samples: tuple[tuple[int, str], ...]


def texel_ceiling(seeds: Sequence[int], expressions: Sequence[str], res: int,
                  factors: Sequence[int] = (2, 4, 8), show_progress: bool = False) -> Ceiling:
    """Score the input-texel oracle (module docstring) on the subjects ``seeds`` x ``expressions``
    at a ``res`` atlas, in the evaluation's face window (:func:`vhr.meso.dataset.face_window`)."""
    w = "texel_ceiling()"
    check(len(seeds) > 0, w, "seeds", "at least one identity seed", list(seeds))
    check(len(expressions) > 0 and all(e in EXPRESSIONS for e in expressions), w, "expressions",
          f"names from {list(EXPRESSIONS)}", list(expressions))
    check(res >= 64 and res & (res - 1) == 0, w, "res", "a power of two >= 64", res)
    sm = surface_maps(res)
    face = sm.regions["face"] > 0.5
    r0, c0, side = face_window(face)
    factors = [int(f) for f in factors]
    check(all(f >= 1 and side % f == 0 and side // f >= 8 for f in factors), w, "factors",
          f"integers >= 1 dividing the face window ({side}) into at least 8 texels", factors)
    win = (slice(r0, r0 + side), slice(c0, c0 + side))
    mm = face_mm_per_texel(sm, sm.mask)
    sums = np.zeros((len(factors) + 1, 2))
    counts = np.zeros(2)
    samples = [(int(s), e) for s in seeds for e in expressions]
    for seed, expr in progress(samples, desc="texel ceiling", disable=not show_progress):
        subj = vs.make(seed, expr, texture_res=res)
        ev = (skin_mask(subj.skin, sm) & face)[win]
        pig = pigment_mask(subj)[win] & ev
        d = subj.skin.displacement_mm[win].astype(np.float32)
        counts += (ev.sum(), pig.sum())
        sums[0] += (np.abs(d[ev]).sum(dtype=np.float64), np.abs(d[pig]).sum(dtype=np.float64))
        for k, f in enumerate(factors, start=1):
            e = np.abs(input_res_oracle(d, f) - d)
            sums[k] += (e[ev].sum(dtype=np.float64), e[pig].sum(dtype=np.float64))
    check(counts[1] > 0, w, "seeds", "subjects with pigment-only texels in the face window", list(seeds))
    means = sums / counts
    rows = tuple(CeilingRow(f, mm * f, float(means[k, 0]), float(means[k, 1]),
                            float(means[k, 0] / means[0, 0]), float(means[k, 1] / means[0, 1]))
                 for k, f in enumerate(factors, start=1))
    return Ceiling(res=int(res), mm_per_texel=mm, zero_mm=float(means[0, 0]), zero_pigment_mm=float(means[0, 1]),
                   rows=rows, samples=tuple(samples))


def input_res_oracle(disp: np.ndarray, scale: int) -> np.ndarray:
    """The exact (side, side) map at the network's input grid: box-downsampled by ``scale``
    and bicubic back up, as ``no_sr`` upsamples (``scale`` 1: the map itself)."""
    return resize(area_down(disp, scale), disp.shape[0]) if scale > 1 else disp


def wrinkle_maps(split_d: dict) -> list[np.ndarray] | None:
    """Per sample of a split, the (side, side) mm map of its expression wrinkles (forehead, crow's
    feet, nasolabial) and raised moles from :func:`vhr.subject.skin.make_skin` (``parts=True``);
    None when the components do not reproduce the dataset's displacement (a dataset written by
    another version of the subject generator)."""
    r0, c0, side = split_d["window"]
    win = (slice(r0, r0 + side), slice(c0, c0 + side))
    out = []
    for i, (seed, expr) in enumerate(zip(split_d["seed"], split_d["expression"])):
        subj = vs.make(int(seed), expr, 64)
        sk, parts = make_skin(int(seed), subj.identity, subj.expression, int(split_d["atlas_res"]), parts=True)
        if not np.allclose(sk.displacement_mm[win], split_d["total"][i], atol=1e-5):
            return None
        wr = parts["forehead"] + parts["crows_feet"] + parts["nasolabial"] + parts["raised_moles"]
        out.append(wr[win].astype(np.float32))
    return out


def wrinkle_masks(split_d: dict, wrinkles: list[np.ndarray], threshold_mm: float = WRINKLE_MM) -> list[np.ndarray]:
    """The ``eval`` texels of each sample where :func:`wrinkle_maps` is deeper than ``threshold_mm``
    (the metrics' ``wrinkle`` mask, :func:`vhr.meso.metrics.metrics`; the other eval texels are "flat")."""
    return [ev & (np.abs(w) > threshold_mm) for ev, w in zip(split_d["eval"], wrinkles)]


def oracle_predictions(split_d: dict, scale: int,
                       wrinkles: list[np.ndarray] | None = None) -> dict[str, list[np.ndarray]] | None:
    """Ground-truth references (:data:`ORACLES`) of a split's samples, (side, side) mm each
    (``wrinkles``: :func:`wrinkle_maps` of the split, computed when not given); None when the
    components do not reproduce the dataset's displacement."""
    wrinkles = wrinkle_maps(split_d) if wrinkles is None else wrinkles
    if wrinkles is None:
        return None
    return {"oracle_wrinkles": list(wrinkles),
            "oracle_input_res": [input_res_oracle(t, scale) for t in split_d["total"]]}


__all__ = ["ORACLES", "WRINKLE_MM", "Ceiling", "CeilingRow", "input_res_oracle", "oracle_predictions", "texel_ceiling",
           "wrinkle_maps", "wrinkle_masks"]
