"""The equal-wall-time baseline of ``vhr recon evaluate``: Mitsuba inverse rendering with
LargeSteps alone, started from the landmark fit instead of the flow-warped mesh."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from vhr.errors import check
from vhr.recon.inverse.config import RefineConfig, RefineResult
from vhr.recon.inverse.optimize import refine
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def largesteps_baseline(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera],
                        images: Sequence[np.ndarray], dome: Dome, pattern: Pattern, seconds: float,
                        config: RefineConfig = RefineConfig(), fixed: np.ndarray | None = None,  # noqa: B008 (frozen)
                        progress: bool = True, masks: Sequence[np.ndarray] | None = None) -> RefineResult:
    """Mitsuba inverse rendering with LargeSteps alone, from the landmark initialization, for
    ``seconds`` of wall time (the pipeline's time per frame).

    It is :func:`vhr.recon.inverse.refine` with ``time_budget_s = seconds`` and iterations
    unbounded in practice (100000): the same optimizer, loss and light, started from the
    landmark-fitted template instead of the flow-warped mesh.
    """
    check(np.isfinite(seconds) and seconds > 0, "largesteps_baseline()", "seconds", "> 0", seconds)
    cfg = replace(config, time_budget_s=float(seconds), iterations=100000)
    return refine(vertices, faces, cameras, images, dome, pattern, cfg, fixed=fixed, progress=progress, masks=masks)
