"""Laplacian regularisation (seed 3.4.4, eq 3.3) with ARAP local rotations.

``X = argmin sum_{i in S} a_i |x_i - x-hat_i|^2 + sum_{i in S} |L_S(x_i) - e_i|^2
+ beta sum_{i in V} |L_V(x_i) - d_i|^2`` with a_i = sigma * (flow confidence), sigma = 15,
e and d the surface and volume Laplacian coordinates of the rest pose (template or
personalised template), rotated per vertex to the current estimate as in
as-rigid-as-possible modelling (Sorkine & Alexa 2007), 10 iterations.

- :func:`cotangent_laplacian`: surface cotangent Laplacian (trimesh ships only umbrella
  weights, so it is assembled here with scipy.sparse).
- :func:`tet_laplacian`: volumetric Laplacian, the linear-FEM stiffness matrix of a
  tetrahedral mesh (the 3D cotangent Laplacian); it annihilates linear functions at
  interior vertices.
- :func:`tetrahedralize`: tetrahedra over given surface vertices plus interior points
  (scipy Delaunay, kept where the generalised winding number of the centroid exceeds 1/2),
  which keeps the template's surface vertices, unlike TetWild's remeshing.
- :class:`LaplacianDeformer`: the eq 3.3 normal equations (symmetric positive definite),
  factored once per distinct constraint-weight vector with ``cholespy`` (sparse Cholesky,
  the ``[geometry]`` extra; faster than ``splu`` on large grids) or
  ``scipy.sparse.linalg.splu``, and reused by every ARAP iteration (only the right-hand
  side changes with the rotations). The seed solves with Ceres' sparse normal Cholesky.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import Delaunay

from vhr.errors import check

SIGMA = 15.0            #: overall constraint weight sigma (seed 3.4.4)
ARAP_ITERATIONS = 10    #: local-rotation iterations (seed 3.4.4)


def _verts(V, where):
    V = np.asarray(V, dtype=np.float64)
    check(V.ndim == 2 and V.shape[1] == 3 and bool(np.isfinite(V).all()), where, "vertices",
          "a finite (N, 3) array", V.shape)
    return V


def _cells(C, k, n, where, param):
    C = np.asarray(C, dtype=np.int64)
    check(C.ndim == 2 and C.shape[1] == k and len(C) >= 1, where, param, f"an (M, {k}) index array", C.shape)
    check(int(C.min()) >= 0 and int(C.max()) < n, where, param, f"indices in [0, {n})", (int(C.min()), int(C.max())))
    return C


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """(N, N) positive semi-definite cotangent Laplacian ``L = D - W``, ``w_ij = (cot a + cot b) / 2``.

    vertices: (N, 3); faces: (F, 3). Rows of vertices in no face are zero. ``L @ X`` gives
    the (unnormalised) Laplacian coordinates ``sum_j w_ij (x_i - x_j)``.
    """
    where = "cotangent_laplacian()"
    V = _verts(vertices, where)
    F = _cells(faces, 3, len(V), where, "faces")
    rows, cols, W = [], [], []
    for c in range(3):
        i, j, k = F[:, c], F[:, (c + 1) % 3], F[:, (c + 2) % 3]
        a = V[i] - V[k]
        b = V[j] - V[k]
        cot = (a * b).sum(1) / np.maximum(np.linalg.norm(np.cross(a, b), axis=1), 1e-300)
        rows += [i, j]
        cols += [j, i]
        W += [0.5 * cot, 0.5 * cot]
    Wm = sp.coo_matrix((np.concatenate(W), (np.concatenate(rows), np.concatenate(cols))), shape=(len(V),) * 2).tocsr()
    return (sp.diags(np.asarray(Wm.sum(1)).ravel()) - Wm).tocsr()


def tet_laplacian(vertices: np.ndarray, tets: np.ndarray) -> sp.csr_matrix:
    """(N, N) volumetric Laplacian: ``K_ab = sum_t vol_t grad(phi_a) . grad(phi_b)``.

    vertices: (N, 3); tets: (T, 4). Linear-FEM stiffness (equal to the dihedral-angle
    cotangent formula); PSD with zero row sums. Degenerate tetrahedra are an error.
    """
    where = "tet_laplacian()"
    V = _verts(vertices, where)
    T = _cells(tets, 4, len(V), where, "tets")
    E = np.stack([V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]], V[T[:, 3]] - V[T[:, 0]]], axis=1)  # (T,3,3) rows
    det = np.linalg.det(E)
    scale = np.linalg.norm(E, axis=2).max(1) ** 3
    check(bool((np.abs(det) > 1e-12 * scale).all()), where, "tets", "non-degenerate tetrahedra",
          f"{int((np.abs(det) <= 1e-12 * scale).sum())} flat ones")
    Einv = np.linalg.inv(E)                    # E @ grad f = (f1-f0, f2-f0, f3-f0)
    G = np.concatenate([-Einv.sum(2, keepdims=True), Einv], axis=2)   # (T, 3, 4): grad phi_a columns
    vol = np.abs(det) / 6.0
    Kt = vol[:, None, None] * np.einsum("tia,tib->tab", G, G)       # (T, 4, 4)
    rows = np.repeat(T, 4, axis=1).ravel()
    cols = np.tile(T, (1, 4)).ravel()
    return sp.coo_matrix((Kt.ravel(), (rows, cols)), shape=(len(V),) * 2).tocsr()


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(P,) generalised winding number of (P, 3) points w.r.t. a triangle surface (1 inside).

    Van Oosterom-Strackee solid angles; works on open surfaces (a head cut) where a
    watertight inside test does not.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(P))
    for s in range(0, len(P), chunk):
        p = P[s:s + chunk, None, :]
        a, b, c = V[F[:, 0]] - p, V[F[:, 1]] - p, V[F[:, 2]] - p
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = (a * np.cross(b, c)).sum(2)
        den = la * lb * lc + (a * b).sum(2) * lc + (b * c).sum(2) * la + (c * a).sum(2) * lb
        out[s:s + chunk] = (2.0 * np.arctan2(num, den)).sum(1) / (4.0 * np.pi)
    return out


def tetrahedralize(surface_vertices: np.ndarray, faces: np.ndarray, interior_points: np.ndarray | None = None,
                   *, min_volume_ratio: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedra over surface vertices (kept first and unchanged) plus interior points.

    Returns (vertices (N + P, 3), tets (T, 4)), tets kept where the centroid's winding
    number exceeds 1/2 and the volume exceeds ``min_volume_ratio`` times the mean (drops
    Delaunay slivers on the hull). Faces must be consistently oriented (outward or inward).
    """
    where = "tetrahedralize()"
    Vs = _verts(surface_vertices, where)
    F = _cells(faces, 3, len(Vs), where, "faces")
    P = np.zeros((0, 3)) if interior_points is None else _verts(interior_points, where)
    X = np.vstack([Vs, P])
    tri = Delaunay(X)
    T = tri.simplices.astype(np.int64)
    wn = np.abs(winding_number(Vs, F, X[T].mean(1)))
    E = X[T[:, 1:]] - X[T[:, :1]]
    vol = np.abs(np.linalg.det(E)) / 6.0
    keep = (wn > 0.5) & (vol > min_volume_ratio * vol.mean())
    return X, T[keep]


