"""Seed 3.4.4: cotangent and tetrahedral Laplacians, eq 3.3 with ARAP rotations."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.laplacian import (
    LaplacianDeformer,
    LaplacianSettings,
    cotangent_laplacian,
    tet_laplacian,
    tetrahedralize,
    winding_number,
)


def cube_tets(n=5, seed=0):
    rng = np.random.default_rng(seed)
    g = np.linspace(0, 1, n)
    P = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    interior = ((P > 0) & (P < 1)).all(1)
    P[interior] += rng.uniform(-0.05, 0.05, (int(interior.sum()), 3))
    T = Delaunay(P).simplices
    vol = np.abs(np.linalg.det(P[T[:, 1:]] - P[T[:, :1]])) / 6
    return P, T[vol > 1e-9], interior          # coplanar hull points give flat tets: drop them


@pytest.fixture(scope="module")
def sphere_volume():
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(2, radius=0.1)
    inner = rng.uniform(-0.06, 0.06, (200, 3))
    inner = inner[np.linalg.norm(inner, axis=1) < 0.08]
    X, T = tetrahedralize(m.vertices, m.faces, inner)
    return m, X, T


def test_tet_laplacian_annihilates_linear_functions_on_a_cube():
    P, T, interior = cube_tets()
    L = tet_laplacian(P, T)
    assert abs(L - L.T).max() < 1e-12
    assert np.abs(np.asarray(L.sum(1)).ravel()).max() < 1e-12
    f = P @ np.array([0.3, -1.2, 2.0]) + 0.7
    assert np.abs((L @ f)[interior]).max() < 1e-12
    assert np.abs((L @ f)[~interior]).max() > 1e-3          # boundary flux: the check can fail
    q = P[:, 0] ** 2                                          # not linear: not annihilated
    assert np.abs((L @ q)[interior]).max() > 1e-3
    ev = np.linalg.eigvalsh(L.toarray())
    assert ev.min() > -1e-10                                  # positive semi-definite
    with pytest.raises(InputError, match="tet_laplacian\\(\\): 'tets'"):
        tet_laplacian(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), np.array([[0, 1, 2, 3]]))


def test_cotangent_laplacian_linear_precision_on_a_plane():
    m = trimesh.creation.box().subdivide().subdivide()
    grid = trimesh.Trimesh(*trimesh.remesh.subdivide(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
                                                     np.array([[0, 1, 2], [0, 2, 3]])))
    for _ in range(3):
        grid = grid.subdivide()
    V = grid.vertices.copy()
    V[:, :2] += np.random.default_rng(1).uniform(-0.01, 0.01, (len(V), 2)) * (grid.vertex_degree[:, None] == 6)
    L = cotangent_laplacian(V, grid.faces)
    boundary = np.zeros(len(V), bool)
    boundary[np.unique(grid.edges[trimesh.grouping.group_rows(grid.edges_sorted, require_count=1)])] = True
    f = V @ np.array([1.5, -0.5, 0.0]) + 2.0
    assert np.abs((L @ f)[~boundary]).max() < 1e-12
    assert abs(L - L.T).max() < 1e-12
    # on a closed surface the Laplacian of the positions is the mean-curvature normal (non-zero)
    assert np.abs(cotangent_laplacian(m.vertices, m.faces) @ m.vertices).max() > 1e-3


def test_winding_number_and_tetrahedralize(sphere_volume):
    m, X, T = sphere_volume
    assert np.array_equal(X[: len(m.vertices)], m.vertices)
    w = winding_number(m.vertices, m.faces, np.array([[0, 0, 0.0], [0.3, 0, 0]]))
    assert np.isclose(w[0], 1.0, atol=1e-9) and abs(w[1]) < 1e-9
    assert len(T) > 0 and np.abs(winding_number(m.vertices, m.faces, X[T].mean(1))).min() > 0.5


def test_rest_pose_is_a_fixed_point(sphere_volume):
    m, X, T = sphere_volume
    d = LaplacianDeformer(X, m.faces, T)
    c = np.zeros(len(X))
    c[: len(m.vertices): 3] = 1.0
    res = d.solve(X, c)
    assert np.abs(res.vertices - X).max() < 1e-12
    assert np.allclose(res.rotations, np.eye(3), atol=1e-9)


def test_rigid_motion_of_constraints_is_reproduced(sphere_volume):
    m, X, T = sphere_volume
    rng = np.random.default_rng(2)
    d = LaplacianDeformer(X, m.faces, T, LaplacianSettings(sigma=15.0, arap_iterations=10))
    c = np.zeros(len(X))
    c[: len(m.vertices)][rng.random(len(m.vertices)) < 0.3] = 1.0
    Q = Rotation.from_rotvec([0.3, 0.5, -0.2]).as_matrix()      # 35 degrees
    target = X @ Q.T + np.array([0.01, 0.02, 0.03])
    res = d.solve(target, c)
    assert np.abs(res.vertices - target).max() < 1e-8
    assert np.all(np.diff(res.energy) <= 1e-15)
    assert res.factored and d.factorizations == 1
    again = d.solve(target, c, initial=target)                   # same weights: factor reused
    assert not again.factored and d.factorizations == 1
    assert np.abs(again.vertices - target).max() < 1e-10
    c2 = c.copy()
    c2[0] = 0.5
    assert d.solve(target, c2).factored and d.factorizations == 2
    # without the local rotations the rotated Laplacian coordinates are wrong
    lin = LaplacianDeformer(X, m.faces, T, LaplacianSettings(rotate=False)).solve(target, c)
    assert np.abs(lin.vertices - target).max() > 1e-3


def test_surface_only_deformer_and_errors():
    m = trimesh.creation.icosphere(1, radius=0.1)
    d = LaplacianDeformer(m.vertices, m.faces)
    with pytest.raises(InputError, match="LaplacianDeformer.solve\\(\\): 'confidence'"):
        d.solve(m.vertices, np.zeros(len(m.vertices)))
    with pytest.raises(InputError, match="'targets'"):
        d.solve(m.vertices[:5], np.ones(5))
    with pytest.raises(InputError, match="LaplacianSettings\\(\\): 'sigma'"):
        LaplacianSettings(sigma=0)


def _reference_arap(d, targets, confidence, initial=None):
    """Eq 3.3 with ARAP rotations as vhr solved it before the kept-ordering factoriser and the
    Newton polar step: a dense solve per iteration and SVD rotations with bincount covariances."""
    from scipy.linalg import cho_factor, cho_solve

    from vhr.recon.laplacian import _rotations_svd

    s = d.settings
    ok = np.isfinite(targets).all(1) & np.isfinite(confidence) & d.surface
    a = np.where(ok, s.sigma * confidence, 0.0)
    Tz = np.where(ok[:, None], targets, 0.0)
    A = cho_factor(d.Q.toarray() + np.diag(a))
    n = len(d.rest)
    i, j, w = d._ei, d._ej, d._ew

    def rotations(X):
        ey, ex = d.rest[j] - d.rest[i], X[j] - X[i]
        S = np.zeros((n, 3, 3))
        for p in range(3):
            for q in range(3):
                v = w * ey[:, p] * ex[:, q]
                S[:, p, q] = np.bincount(i, v, n) + np.bincount(j, v, n)
        R = _rotations_svd(S)
        R[np.abs(S).sum((1, 2)) == 0] = np.eye(3)
        return R

    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy() if initial is None else rotations(initial)
    for it in range(s.arap_iterations):
        rhs = d.Ls.T @ np.einsum("nij,nj->ni", R, d.e) + s.beta * (d.Lv.T @ np.einsum("nij,nj->ni", R, d.d)) \
            + a[:, None] * Tz
        X = cho_solve(A, rhs)
        if it + 1 < s.arap_iterations:
            R = rotations(X)
    return X


@pytest.mark.parametrize("solver", ["auto", "splu", "cholespy"])
def test_solves_with_changing_weights_match_a_dense_reference(sphere_volume, solver):
    """Every weight vector is a new factorisation (splu: on the ordering kept from the first);
    the meshes equal the dense-solve, SVD-rotation reference to 1e-9 m."""
    if solver == "cholespy":
        pytest.importorskip("cholespy")
    m, X, T = sphere_volume
    rng = np.random.default_rng(5)
    d = LaplacianDeformer(X, m.faces, T, LaplacianSettings(beta=0.3, solver=solver))
    Q = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    target = X @ Q.T + 0.01 * np.sin(7 * X[:, [1, 2, 0]])       # rotated and bent
    target[rng.random(len(X)) < 0.1] = np.nan                    # some targets missing
    est = X.copy()
    for k in range(4):
        c = np.zeros(len(X))
        c[: len(m.vertices)] = rng.uniform(0.0, 3.0, len(m.vertices)) * (rng.random(len(m.vertices)) < 0.6)
        res = d.solve(target, c, initial=None if k == 0 else est)
        ref = _reference_arap(d, target, c, None if k == 0 else est)
        assert res.factored and d.factorizations == k + 1
        assert np.abs(res.vertices - ref).max() < 1e-9
        assert np.abs(res.vertices - X).max() > 1e-3               # it moved: the check can fail
        est = res.vertices


def test_newton_rotations_equal_the_svd_ones():
    """The polar-factor rotations equal the SVD ones (reflections and near-singular
    covariances included, where the SVD is used) to 1e-12."""
    from vhr.recon.laplacian import _rotations_from_cov, _rotations_svd

    rng = np.random.default_rng(3)
    n = 2000
    S = np.einsum("nij,njk->nik", Rotation.random(n, random_state=4).as_matrix(),
                  np.einsum("ni,ij->nij", rng.uniform(0.01, 2.0, (n, 3)), np.eye(3)))
    S = np.einsum("nij,njk->nik", S, Rotation.random(n, random_state=5).as_matrix())
    S[:50, :, 2] *= -1                                           # reflections: det < 0
    S[50:60, :, 2] = S[50:60, :, 1]                              # rank 2
    S[60:70] = 1e-6 * rng.standard_normal((10, 3, 3))            # small scale: still fine
    R, Rs = _rotations_from_cov(S), _rotations_svd(S)
    assert np.abs(R - Rs).max() < 1e-12
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-12
