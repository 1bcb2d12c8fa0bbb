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
