"""Dense mesh on a UV grid (seed 3.4.3).

The artist mesh's flow updates alias (flow between vertices is ignored), so the seed also
updates an auxiliary mesh of 512 x 512 = 262,144 vertices on a regular UV grid, regularises
it with the surface Laplacian only, and reads the artist vertices back at their UVs.

- :func:`build_dense_mesh`: for every grid UV, the artist triangle containing it and its
  barycentric coordinates (UV triangles rasterised onto the grid; a point-location
  structure is not needed for a regular grid); grid triangles over the covered vertices.
- :meth:`DenseMesh.positions`: dense positions from artist positions (barycentric).
- :func:`lookup`: positions of a dense grid at arbitrary UVs (the artist vertices'),
  by barycentric interpolation in the grid triangle containing the UV.

Grid vertex (i, j) sits at ``uv = (j / (n - 1), i / (n - 1))``; each cell is split along
its (i, j)-(i + 1, j + 1) diagonal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check

DENSE_GRID = 512  #: seed 3.4.3: 512 x 512 vertices


@dataclass(frozen=True, eq=False)
class DenseMesh:
    """A UV-grid mesh bound to an artist mesh.

    n: grid size; valid: (n, n) bool, grid UV inside some artist UV triangle;
    face: (n, n) int artist face index (-1 where invalid); bary: (n, n, 3) barycentric
    coordinates in that face; vertex_ids: (K,) flat indices (i * n + j) of the valid grid
    vertices; faces: (M, 3) grid triangles indexing ``vertex_ids`` (compact numbering);
    artist_faces: (F, 3) the artist mesh's triangles (vertex indices, for positions).
    """

    n: int
    valid: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    vertex_ids: np.ndarray
    faces: np.ndarray
    artist_faces: np.ndarray

    @property
    def uv(self) -> np.ndarray:
        """(n, n, 2) UV of every grid vertex."""
        t = np.linspace(0.0, 1.0, self.n)
        u, v = np.meshgrid(t, t)
        return np.stack([u, v], axis=2)

    def positions(self, artist_vertices: np.ndarray) -> np.ndarray:
        """(K, 3) positions of the valid grid vertices from artist positions (V, 3)."""
        X = np.asarray(artist_vertices, dtype=np.float64)
        fi = self.face.ravel()[self.vertex_ids]
        b = self.bary.reshape(-1, 3)[self.vertex_ids]
        tri = X[self.artist_faces[fi]]                       # (K, 3, 3)
        return np.einsum("kc,kcd->kd", b, tri)

    def to_grid(self, positions: np.ndarray) -> np.ndarray:
        """(n, n, 3) grid with NaN at invalid vertices from compact (K, 3) positions."""
        g = np.full((self.n * self.n, 3), np.nan)
        g[self.vertex_ids] = positions
        return g.reshape(self.n, self.n, 3)


def build_dense_mesh(faces: np.ndarray, uvs: np.ndarray, n: int = DENSE_GRID) -> DenseMesh:
    """Bind an n x n UV grid to an artist mesh with UVs.

    faces: (F, 3) vertex indices; uvs: (V, 2) per-vertex UVs, or (F, 3, 2) per-corner UVs
    (meshes with seams). Grid vertices outside every UV triangle are invalid; where UV
    triangles overlap the later face wins.
    """
    where = "build_dense_mesh()"
    check(int(n) >= 2, where, "n", ">= 2", n)
    n = int(n)
    F = np.asarray(faces, dtype=np.int64)
    check(F.ndim == 2 and F.shape[1] == 3, where, "faces", "an (F, 3) array", F.shape)
    U = np.asarray(uvs, dtype=np.float64)
    if U.ndim == 2:
        check(U.shape[1] == 2 and F.max() < len(U), where, "uvs", "(V, 2) per vertex or (F, 3, 2) per corner", U.shape)
        corner = U[F]
    else:
        check(U.shape == (len(F), 3, 2), where, "uvs", f"(V, 2) or ({len(F)}, 3, 2)", U.shape)
        corner = U
    g = corner * (n - 1)                                   # grid coordinates (x = j, y = i)
    face = -np.ones((n, n), dtype=np.int64)
    bary = np.zeros((n, n, 3))
    lo = np.clip(np.ceil(g.min(1) - 1e-9), 0, n - 1).astype(np.int64)
    hi = np.clip(np.floor(g.max(1) + 1e-9), 0, n - 1).astype(np.int64)
    for f in range(len(F)):
        (x0, y0), (x1, y1), (x2, y2) = g[f]
        den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if abs(den) < 1e-15 or hi[f, 0] < lo[f, 0] or hi[f, 1] < lo[f, 1]:
            continue
        jj, ii = np.meshgrid(np.arange(lo[f, 0], hi[f, 0] + 1), np.arange(lo[f, 1], hi[f, 1] + 1))
        b0 = ((y1 - y2) * (jj - x2) + (x2 - x1) * (ii - y2)) / den
        b1 = ((y2 - y0) * (jj - x2) + (x0 - x2) * (ii - y2)) / den
        b2 = 1.0 - b0 - b1
        inside = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9)
        face[ii[inside], jj[inside]] = f
        bary[ii[inside], jj[inside]] = np.stack([b0[inside], b1[inside], b2[inside]], axis=1)
    valid = face >= 0
    ids = np.flatnonzero(valid)
    compact = -np.ones(n * n, dtype=np.int64)
    compact[ids] = np.arange(len(ids))
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    tris = compact[tris]
    tris = tris[(tris >= 0).all(1)]
    return DenseMesh(n, valid, face, bary, ids, tris, F)


def lookup(grid_positions: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of an (n, n, 3) grid (NaN = invalid) at (P, 2) UVs, by barycentric interpolation.

    Returns (points (P, 3), ok (P,) bool); ok is False (points NaN) where the UV is outside
    [0, 1]^2 or a corner of its grid triangle is invalid.
    """
    G = np.asarray(grid_positions, dtype=np.float64)
    check(G.ndim == 3 and G.shape[0] == G.shape[1] and G.shape[2] == 3 and G.shape[0] >= 2, "lookup()",
          "grid_positions", "an (n, n, 3) array", G.shape)
    n = G.shape[0]
    q = np.asarray(uv, dtype=np.float64).reshape(-1, 2) * (n - 1)
    inside = (q >= -1e-9).all(1) & (q <= n - 1 + 1e-9).all(1)
    q = np.clip(q, 0, n - 1)
    j0 = np.minimum(np.floor(q[:, 0]).astype(np.int64), n - 2)
    i0 = np.minimum(np.floor(q[:, 1]).astype(np.int64), n - 2)
    fx, fy = q[:, 0] - j0, q[:, 1] - i0
    low = fx >= fy
    p00, p01, p11, p10 = G[i0, j0], G[i0, j0 + 1], G[i0 + 1, j0 + 1], G[i0 + 1, j0]
    # lower triangle (00, 01, 11) where fx >= fy, upper (00, 11, 10) otherwise
    out = np.where(low[:, None],
                   (1 - fx)[:, None] * p00 + (fx - fy)[:, None] * p01 + fy[:, None] * p11,
                   (1 - fy)[:, None] * p00 + fx[:, None] * p11 + (fy - fx)[:, None] * p10)
    ok = inside & np.isfinite(out).all(1)
    out[~ok] = np.nan
    return out, ok