class _Factor:
    """A factored SPD matrix with ``solve(rhs (n, k)) -> (n, k)``."""

    def __init__(self, A: sp.spmatrix, solver: str) -> None:
        self.backend = "splu"
        if solver in ("auto", "cholespy"):
            try:
                from cholespy import CholeskySolverD, MatrixType
            except ImportError:
                check(solver == "auto", "LaplacianDeformer()", "solver",
                      "'splu' or 'auto' without cholespy (pip install 'vhr[geometry]')", solver)
            else:
                C = sp.coo_matrix(A)
                self._chol = CholeskySolverD(C.shape[0], C.row.astype(np.int32), C.col.astype(np.int32),
                                             C.data.astype(np.float64), MatrixType.COO)
                self.backend = "cholespy"
                return
        self._lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A")

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(rhs, dtype=np.float64)
        if self.backend == "splu":
            return self._lu.solve(b)
        x = np.zeros_like(b)
        self._chol.solve(b, x)
        return x


def _factorize(A: sp.spmatrix, solver: str) -> _Factor:
    return _Factor(A, solver)


def _rotations_from_cov(S: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(S)
    R = np.einsum("nji,nkj->nik", Vt, U)        # V U^T
    neg = np.linalg.det(R) < 0
    if neg.any():
        U2 = U[neg].copy()
        U2[:, :, 2] *= -1
        R[neg] = np.einsum("nji,nkj->nik", Vt[neg], U2)
    return R


@dataclass(frozen=True)
class LaplacianSettings:
    """Settings of :class:`LaplacianDeformer` (seed 3.4.4).

    sigma: constraint weight (a_i = sigma * confidence_i), 15; beta: weight of the volume
    term; arap_iterations: local-rotation iterations, 10 (1 and ``rotate=False``: a plain
    linear Laplacian solve); rotate: fit ARAP rotations; solver: "cholespy", "splu" or
    "auto" (cholespy when installed).
    """

    sigma: float = SIGMA
    beta: float = 1.0
    arap_iterations: int = ARAP_ITERATIONS
    rotate: bool = True
    solver: str = "auto"

    def __post_init__(self) -> None:
        check(self.solver in ("auto", "splu", "cholespy"), "LaplacianSettings()", "solver",
              "'auto', 'splu' or 'cholespy'", self.solver)
        check(self.sigma > 0, "LaplacianSettings()", "sigma", "> 0", self.sigma)
        check(self.beta >= 0, "LaplacianSettings()", "beta", ">= 0", self.beta)
        check(int(self.arap_iterations) >= 1, "LaplacianSettings()", "arap_iterations", ">= 1", self.arap_iterations)


@dataclass(frozen=True, eq=False)
class DeformResult:
    """Result of :meth:`LaplacianDeformer.solve`.

    vertices: (N, 3); rotations: (N, 3, 3) the last local rotations; energy: (iterations,)
    eq 3.3 energy after each solve; factored: whether this call factored a new matrix.
    """

    vertices: np.ndarray
    rotations: np.ndarray
    energy: np.ndarray
    factored: bool


class LaplacianDeformer:
    """Eq 3.3 with ARAP rotations for one rest pose (seed 3.4.4).

    rest: (N, 3) rest pose (surface vertices and, with ``tets``, interior volume vertices);
    faces: (F, 3) surface triangles (S = vertices in a face); tets: optional (T, 4).
    Factorisations are cached per constraint-weight vector (the matrix changes only with
    a_i), so the ARAP iterations and repeated solves with the same weights reuse them.
    """

    def __init__(self, rest: np.ndarray, faces: np.ndarray, tets: np.ndarray | None = None,
                 settings: LaplacianSettings | None = None) -> None:
        where = "LaplacianDeformer()"
        settings = LaplacianSettings() if settings is None else settings
        self.rest = _verts(rest, where)
        self.settings = settings
        n = len(self.rest)
        self.faces = _cells(faces, 3, n, where, "faces")
        self.Ls = cotangent_laplacian(self.rest, self.faces)
        self.surface = np.zeros(n, dtype=bool)
        self.surface[np.unique(self.faces)] = True
        self.Lv = tet_laplacian(self.rest, tets) if tets is not None else sp.csr_matrix((n, n))
        self.e = self.Ls @ self.rest
        self.d = self.Lv @ self.rest
        b = settings.beta
        self.Q = (self.Ls.T @ self.Ls + b * (self.Lv.T @ self.Lv)).tocsc()
        # neighbourhoods for the rotation fit: positive edge weights of both Laplacians
        Wadj = abs(self.Ls) + abs(self.Lv)
        Wadj = sp.triu(Wadj, k=1).tocoo()
        self._ei, self._ej, self._ew = Wadj.row, Wadj.col, Wadj.data
        self._cache: dict[str, _Factor] = {}
        self.factorizations = 0

    def _factor(self, a: np.ndarray) -> tuple["_Factor", bool]:
        key = hashlib.sha1(a.tobytes()).hexdigest()
        if key in self._cache:
            return self._cache[key], False
        if len(self._cache) >= 4:
            self._cache.pop(next(iter(self._cache)))
        lu = _factorize((self.Q + sp.diags(a)), self.settings.solver)
        self._cache[key] = lu
        self.factorizations += 1
        return lu, True

    def fit_rotations(self, X: np.ndarray) -> np.ndarray:
        """(N, 3, 3) per-vertex rotations taking rest-pose edges onto those of X (ARAP local step)."""
        i, j, w = self._ei, self._ej, self._ew
        ey = self.rest[j] - self.rest[i]
        ex = X[j] - X[i]
        n = len(self.rest)
        S = np.zeros((n, 3, 3))
        for a in range(3):
            for b in range(3):
                v = w * ey[:, a] * ex[:, b]
                S[:, a, b] = np.bincount(i, v, n) + np.bincount(j, v, n)
        R = _rotations_from_cov(S)
        lonely = np.abs(S).sum((1, 2)) == 0
        R[lonely] = np.eye(3)
        return R

    def energy(self, X: np.ndarray, targets: np.ndarray, a: np.ndarray, R: np.ndarray) -> float:
        t = np.where(a[:, None] > 0, targets, 0.0)
        re = np.einsum("nij,nj->ni", R, self.e)
        rd = np.einsum("nij,nj->ni", R, self.d)
        return float((a * ((X - t) ** 2).sum(1)).sum() + ((self.Ls @ X - re) ** 2).sum()
                     + self.settings.beta * ((self.Lv @ X - rd) ** 2).sum())

    def solve(self, targets: np.ndarray, confidence: np.ndarray, *, initial: np.ndarray | None = None) -> DeformResult:
        """Deform the rest pose towards ``targets`` (N, 3) with weights ``sigma * confidence`` (N,).

        Non-finite targets and non-surface vertices get no constraint; at least one vertex
        must be constrained. ``initial`` (N, 3), e.g. the current estimate X-hat, sets the
        first local rotations (identity when omitted).
        """
        where = "LaplacianDeformer.solve()"
        n = len(self.rest)
        T = np.asarray(targets, dtype=np.float64)
        check(T.shape == (n, 3), where, "targets", f"an ({n}, 3) array", T.shape)
        c = np.asarray(confidence, dtype=np.float64).reshape(-1)
        check(c.shape == (n,) and bool((c[np.isfinite(c)] >= 0).all()), where, "confidence",
              f"({n},) non-negative", c.shape)
        ok = np.isfinite(T).all(1) & np.isfinite(c) & self.surface
        a = np.where(ok, self.settings.sigma * c, 0.0)
        check(a.sum() > 0, where, "confidence", "positive at one or more surface vertices with finite targets", 0)
        Tz = np.where(ok[:, None], T, 0.0)
        lu, factored = self._factor(a)
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy() if initial is None else self.fit_rotations(
            np.asarray(initial, dtype=np.float64))
        iters = int(self.settings.arap_iterations) if self.settings.rotate else 1
        energies = []
        X = self.rest
        b = self.settings.beta
        for it in range(iters):
            re = np.einsum("nij,nj->ni", R, self.e)
            rd = np.einsum("nij,nj->ni", R, self.d)
            rhs = self.Ls.T @ re + b * (self.Lv.T @ rd) + a[:, None] * Tz
            X = lu.solve(rhs)
            energies.append(self.energy(X, Tz, a, R))
            if self.settings.rotate and it + 1 < iters:
                R = self.fit_rotations(X)
        return DeformResult(X, R, np.array(energies), factored)
