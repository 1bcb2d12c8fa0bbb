"""The closed-form per-vertex albedo that starts the refinement.

The appearance is unknown to the method: a per-vertex albedo, initialized here and then
optimized jointly with the geometry. Renders with albedo 1 give each view's shading S_k;
a vertex's albedo is its target / shading ratio over the views that see it, weighted by
``cos^2`` of the viewing angle.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vhr.io.images import sample_bilinear
from vhr.mesh import vertex_normals
from vhr.recon.inverse.visibility import visible_vertices
from vhr.stage.camera import Camera


def estimate_albedo(scene, params, cameras: Sequence[Camera], targets: Sequence[np.ndarray], v: np.ndarray,
                    f: np.ndarray, spp: int = 16, seed: int = 0) -> np.ndarray:
    """(V, C) closed-form per-vertex albedo: renders with albedo 1 give the shading S_k;
    albedo_i = sum_k w_ik T_k(p_ik) / sum_k w_ik S_k(p_ik) over the views that see vertex
    i (w = cos^2 of the viewing angle); vertices seen nowhere get the median.

    scene, params: :func:`vhr.recon.inverse.build_refine_scene` with albedo 1; targets:
    (H_k, W_k, C) linear images; v (V, 3), f (F, 3): the mesh of the scene.
    """
    import mitsuba as mi  # lazy: keeps ``import vhr.recon.inverse`` light

    n = vertex_normals(v, f, default=(0.0, 0.0, 0.0))
    C = targets[0].shape[2]
    num = np.zeros((len(v), C))
    den = np.zeros((len(v), C))
    wsum = np.zeros(len(v))
    for k, cam in enumerate(cameras):
        shade = np.asarray(mi.render(scene, params, sensor=k, spp=spp, seed=seed + 104729 * k))[..., :C]
        vis, px, w = visible_vertices(scene, cam, v, n)
        num += w[:, None] * sample_bilinear(targets[k], px)
        den += w[:, None] * sample_bilinear(shade, px)
        wsum += w
    lit = den.max(axis=0) > 0  # channels the light reaches (blue light: only blue)
    if not lit.any():
        lit[:] = True
    seen = (den[:, lit].min(axis=1) > 1e-6) & (wsum > 0.25)  # seen squarely enough by a view
    alb = np.zeros((len(v), C))
    alb[seen] = num[seen] / np.maximum(den[seen], 1e-6)
    alb[:, ~lit] = 0.0
    med = np.median(alb[seen], axis=0) if seen.any() else np.full(C, 0.5)
    alb[~seen] = med
    return np.clip(alb, 0.0, 4.0 * med)  # grazing / silhouette samples give outliers
