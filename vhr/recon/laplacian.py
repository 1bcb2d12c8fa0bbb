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
- :class:`LaplacianDeformer`: the eq 3.3 normal equations ``(Q + diag(a)) X = b``
  (symmetric positive definite; Q fixed per rest pose), factored once per distinct
  constraint-weight vector and reused by every ARAP iteration (only the right-hand side
  changes with the rotations). The default factoriser is ``scipy.sparse.linalg.splu`` in
  symmetric mode without pivoting (valid for SPD matrices), with one fill-reducing ordering
  (minimum degree on A^T + A) computed at the first factorisation and kept, since the
  sparsity pattern of ``Q + diag(a)`` does not depend on a; ``cholespy`` (CHOLMOD's
  simplicial Cholesky, the ``[geometry]`` extra) is the alternative. The seed solves with
  Ceres' sparse normal Cholesky.
- The ARAP local step takes each vertex's rotation as the orthogonal polar factor of its
  3x3 edge covariance, by Higham's scaled Newton iteration vectorised over the vertices
  (numpy and scipy have no batched polar decomposition, and the batched SVD calls LAPACK
  once per 3x3 matrix); covariances with det <= 0 or near-singular ones, where the closest
  rotation is not the polar factor or the iteration is ill-conditioned, use the SVD.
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
    """A factored SPD matrix with ``solve(rhs (n, k)) -> (n, k)``.

    ``lu``: a SuperLU object of the symmetrically permuted matrix ``A[inv][:, inv]`` (``inv``
    None: of A itself), or ``chol``: a cholespy solver of A.
    """

    def __init__(self, *, lu=None, inv: np.ndarray | None = None, chol=None) -> None:
        self.backend = "cholespy" if chol is not None else "splu"
        self._lu, self._inv, self._chol = lu, inv, chol

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(rhs, dtype=np.float64)
        if self._chol is not None:
            x = np.zeros_like(b)
            self._chol.solve(b, x)
            return x
        if self._inv is None:
            return self._lu.solve(b)
        x = np.empty_like(b)
        x[self._inv] = self._lu.solve(b[self._inv])
        return x


_SPD_OPTIONS = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))


