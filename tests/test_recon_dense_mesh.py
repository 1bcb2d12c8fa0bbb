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


def test_grid_laplacian_and_smoothing_known_answers():
    """The graph Laplacian annihilates constants; the regularised update reproduces a
    uniform displacement exactly, fills cue-less vertices from their neighbours, and tends
    to the raw cues as the smoothing weight goes to zero."""
    from vhr.recon.dense_mesh import grid_laplacian, smooth_displacement

    uv, faces = uv_patch()
    X = np.c_[uv, 0.1 * uv[:, 0] ** 2]
    dm = build_dense_mesh(faces, uv, n=48)
    L = grid_laplacian(dm)
    K = len(dm.vertex_ids)
    assert L.shape == (K, K) and np.abs(L @ np.ones(K)).max() < 1e-12
    assert np.abs((L - L.T).toarray()).max() == 0
    P = dm.positions(X)
    rng = np.random.default_rng(0)
    w = rng.uniform(0.5, 2.0, K)
    w[rng.random(K) < 0.3] = 0.0
    shift = np.array([1e-3, -2e-3, 5e-4])
    T = np.where((w > 0)[:, None], P + shift, np.nan)
    d = smooth_displacement(L, T, w, P, smooth=4.0)
    assert np.abs(d - shift).max() < 1e-9
    noisy = P + rng.normal(0, 1e-3, P.shape)
    raw = smooth_displacement(L, noisy, np.ones(K), P, smooth=1e-6)
    assert np.abs(raw - (noisy - P)).max() < 1e-6
    smooth = smooth_displacement(L, noisy, np.ones(K), P, smooth=4.0)
    assert np.abs(L @ smooth).mean() < 0.5 * np.abs(L @ raw).mean()


def test_dense_targets_carry_a_translation_to_the_artist_vertices():
    from types import SimpleNamespace

    from vhr.recon.dense_mesh import artist_uvs, dense_states, dense_targets, grid_laplacian

    uv, faces = uv_patch()
    X = np.c_[uv, 0.1 * uv[:, 1]]
    dm = build_dense_mesh(faces, uv, n=48)
    uva = artist_uvs(faces, uv[faces], len(X))
    assert np.allclose(uva, uv)
    P = dm.positions(X)
    shift = np.array([2e-3, 0.0, -1e-3])
    up = SimpleNamespace(targets=P + shift, confidence=np.ones(len(P)))
    T, c = dense_targets(dm, grid_laplacian(dm), X, up, uva, P, smooth=4.0)
    inner = (uv > 0.07).all(1) & (uv < 0.93).all(1)
    assert (c[inner] > 0).all()
    assert np.abs(T[c > 0] - (X[c > 0] + shift)).max() < 1e-9
    # visibility and facing carried barycentrically
    st = SimpleNamespace(visible=np.ones(len(X), bool), facing=np.linspace(0, 1, len(X)))
    (s,) = dense_states(dm, [st])
    fi = dm.face.ravel()[dm.vertex_ids]
    assert s.visible.all() and s.facing.min() >= 0 and s.facing.max() <= 1
    assert np.allclose(s.facing, (dm.bary.reshape(-1, 3)[dm.vertex_ids] * st.facing[faces[fi]]).sum(1))
