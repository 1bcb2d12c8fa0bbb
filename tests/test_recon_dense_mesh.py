"""Seed 3.4.3: the UV-grid dense mesh and the lookup at the artist vertices' UVs."""

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.recon.dense_mesh import build_dense_mesh, lookup, update_artist_vertices
from vhr.recon.laplacian import LaplacianDeformer


def uv_patch(k=9, lo=0.05, hi=0.95, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(lo, hi, k)
    u, v = np.meshgrid(t, t)
    uv = np.stack([u.ravel(), v.ravel()], 1)
    inner = (uv > lo + 1e-9).all(1) & (uv < hi - 1e-9).all(1)
    uv[inner] += rng.uniform(-0.02, 0.02, (int(inner.sum()), 2))
    i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
    a = (i * k + j).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + k + 1], 1), np.stack([a, a + k + 1, a + k], 1)])
    return uv, faces


def test_affine_surface_round_trip_is_exact():
    uv, faces = uv_patch()
    M = np.array([[0.2, 0.01], [-0.03, 0.25], [0.05, 0.02]])
    X = uv @ M.T + np.array([0.1, -0.2, 0.3])
    dm = build_dense_mesh(faces, uv, n=64)
    assert dm.valid.sum() > 0.7 * 64 * 64 and not dm.valid[0, 0]
    P = dm.positions(X)
    assert np.abs(P - dm.uv.reshape(-1, 2)[dm.vertex_ids] @ M.T - np.array([0.1, -0.2, 0.3])).max() < 1e-12
    back, ok = lookup(dm.to_grid(P), uv)
    inner = (uv > 0.07).all(1) & (uv < 0.93).all(1)           # boundary cells may touch invalid grid vertices
    assert ok[inner].all()
    assert np.abs(back[ok] - X[ok]).max() < 1e-12


def test_curved_surface_and_dense_update_lookup():
    uv, faces = uv_patch(k=13)

    def surf(q):
        return np.c_[q[:, 0], q[:, 1], 0.05 * np.sin(3 * q[:, 0]) * np.cos(2 * q[:, 1])]

    X = surf(uv)
    dm = build_dense_mesh(faces, uv, n=128)
    P = dm.positions(X)
    g = dm.uv.reshape(-1, 2)[dm.vertex_ids]
    # a smooth update applied on the dense mesh (as the flow would) is read back at the artist UVs
    bump = np.c_[np.zeros(len(g)), np.zeros(len(g)), 0.01 * np.exp(-((g - 0.5) ** 2).sum(1) / 0.02)]
    back, ok = lookup(dm.to_grid(P + bump), uv)
    expected = X + np.c_[np.zeros(len(uv)), np.zeros(len(uv)), 0.01 * np.exp(-((uv - 0.5) ** 2).sum(1) / 0.02)]
    assert ok.mean() > 0.6                                      # chart-border vertices are not
    assert np.abs(back[ok] - expected[ok]).max() < 1e-4         # O(h^2) with h = 1/127
    moved = update_artist_vertices(dm, P, P + bump, X, uv)       # displacement form: all vertices
    assert np.abs(moved - expected).max() < 1e-4
    # the grid triangulation is a valid surface for the (surface-only) Laplacian of 3.4.3
    d = LaplacianDeformer(P, dm.faces)
    res = d.solve(P + bump, np.ones(len(P)))
    assert np.abs(res.vertices - (P + bump)).max() < 1e-3


def test_per_corner_uvs_and_errors():
    uv, faces = uv_patch(k=5)
    dm = build_dense_mesh(faces, uv[faces], n=32)
    dm2 = build_dense_mesh(faces, uv, n=32)
    assert np.array_equal(dm.valid, dm2.valid)
    with pytest.raises(InputError, match="build_dense_mesh\\(\\): 'n'"):
        build_dense_mesh(faces, uv, n=1)
    _, ok = lookup(dm.to_grid(dm.positions(np.c_[uv, np.zeros(len(uv))])), np.array([[1.5, 0.5], [0.01, 0.01]]))
    assert not ok.any()
