"""Seed 3.5: Procrustes, rotation alignment (3.5.1), Tukey translation alignment (3.5.2), PCA (3.5.3)."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from vhr.errors import InputError
from vhr.recon.pca import (
    pca_reduce,
    procrustes,
    rotation_alignment,
    rotation_suppressed_projection,
    translation_alignment,
    tukey_biweight,
)


@pytest.fixture(scope="module")
def head():
    m = trimesh.creation.icosphere(2, radius=0.1)
    return m.vertices, m.edges_unique


def random_rotations(rng, M, max_deg):
    rv = rng.normal(size=(M, 3))
    rv /= np.linalg.norm(rv, axis=1, keepdims=True)
    return Rotation.from_rotvec(rv * np.radians(rng.uniform(0, max_deg, M))[:, None]).as_matrix()


def relative_error_deg(Rest, Rtrue):
    """Max error of the rotations up to one common rotation (the aligned space's own frame)."""
    Q = Rotation.from_matrix(np.einsum("mji,mjk->mik", Rest, Rtrue)).mean().as_matrix()
    return max(np.degrees(Rotation.from_matrix(Rest[t] @ Q @ Rtrue[t].T).magnitude()) for t in range(len(Rest)))


def jaw_shapes(V, rng, M):
    jaw = np.clip((-V[:, 1] - 0.02) / 0.05, 0, 1) * (V[:, 2] > -0.02)
    amt = rng.uniform(0, 0.03, M)
    return V + amt[:, None, None] * jaw[None, :, None] * np.array([0, -1.0, -0.3]), amt


def test_procrustes_recovers_similarity():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    R = Rotation.from_rotvec([0.4, -0.1, 0.7]).as_matrix()
    Y = 1.3 * X @ R.T + np.array([1.0, 2.0, -3.0])
    T = procrustes(X, Y, scale=True)
    assert np.abs(T.R - R).max() < 1e-12 and np.isclose(T.s, 1.3) and np.abs(T.apply(X) - Y).max() < 1e-12
    assert np.abs(T.inverse().apply(Y) - X).max() < 1e-12
    with pytest.raises(InputError, match="procrustes\\(\\): 'dst'"):
        procrustes(X, Y[:5])


def test_rotation_alignment_recovers_known_rotations(head):
    V, E = head
    rng = np.random.default_rng(1)
    Rtrue = random_rotations(rng, 12, 10.0)
    meshes = np.einsum("mij,nj->mni", Rtrue, V) + rng.normal(size=(12, 1, 3))
    res = rotation_alignment(meshes, V, E)
    assert res.converged
    assert relative_error_deg(res.rotations, Rtrue) < 1e-6
    # rotation removed: aligned meshes agree with the template up to one rotation and translation
    aligned = np.einsum("mji,mnj->mni", res.rotations, meshes)
    c = aligned - aligned.mean(1, keepdims=True)
    assert np.abs(c - c[0]).max() < 1e-8


def test_rotation_alignment_with_deformation(head):
    V, E = head
    rng = np.random.default_rng(2)
    shapes, _ = jaw_shapes(V, rng, 16)
    Rtrue = random_rotations(rng, 16, 10.0)
    meshes = np.einsum("mij,mnj->mni", Rtrue, shapes)
    res = rotation_alignment(meshes, V, E, iterations=30)
    base = np.stack([procrustes(V, m).R for m in meshes])
    err, err_base = relative_error_deg(res.rotations, Rtrue), relative_error_deg(base, Rtrue)
    assert err < 2.0
    assert err < 1.05 * err_base


@pytest.fixture(scope="module")
def skin_points():
    """Every 4th skin vertex of the template and 6-nearest-neighbour edges (any vertex pairs
    work: translation cancels in their differences)."""
    from vhr.subject.template import PARTS, load_template

    T = load_template()
    V = T.vertices[np.flatnonzero(T.vertex_part == PARTS.index("skin"))[::4]]
    _, nn = cKDTree(V).query(V, 7)
    E = np.unique(np.sort(np.stack([np.repeat(np.arange(len(V)), 6), nn[:, 1:].ravel()], 1), 1), axis=0)
    return V, E


def smooth_offsets(V, E, rng, K, amp):
    """K smooth fields (sums of 3 cm Gaussian bumps, peak ``amp``) with the first-order rotation
    of the edges removed: a deformation that, to first order, does not rotate the mean shape
    (otherwise "the" rotation of a deforming mesh is ambiguous, see rotation_alignment)."""
    rot = np.stack([np.cross(np.eye(3)[a], V) for a in range(3)])           # (3, N, 3) fields a x v
    Re = rot[:, E[:, 1]] - rot[:, E[:, 0]]
    A = np.einsum("aei,bei->ab", Re, Re)
    out = []
    for _ in range(K):
        d = np.zeros_like(V)
        for c in V[rng.choice(len(V), 4)]:
            u = rng.normal(size=3)
            d += np.exp(-((V - c) ** 2).sum(1) / (2 * 0.03 ** 2))[:, None] * u / np.linalg.norm(u)
        d *= amp / np.abs(d).max()
        de = d[E[:, 1]] - d[E[:, 0]]
        d -= np.einsum("a,ani->ni", np.linalg.solve(A, np.einsum("aei,ei->a", Re, de)), rot)
        out.append(d)
    return np.stack(out)


def test_rotation_alignment_recovers_rotations_of_deforming_mesh_to_005_deg(skin_points):
    V, E = skin_points
    rng = np.random.default_rng(10)
    M, K = 12, 3
    D = smooth_offsets(V, E, rng, K, 0.004)                                  # a few mm
    shapes = V + np.einsum("mk,kni->mni", rng.uniform(-1, 1, (M, K)), D)
    Rtrue = random_rotations(rng, M, 25.0)
    meshes = np.einsum("mij,mnj->mni", Rtrue, shapes) + rng.normal(scale=0.03, size=(M, 1, 3))
    res = rotation_alignment(meshes, V, E)
    assert res.converged and res.iterations < 10
    err = relative_error_deg(res.rotations, Rtrue)
    base = relative_error_deg(np.stack([procrustes(V, m).R for m in meshes]), Rtrue)
    assert err < 0.05
    assert base > 0.2                                                        # vertex Procrustes does not
    # the suppressed basis separates: the mean shape scores ~0, its rotations ~1
    cur = np.einsum("mji,mej->mei", res.rotations, meshes[:, E[:, 1]] - meshes[:, E[:, 0]])
    proj, score = rotation_suppressed_projection(cur)
    assert score.min() < 1e-3 and score.max() > 0.99 and proj.shape == cur.shape
    assert np.abs(proj.mean(0) - cur.mean(0)).max() < 0.1 * np.abs(cur.mean(0)).max()


def test_rotation_alignment_ignores_zero_weight_edges(skin_points):
    V, E = skin_points
    rng = np.random.default_rng(11)
    Rtrue = random_rotations(rng, 6, 20.0)
    shapes = np.repeat(V[None], 6, axis=0)
    wild = V[:, 1] < np.quantile(V[:, 1], 0.2)                              # the lowest 20 %: flapping
    shapes[:, wild] += rng.normal(scale=0.01, size=(6, 1, 3))
    meshes = np.einsum("mij,mnj->mni", Rtrue, shapes)
    w = (~wild[E]).all(1).astype(float)
    res = rotation_alignment(meshes, V, E, edge_weights=w)
    assert relative_error_deg(res.rotations, Rtrue) < 1e-6
    assert relative_error_deg(rotation_alignment(meshes, V, E).rotations, Rtrue) > 0.05
    with pytest.raises(InputError, match=r"rotation_alignment\(\): 'edge_weights'"):
        rotation_alignment(meshes, V, E, edge_weights=w[:-1])
    with pytest.raises(InputError, match=r"rotation_alignment\(\): 'meshes' must be an \(M >= 2"):
        rotation_alignment(meshes[:1], V, E)


def test_tukey_biweight():
    rho, w = tukey_biweight(np.array([0.0, 0.005, 0.01, 0.05]), 0.01)
    assert w[0] == 1 and 0 < w[1] < 1 and w[2] == 0 and w[3] == 0
    assert np.isclose(rho[3], 0.01 ** 2 / 6) and rho[2] == rho[3]


def test_translation_alignment_ignores_open_mouth(head):
    V, _ = head
    rng = np.random.default_rng(3)
    shapes = np.repeat(V[None], 10, axis=0)
    mouth = V[:, 1] < -0.03
    assert 0.1 < mouth.mean() < 0.4
    shapes[::2, mouth] += np.array([0, -0.04, 0])                # mouth open in every other frame
    t_true = rng.normal(scale=0.01, size=(10, 3))
    res = translation_alignment(shapes + t_true[:, None], V)
    rel = res.translations - res.translations[0]
    assert np.abs(rel - (t_true - t_true[0])).max() < 1e-9    # exact: the mouth is 2 cm from the mean, past the cut
    naive = (shapes + t_true[:, None]).mean(1)
    assert np.abs((naive - naive[0]) - (t_true - t_true[0])).max() > 2e-3


def test_pca_keeps_95_and_99_percent(head):
    V, _ = head
    rng = np.random.default_rng(4)
    M, K = 30, 3
    B = rng.normal(size=(K, len(V), 3)) * np.array([0.01, 0.005, 0.003])[:, None, None]
    W = rng.normal(size=(M, K))
    clean = V + np.einsum("mk,knj->mnj", W, B)
    noisy = clean + rng.normal(scale=2e-4, size=clean.shape)
    p95 = pca_reduce(noisy, 0.95)
    p99 = pca_reduce(noisy, 0.99)
    assert p95.n_components <= p99.n_components
    assert p95.explained.sum() >= 0.95 and p99.explained.sum() >= 0.99
    assert p95.explained[:-1].sum() < 0.95
    assert np.sqrt(((p99.reconstruction - clean) ** 2).mean()) < 0.5 * np.sqrt(((noisy - clean) ** 2).mean())
    # zero-weight vertices still get reconstructed from the frame-space basis
    w = np.ones(len(V))
    w[:10] = 0
    pw = pca_reduce(noisy, 0.99, vertex_weights=w)
    assert np.isfinite(pw.reconstruction).all()
    with pytest.raises(InputError, match="pca_reduce\\(\\): 'variance'"):
        pca_reduce(noisy, 1.5)
