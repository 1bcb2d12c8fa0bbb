"""Errors of a reconstructed mesh against the simulator's exact geometry, in millimetres.

Both need one topology (the template's): the geometric error is the distance from each
vertex to the ground-truth surface (exact point-triangle distance,
:func:`vhr.mesh.surface_distance`); the correspondence error is ``|x_i - x_i^gt|`` for the
same vertex i, which a mesh that slid along the surface keeps (seed 3.4.2's reason for
tracking one topology). Used by :func:`vhr.recon.evaluate.score` and the refinement's
experiments (notebook 03).
"""

from __future__ import annotations

import numpy as np

from vhr.errors import check
from vhr.mesh import surface_distance


def vertex_errors_mm(vertices: np.ndarray, gt_vertices: np.ndarray, gt_faces: np.ndarray,
                     ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(surface (N,), correspondence (N,)) errors in mm of the vertices ``ids`` (indices or a
    (V,) bool mask) of ``vertices`` (V, 3) against ``gt_vertices`` (V, 3) and its surface
    ``gt_faces`` (F, 3)."""
    d = surface_distance(vertices[ids], gt_vertices, gt_faces) * 1e3
    c = np.linalg.norm(vertices[ids] - gt_vertices[ids], axis=1) * 1e3
    return d, c


def geometry_errors_mm(vertices: np.ndarray, gt_vertices: np.ndarray, gt_faces: np.ndarray,
                       mask: np.ndarray | None = None) -> dict[str, float]:
    """Errors of a mesh in template order against the ground truth, in millimetres.

    Returns {"median_mm", "p90_mm"} of the distance of each vertex to the ground-truth
    surface (``gt_faces``), and {"corr_median_mm", "corr_p90_mm"} of |v_i - v_i_gt|
    (correspondence), over the vertices in ``mask`` ((V,) bool, default all).
    """
    v = np.asarray(vertices, dtype=np.float64)
    g = np.asarray(gt_vertices, dtype=np.float64)
    check(v.shape == g.shape, "geometry_errors_mm()", "vertices", f"of the ground truth's shape {g.shape}", v.shape)
    m = np.ones(len(v), bool) if mask is None else np.asarray(mask, bool)
    d, c = vertex_errors_mm(v, g, gt_faces, m)
    return {"median_mm": float(np.median(d)), "p90_mm": float(np.percentile(d, 90)),
            "corr_median_mm": float(np.median(c)), "corr_p90_mm": float(np.percentile(c, 90))}
