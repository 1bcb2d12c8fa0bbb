"""Soft-thresholding of the networks' detail towards the atlas prior, its threshold fitted on validation.

Not in the seed. Texture2Disp predicts the residual ``r`` of the displacement from the atlas
prior (:attr:`vhr.meso.settings.Settings.prior`); where the texture says little (plain skin)
the small networks still put a faint residual of their own, and under the evaluation's L1
the estimate that does not know the sign of a small residual is the prior itself. The
soft threshold ``sign(r) max(|r| - tau, 0)`` (the L1-penalised estimate of ``r``, the shrinkage
of wavelet denoising) removes residuals below ``tau`` and keeps the deep wrinkles, less
``tau``. :func:`fit_shrink` chooses ``tau`` on the validation identities, as
:mod:`vhr.meso.darkdeep` fits the baselines' scales, by the evaluation's own metric (the L1 over
the scored texels at the output resolution); ``tau`` 0 is among the candidates, so the fit
never does worse on validation than the raw network. The bundle keeps it
(:func:`write_shrink`, :attr:`vhr.meso.model.Model.shrink_mm`), so ``vhr meso infer`` gives the
evaluated predictions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.io.atomic import atomic_path

# candidate thresholds (mm): 0 to 0.02 in steps of 0.0005 (the detail's L1 is about 0.01 mm), then
# coarser to 1 mm, past the deepest detail (a threshold there leaves the prior alone)
SHRINK_GRID_MM = tuple(round(0.0005 * k, 4) for k in range(41)) + (0.025, 0.03, 0.04, 0.05, 0.07, 0.1, 0.15,
                                                                    0.2, 0.3, 0.5, 0.7, 1.0)


def soft_threshold(r: np.ndarray, tau: float) -> np.ndarray:
    """``sign(r) * max(|r| - tau, 0)`` (float32, ``r``'s shape)."""
    r = np.asarray(r, dtype=np.float32)
    return (np.sign(r) * np.maximum(np.abs(r) - np.float32(tau), 0.0)).astype(np.float32)


@dataclass(frozen=True)
class ShrinkFit:
    """Result of :func:`fit_shrink`: ``tau_mm`` (the chosen threshold), ``l1_mm`` (its validation
    L1), ``l1_raw_mm`` (the L1 at ``tau`` 0), and ``grid_mm`` / ``l1_grid_mm`` (every candidate, its L1)."""

    tau_mm: float
    l1_mm: float
    l1_raw_mm: float
    grid_mm: tuple[float, ...]
    l1_grid_mm: tuple[float, ...]

    def summary(self) -> dict:
        """``tau_mm``, ``l1_mm`` and ``l1_raw_mm`` (the grid left out), for ``results.json``."""
        return {"tau_mm": self.tau_mm, "l1_mm": self.l1_mm, "l1_raw_mm": self.l1_raw_mm}


def fit_shrink(preds, prior: np.ndarray, split_d: dict, grid=SHRINK_GRID_MM) -> ShrinkFit:
    """The ``tau`` of ``grid`` (mm, 0 included) with the lowest L1 of ``prior + soft_threshold(p -
    prior, tau)`` over the ``eval`` texels of ``split_d`` (pooled, as :func:`vhr.meso.metrics.pool`);
    ``preds``: one (side, side) prediction per sample of the split, prior included."""
    prior = np.asarray(prior, dtype=np.float32)
    check(len(preds) == len(split_d["total"]) and len(preds) > 0, "fit_shrink()", "preds",
          f"one prediction per sample of the split ({len(split_d['total'])})", len(preds))
    grid = tuple(float(t) for t in grid)
    check(0.0 in grid and min(grid) >= 0.0, "fit_shrink()", "grid", "thresholds >= 0 including 0", grid)
    r = np.concatenate([np.asarray(p, np.float32)[m] - prior[m] for p, m in zip(preds, split_d["eval"])])
    e = np.concatenate([t[m] - prior[m] for t, m in zip(split_d["total"], split_d["eval"])]).astype(np.float32)
    l1 = tuple(float(np.mean(np.abs(soft_threshold(r, t) - e))) for t in grid)
    k = int(np.argmin(l1))
    return ShrinkFit(tau_mm=grid[k], l1_mm=l1[k], l1_raw_mm=l1[grid.index(0.0)], grid_mm=grid, l1_grid_mm=l1)


def shrink_predictions(preds, prior: np.ndarray, tau: float) -> list[np.ndarray]:
    """``prior + soft_threshold(p - prior, tau)`` for each prediction ``p`` (prior included)."""
    prior = np.asarray(prior, dtype=np.float32)
    return [(prior + soft_threshold(np.asarray(p, np.float32) - prior, tau)).astype(np.float32) for p in preds]


def write_shrink(path, tau: float) -> None:
    """Store ``tau`` (mm) in a model bundle (``shrink_mm``; rewritten atomically)."""
    import torch  # lazy: torch only where bundles are read

    from vhr.meso.model import MODEL_KIND
    from vhr.meso.texture2disp import read_checkpoint

    check(float(tau) >= 0.0, "write_shrink()", "tau", ">= 0 (mm)", tau)
    ck = read_checkpoint(path, MODEL_KIND, "write_shrink()")
    ck["shrink_mm"] = float(tau)
    with atomic_path(path) as tmp:
        torch.save(ck, tmp)


__all__ = ["SHRINK_GRID_MM", "ShrinkFit", "fit_shrink", "shrink_predictions", "soft_threshold", "write_shrink"]