def update_artist_vertices(dense: DenseMesh, dense_before: np.ndarray, dense_after: np.ndarray,
                           artist_vertices: np.ndarray, artist_uvs: np.ndarray) -> np.ndarray:
    """(V, 3) artist positions moved by the dense mesh's update, read at the artist UVs.

    dense_before, dense_after: (K, 3) dense positions before and after the flow update and
    surface-Laplacian regularisation; artist_vertices: (V, 3); artist_uvs: (V, 2). The
    displacement ``after - before`` is filled a few grid cells past the UV charts
    (:func:`vhr.recon.warp.fill_holes`), so vertices on chart borders, whose grid triangle
    has corners outside the chart, are updated too; UVs outside [0, 1]^2 keep their position.
    """
    from vhr.recon.warp import fill_holes

    A = np.asarray(dense_after, dtype=np.float64)
    B = np.asarray(dense_before, dtype=np.float64)
    K = len(dense.vertex_ids)
    check(A.shape == (K, 3) and B.shape == (K, 3), "update_artist_vertices()", "dense_after",
          f"({K}, 3) like dense_before", (A.shape, B.shape))
    X = np.asarray(artist_vertices, dtype=np.float64)
    disp = dense.to_grid(A - B)
    filled = fill_holes(disp, dense.valid, "biharmonic", band_px=3).astype(np.float64)
    d, ok = lookup(filled, artist_uvs)
    return X + np.where(ok[:, None], d, 0.0)


