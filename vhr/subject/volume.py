"""A tetrahedral mesh of the head interior sharing the skin's vertices (seed 3.2, 3.4.4).

The seed builds its volumetric template with TetGen, which is AGPL; TetWild (``pytetwild``,
MPL-2.0) remeshes the surface, so its boundary would not be the template's vertices. This
module therefore tetrahedralizes the template's own skin vertices plus interior grid
points with scipy's Delaunay triangulation and keeps the tetrahedra whose centroid lies
inside the surface by the ray parity (the head cut is open at the neck,
eyes and mouth: each boundary loop is capped by a fan for that test only).
The first ``len(surface_ids)`` volume vertices are exactly the subject's skin vertices,
so the volumetric Laplacian of seed 3.4.4 acts on the same unknowns as the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Volume:
    """Tetrahedra of the head interior.

    vertices: (N, 3) metres; the first S are the skin vertices ``surface_ids`` (S,) of the
    template, in that order, the rest interior points. tets: (T, 4) vertex ids, positive
    orientation (det[b-a, c-a, d-a] > 0).
    """

    vertices: np.ndarray
    surface_ids: np.ndarray
    tets: np.ndarray

    @property
    def n_surface(self) -> int:
        return len(self.surface_ids)  # S: the skin vertices come first

    def volumes(self) -> np.ndarray:
        """(T,) signed tetrahedron volumes in m^3."""
        p = self.vertices[self.tets]
        return np.linalg.det(np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], 1)) / 6.0

    def laplacian(self):
        """Uniform (graph) Laplacian (N, N) scipy.sparse over the tetrahedra's edges."""
        import scipy.sparse as sp

        e = np.concatenate([self.tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
        e = np.unique(np.sort(e, axis=1), axis=0)
        n = len(self.vertices)
        A = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
        return sp.diags(np.asarray(A.sum(1)).ravel()) - A


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Vertex loops of the open boundary of a triangle mesh."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    b = e[cnt[inv.ravel()] == 1]
    nxt = {int(a): int(c) for a, c in b}
    loops, seen = [], set()
    for s in nxt:
        if s in seen:
            continue
        loop, v = [], s
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if len(loop) >= 3:
            loops.append(np.array(loop))
    return loops


def capped(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop with a fan around its centroid (for inside tests)."""
    v = [vertices]
    f = [faces]
    n = len(vertices)
    for loop in boundary_loops(faces):
        c = vertices[loop].mean(0)
        v.append(c[None])
        f.append(np.c_[loop[::-1], np.roll(loop[::-1], -1), np.full(len(loop), n)][:, [1, 0, 2]])
        n += 1
    return np.vstack(v), np.vstack(f)


def inside(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, cell: float = 0.004) -> np.ndarray:
    """Ray parity (+Z rays) of points (P, 3) against a closed triangle mesh -> (P,) bool.

    Exact per point: triangles are bucketed by their xy bounding boxes on a grid of
    ``cell`` metres and each point is tested against the triangles of its bucket."""
    tri = vertices[faces]
    lo = tri[..., :2].min(1)
    hi = tri[..., :2].max(1)
    o = np.minimum(points[:, :2].min(0), lo.min(0)) - cell
    ilo = np.floor((lo - o) / cell).astype(np.int64)
    ihi = np.floor((hi - o) / cell).astype(np.int64)
    ny = int(max(ihi[:, 1].max(), np.floor((points[:, 1].max() - o[1]) / cell))) + 2
    span = ihi - ilo + 1
    reps = span[:, 0] * span[:, 1]
    tid = np.repeat(np.arange(len(tri)), reps)
    k = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    cx = ilo[tid, 0] + k // span[tid, 1]
    cy = ilo[tid, 1] + k % span[tid, 1]
    key = cx * ny + cy
    order = np.argsort(key, kind="stable")
    key, tid = key[order], tid[order]
    points = points + [np.pi * 1e-9, np.e * 1e-9, 0.0]   # no ray exactly through a shared edge
    q = np.floor((points[:, :2] - o) / cell).astype(np.int64)
    qk = q[:, 0] * ny + q[:, 1]
    start = np.searchsorted(key, qk, "left")
    stop = np.searchsorted(key, qk, "right")
    n = stop - start
    qi = np.repeat(np.arange(len(points)), n)
    ti = tid[np.repeat(start, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))]
    a, b, c = tri[ti, 0], tri[ti, 1], tri[ti, 2]
    p = points[qi]
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    d = np.where(np.abs(d) < 1e-18, 1e-18, d)
    l1 = ((p[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1])) / d
    l2 = ((b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (p[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / d
    l0 = 1 - l1 - l2
    hit = (l0 >= 0) & (l1 > 0) & (l2 > 0)
    z = l0 * a[:, 2] + l1 * b[:, 2] + l2 * c[:, 2]
    hit &= z > p[:, 2]
    cnt = np.bincount(qi[hit], minlength=len(points))
    return (cnt % 2) == 1


def tetrahedralize(vertices: np.ndarray, skin_faces: np.ndarray, skin_ids: np.ndarray,
                   spacing: float = 0.012) -> Volume:
    """Tetrahedra of the region enclosed by the skin (see module docstring).

    vertices: (V, 3) subject vertices; skin_faces: (F, 3) ids into them; skin_ids: (S,)
    the vertices to share; spacing: interior grid step in metres."""
    from scipy.spatial import Delaunay, cKDTree

    vertices = np.asarray(vertices, np.float64)
    sv = vertices[skin_ids]
    lut = np.full(len(vertices), -1, np.int64)
    lut[skin_ids] = np.arange(len(skin_ids))
    f = lut[skin_faces]
    cv, cf = capped(sv, f)
    lo, hi = sv.min(0), sv.max(0)
    axes = [np.arange(lo[k] + spacing / 2, hi[k], spacing) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d, _ = cKDTree(sv).query(grid)
    grid = grid[d > 0.5 * spacing]
    inner = grid[inside(grid, cv, cf)]
    pts = np.vstack([sv, inner])
    tets = Delaunay(pts).simplices.astype(np.int64)
    tets = tets[inside(pts[tets].mean(1), cv, cf)]
    p = pts[tets]
    vol = np.linalg.det(np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], 1))
    tets = np.where((vol < 0)[:, None], tets[:, [0, 2, 1, 3]], tets)
    tets = tets[np.abs(vol) > 1e-13]
    return Volume(vertices=pts, surface_ids=np.asarray(skin_ids, np.int64), tets=tets)
