"""Midpoint (1-to-4) subdivision as a linear map of the vertices: the finer mesh that
carries the albedo when ``RefineConfig.albedo_subdiv > 0`` (same surface, more samples)."""

from __future__ import annotations

import numpy as np


def midpoint_subdivision(faces: np.ndarray, n_vertices: int, levels: int):
    """Midpoint (1-to-4) subdivision ``levels`` times, as linear maps of the input vertices.

    Returns ``(faces_s (F 4^levels, 3), idx (V_s, M), w (V_s, M))`` with ``M <= 2^levels``:
    subdivided vertex j is ``sum_m w[j, m] v[idx[j, m]]``; the first ``n_vertices`` are
    the input vertices themselves.
    """
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    A = sp.identity(int(n_vertices), format="csr")
    nv = int(n_vertices)
    for _ in range(int(levels)):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv_ = np.unique(e, axis=0, return_inverse=True)
        mid = nv + inv_.reshape(3, -1).T  # (F, 3): ab, bc, ca
        rows = np.r_[np.arange(nv), nv + np.repeat(np.arange(len(ue)), 2)]
        cols = np.r_[np.arange(nv), ue.ravel()]
        vals = np.r_[np.ones(nv), np.full(2 * len(ue), 0.5)]
        S = sp.csr_matrix((vals, (rows, cols)), shape=(nv + len(ue), nv))
        A = (S @ A).tocsr()
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        f = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]])
        nv += len(ue)
    M = max(1, int(np.diff(A.indptr).max()))  # at most 2^levels (3 for two levels)
    idx = np.zeros((nv, M), dtype=np.int64)
    w = np.zeros((nv, M))
    for m in range(M):
        has = np.diff(A.indptr) > m
        pos = A.indptr[:-1][has] + m
        idx[has, m] = A.indices[pos]
        w[has, m] = A.data[pos]
    return f, idx, w