# ----------------------------------------------------------------- the dense update (3.4.3)
def artist_uvs(faces: np.ndarray, corner_uvs: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V, 2) one UV per artist vertex (a corner's; on a seam, the last face's), NaN for
    vertices of no face in ``faces``. corner_uvs: (F, 3, 2)."""
    out = np.full((int(n_vertices), 2), np.nan)
    out[np.asarray(faces, np.int64).ravel()] = np.asarray(corner_uvs, np.float64).reshape(-1, 2)
    return out


def dense_states(dense: DenseMesh, states) -> list:
    """Per view, the artist :class:`vhr.recon.update.ViewState` carried to the dense vertices:
    ``facing`` interpolated barycentrically, ``visible`` where all three corners are."""
    from vhr.recon.update import ViewState

    fi = dense.face.ravel()[dense.vertex_ids]
    b = dense.bary.reshape(-1, 3)[dense.vertex_ids]
    tri = dense.artist_faces[fi]
    return [ViewState(None, np.asarray(s.visible)[tri].all(1), (b * np.asarray(s.facing)[tri]).sum(1))
            for s in states]


def grid_laplacian(dense: DenseMesh):
    """(K, K) scipy.sparse graph Laplacian (degree - adjacency) of the grid triangles: the
    surface Laplacian of a regular UV grid (uniform weights; every cell is the same shape)."""
    import scipy.sparse as sp

    F = dense.faces
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    K = len(dense.vertex_ids)
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(K, K)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    return (sp.diags(np.asarray(A.sum(1)).ravel()) - A).tocsr()


def smooth_displacement(laplacian, targets: np.ndarray, confidence: np.ndarray, positions: np.ndarray,
                        smooth: float) -> np.ndarray:
    """(K, 3) the dense update regularised by the surface Laplacian:
    ``argmin_d sum_i w_i |d_i - (t_i - x_i)|^2 + mu d^T L d`` with ``mu = smooth * mean(w > 0)``,
    i.e. ``(W + mu L) d = W (t - x)`` (one sparse factorisation, three right-hand sides).
    Vertices without a cue (w = 0, t NaN) are filled by the Laplacian from their neighbours."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import factorized

    w = np.where(np.isfinite(targets).all(1), np.asarray(confidence, np.float64), 0.0)
    if not (w > 0).any():
        return np.zeros_like(np.asarray(positions, np.float64))
    r = np.where(w[:, None] > 0, np.asarray(targets, np.float64) - positions, 0.0)
    mu = float(smooth) * float(w[w > 0].mean())
    # a tiny ridge keeps grid components without any cue (islands) non-singular: they stay put
    M = (sp.diags(w + 1e-9 * mu) + mu * laplacian).tocsc()
    solve = factorized(M)
    return np.stack([solve(w * r[:, c]) for c in range(3)], axis=1)


def dense_targets(dense: DenseMesh, laplacian, X: np.ndarray, update, uv: np.ndarray, positions: np.ndarray,
                  smooth: float) -> tuple[np.ndarray, np.ndarray]:
    """Seed 3.4.3: artist targets (V, 3) (NaN: none) and confidences (V,) from the dense update.

    update: the :class:`vhr.recon.update.UpdateResult` of the dense vertices at ``positions``
    (K, 3); uv: (V, 2) artist UVs (:func:`artist_uvs`). The dense displacement is regularised
    (:func:`smooth_displacement`) and read at the artist UVs (:func:`update_artist_vertices`);
    an artist vertex's confidence is the summed cue weight of the dense vertices around it
    (looked up the same way)."""
    d = smooth_displacement(laplacian, update.targets, update.confidence, positions, smooth)
    X = np.asarray(X, np.float64)
    has_uv = np.isfinite(uv).all(1)
    uv0 = np.where(has_uv[:, None], uv, -1.0)
    T = update_artist_vertices(dense, positions, positions + d, X, uv0)
    w = np.where(np.isfinite(update.targets).all(1), update.confidence, 0.0)
    wg, ok = lookup(dense.to_grid(np.repeat(w[:, None], 3, axis=1)), uv0)
    conf = np.where(ok & has_uv, np.nan_to_num(wg[:, 0]), 0.0)
    T = np.where((conf > 0)[:, None], T, np.nan)
    return T, conf
