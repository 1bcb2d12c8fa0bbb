"""Geometric checks of a subject: mesh-mesh intersections, eyelid clearance, Hausdorff distance.

Two triangle meshes intersect iff an edge of one crosses a triangle of the other, so
:func:`mesh_intersections` counts edge-triangle crossings both ways (exact
Moller-Trumbore tests, vectorized, restricted to triangles near the other mesh).
"""

from __future__ import annotations

import numpy as np

from vhr.subject.eyes import eyelid_clearance
from vhr.subject.template import PARTS


def _edges(faces: np.ndarray) -> np.ndarray:
    return np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)


def segment_triangle_hits(p0: np.ndarray, p1: np.ndarray, tri: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(S,) number of triangles (F, 3, 3) crossed by each segment p0 -> p1 (S, 3)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    out = np.zeros(len(p0), np.int64)
    for s in range(0, len(p0), chunk):
        o = p0[s:s + chunk, None]
        d = (p1 - p0)[s:s + chunk, None]
        pv = np.cross(d, e2[None])
        det = (e1[None] * pv).sum(-1)
        ok = np.abs(det) > 1e-18
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o - tri[None, :, 0]
        u = (tv * pv).sum(-1) * inv
        qv = np.cross(tv, e1[None])
        v = (d * qv).sum(-1) * inv
        t = (e2[None] * qv).sum(-1) * inv
        eps = 1e-9
        hit = ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)
        out[s:s + chunk] = hit.sum(1)
    return out


def mesh_intersections(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray, margin: float = 0.005) -> int:
    """Number of edge-triangle crossings between meshes A and B (0 means no intersection)."""
    lo = np.maximum(va[np.unique(fa)].min(0), vb[np.unique(fb)].min(0)) - margin
    hi = np.minimum(va[np.unique(fa)].max(0), vb[np.unique(fb)].max(0)) + margin
    if np.any(lo > hi):
        return 0

    def near(v, f):
        c = v[f]
        return f[np.all((c.max(1) >= lo) & (c.min(1) <= hi), axis=1)]

    fa, fb = near(va, fa), near(vb, fb)
    if len(fa) == 0 or len(fb) == 0:
        return 0
    n = 0
    ea, eb = _edges(fa), _edges(fb)
    n += int(segment_triangle_hits(va[ea[:, 0]], va[ea[:, 1]], vb[fb]).sum())
    n += int(segment_triangle_hits(vb[eb[:, 0]], vb[eb[:, 1]], va[fa]).sum())
    return n


def teeth_lip_intersections(subject) -> dict:
    """Edge-triangle crossings of each tooth row with the outer skin (lips; the mouth
    interior, where the teeth sit in the gums, is excluded)."""
    v = subject.vertices
    skin = subject.part_faces("skin")
    return {p: mesh_intersections(v, subject.part_faces(p), v, skin) for p in ("teeth-upper", "teeth-lower")}


def eyelid_gaps_mm(subject) -> np.ndarray:
    """(2,) minimum distance (mm) between each eyeball sphere and the skin triangles."""
    return eyelid_clearance(subject.vertices, subject.skin_faces, subject.eye_pivots, subject.eye_radii) * 1e3


def hausdorff_mm(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray) -> dict:
    """Symmetric Hausdorff distance (mm) between two meshes with pymeshlab (vhr[geometry])."""
    try:
        import pymeshlab
    except ImportError as exc:  # pragma: no cover
        raise ImportError("hausdorff_mm() needs pymeshlab: pip install 'vhr[geometry]'") from exc
    def compact(v, f):  # pymeshlab samples every vertex: drop the unreferenced ones
        ids, inv = np.unique(np.asarray(f), return_inverse=True)
        return np.asarray(v, np.float64)[ids] * 1e3, inv.reshape(-1, 3).astype(np.int32)

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(*compact(va, fa)))
    ms.add_mesh(pymeshlab.Mesh(*compact(vb, fb)))
    ab = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleface=True)
    ba = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplevert=True, sampleface=True)
    return {"max": float(max(ab["max"], ba["max"])), "mean": float(0.5 * (ab["mean"] + ba["mean"])),
            "rms": float(np.sqrt(0.5 * (ab["RMS"] ** 2 + ba["RMS"] ** 2)))}


__all__ = ["PARTS", "eyelid_gaps_mm", "hausdorff_mm", "mesh_intersections", "segment_triangle_hits",
           "teeth_lip_intersections"]