class _Factorizer:
    """Factors ``Q + diag(a)`` (SPD) for varying a with a fixed sparsity pattern (seed 3.4.4).

    solver "splu" (or "auto"): SuperLU in symmetric mode, no pivoting; the first call picks
    the minimum-degree ordering, later calls factor the matrix pre-permuted by it with the
    natural ordering (the same elimination order, without recomputing it). "cholespy":
    CHOLMOD's simplicial Cholesky (nested-dissection ordering on every call).
    """

    def __init__(self, Q: sp.spmatrix, solver: str) -> None:
        self.Q = sp.csc_matrix(Q)
        self.backend = "splu"
        if solver == "cholespy":
            try:
                import cholespy  # noqa: F401
            except ImportError:
                check(False, "LaplacianDeformer()", "solver",
                      "'splu' or 'auto' without cholespy (pip install 'vhr[geometry]')", solver)
            self.backend = "cholespy"
        self._inv: np.ndarray | None = None
        self._Qp: sp.csc_matrix | None = None

    def factor(self, a: np.ndarray) -> _Factor:
        if self.backend == "cholespy":
            from cholespy import CholeskySolverD, MatrixType

            C = sp.coo_matrix(self.Q + sp.diags(a))
            return _Factor(chol=CholeskySolverD(C.shape[0], C.row.astype(np.int32), C.col.astype(np.int32),
                                                C.data.astype(np.float64), MatrixType.COO))
        if self._inv is None:
            lu = spla.splu(sp.csc_matrix(self.Q + sp.diags(a)), **_SPD_OPTIONS)
            self._inv = np.argsort(lu.perm_c)
            self._Qp = sp.csc_matrix(self.Q[self._inv][:, self._inv])
            return _Factor(lu=lu)
        Ap = sp.csc_matrix(self._Qp + sp.diags(a[self._inv]))
        lu = spla.splu(Ap, permc_spec="NATURAL", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        return _Factor(lu=lu, inv=self._inv)


def _rotations_svd(S: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations R = V U^T closest to S^T, S = U s V^T (reflections fixed)."""
    U, _, Vt = np.linalg.svd(S)
    R = np.einsum("nji,nkj->nik", Vt, U)        # V U^T
    neg = np.linalg.det(R) < 0
    if neg.any():
        U2 = U[neg].copy()
        U2[:, :, 2] *= -1
        R[neg] = np.einsum("nji,nkj->nik", Vt[neg], U2)
    return R


def _rotations_from_cov(S: np.ndarray, *, tol: float = 1e-13, max_iter: int = 30,
                        min_det: float = 1e-9) -> np.ndarray:
    """(n, 3, 3) rotations maximising ``tr(R S)`` per vertex: the polar factor of S^T.

    Scaled Newton (Higham 1986): ``M <- (g M + M^-T / g) / 2``, ``g = sqrt(|M^-1|_F / |M|_F)``,
    on the 9 components as arrays (``M^-T`` = cofactors / det). Matrices with
    ``det <= min_det |M|_F^3`` (reflections, near-singular) or not converged to ``tol`` in
    ``max_iter`` iterations are done by :func:`_rotations_svd`.
    """
    n = len(S)
    M = np.ascontiguousarray(np.swapaxes(S, 1, 2).reshape(n, 9).T)   # rows: S^T row-major
    a, b, c, d, e, f, g, h, i = M
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    good = det > min_det * np.einsum("ij,ij->j", M, M) ** 1.5
    idx = np.flatnonzero(good)
    M = M[:, idx]
    C = np.empty_like(M)
    step = np.full(len(idx), np.inf)
    for _ in range(max_iter):
        a, b, c, d, e, f, g, h, i = M
        C[0], C[1], C[2] = e * i - f * h, f * g - d * i, d * h - e * g        # cofactors
        C[3], C[4], C[5] = c * h - b * i, a * i - c * g, b * g - a * h
        C[6], C[7], C[8] = b * f - c * e, c * d - a * f, a * e - b * d
        dt = a * C[0] + b * C[1] + c * C[2]
        gam = np.sqrt(np.sqrt(np.einsum("ij,ij->j", C, C) / np.einsum("ij,ij->j", M, M)) / dt)
        Mn = 0.5 * (gam * M + C / (gam * dt))
        dM = np.abs(Mn - M)
        M = Mn
        if len(idx) == 0 or dM.max() < tol:
            step = np.zeros(len(idx))
            break
        step = dM.max(0)
    done = step < tol
    R = np.empty((n, 3, 3))
    R[idx] = M.T.reshape(-1, 3, 3)
    slow = np.ones(n, dtype=bool)
    slow[idx[done]] = False
    if slow.any():
        R[slow] = _rotations_svd(S[slow])
    return R


@dataclass(frozen=True)
class LaplacianSettings:
    """Settings of :class:`LaplacianDeformer` (seed 3.4.4).

    sigma: constraint weight (a_i = sigma * confidence_i), 15; beta: weight of the volume
    term; arap_iterations: local-rotation iterations, 10 (1 and ``rotate=False``: a plain
    linear Laplacian solve); rotate: fit ARAP rotations; solver: "splu" (SuperLU, symmetric
    mode, one kept ordering), "cholespy" or "auto" (splu, the faster on the pipeline's
    volumetric systems).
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
        self._LsT, self._LvT = self.Ls.T.tocsr(), self.Lv.T.tocsr()
        # neighbourhoods for the rotation fit: positive edge weights of both Laplacians
        Wadj = abs(self.Ls) + abs(self.Lv)
        Wadj = sp.triu(Wadj, k=1).tocoo()
        self._ei, self._ej, self._ew = Wadj.row, Wadj.col, Wadj.data
        m = len(self._ei)
        # covariance S_i = sum_j w_ij (y_j - y_i)(x_j - x_i)^T over both ends of every edge
        self._edge_sum = sp.csr_matrix((np.ones(2 * m), (np.concatenate([self._ei, self._ej]),
                                                         np.tile(np.arange(m), 2))), shape=(n, m))
        self._wey = self._ew[:, None] * (self.rest[self._ej] - self.rest[self._ei])
        self._factorizer = _Factorizer(self.Q, settings.solver)
        self._cache: dict[str, _Factor] = {}
        self.factorizations = 0

    def _factor(self, a: np.ndarray) -> tuple["_Factor", bool]:
        key = hashlib.sha1(a.tobytes()).hexdigest()
        if key in self._cache:
            return self._cache[key], False
        if len(self._cache) >= 4:
            self._cache.pop(next(iter(self._cache)))
        lu = self._factorizer.factor(a)
        self._cache[key] = lu
        self.factorizations += 1
        return lu, True

    def fit_rotations(self, X: np.ndarray) -> np.ndarray:
        """(N, 3, 3) per-vertex rotations taking rest-pose edges onto those of X (ARAP local step)."""
        ex = X[self._ej] - X[self._ei]
        m = len(ex)
        S = np.asarray(self._edge_sum @ (self._wey[:, :, None] * ex[:, None, :]).reshape(m, 9)).reshape(-1, 3, 3)
        R = _rotations_from_cov(S)
        lonely = np.abs(S).sum((1, 2)) == 0
        R[lonely] = np.eye(3)
        return R

    def energy(self, X: np.ndarray, targets: np.ndarray, a: np.ndarray, R: np.ndarray) -> float:
        """Eq 3.3 energy of X (N, 3) for targets (N, 3), weights a (N,) and rotations R (N, 3, 3)."""
        t = np.where(a[:, None] > 0, targets, 0.0)
        return self._energy(X, t, a, np.einsum("nij,nj->ni", R, self.e), np.einsum("nij,nj->ni", R, self.d))

    def _energy(self, X: np.ndarray, t: np.ndarray, a: np.ndarray, re: np.ndarray, rd: np.ndarray) -> float:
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
            rhs = self._LsT @ re + b * (self._LvT @ rd) + a[:, None] * Tz
            X = lu.solve(rhs)
            energies.append(self._energy(X, Tz, a, re, rd))
            if self.settings.rotate and it + 1 < iters:
                R = self.fit_rotations(X)
        return DeformResult(X, R, np.array(energies), factored)
