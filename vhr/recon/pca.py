"""PCA-based pose estimation and denoising (seed section 3.5).

- :func:`procrustes`: closest rigid / similarity transform (Umeyama), the baseline of 3.5
  and the "closest rigid transform" used throughout ch. 3.
- :func:`rotation_alignment` (3.5.1): rotation estimation for deforming meshes without a
  known deformation basis, from the edge matrix and its so(3)-generator images (eq 3.4),
  the rotation-suppressed basis (:func:`rotation_suppressed_projection`) iterated to
  convergence.
- :func:`translation_alignment` (3.5.2): per-frame translations minimising a Tukey
  biweight loss cut at 1 cm (eq 3.5 without the eye terms; the full eq 3.5 with one
  globally consistent pivot pair is
  :func:`vhr.recon.sequence_pose.eye_translation_alignment`, which starts from this).
- :func:`pca_reduce` (3.5.3): weighted PCA keeping 95 % (first pass, 3.3.3) or 99 %
  (final, 3.3.5) of the variance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vhr.errors import check

#: Generators of so(3) (eq 3.4): ``G[a] @ v == cross(e_a, v)``.
GENERATORS = np.array([
    [[0, 0, 0], [0, 0, -1], [0, 1, 0]],
    [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
    [[0, -1, 0], [1, 0, 0], [0, 0, 0]],
], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """``x' = s R x + t``: R (3, 3) rotation, t (3,), s scale (1 for a rigid transform)."""

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    def apply(self, X: np.ndarray) -> np.ndarray:
        """(..., 3) points transformed."""
        return self.s * np.asarray(X, dtype=np.float64) @ self.R.T + self.t

    def inverse(self) -> "RigidTransform":
        Ri = self.R.T
        return RigidTransform(Ri, -(Ri @ self.t) / self.s, 1.0 / self.s)

    @property
    def angle_deg(self) -> float:
        """Rotation angle of R in degrees."""
        return float(np.degrees(Rotation.from_matrix(self.R).magnitude()))


def _points(X, where: str, param: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    check(X.ndim == 2 and X.shape[1] == 3, where, param, "an (N, 3) array", X.shape)
    check(bool(np.isfinite(X).all()), where, param, "finite", "NaN/Inf")
    return X


def procrustes(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None, *,
               scale: bool = False, translate: bool = True) -> RigidTransform:
    """Closest rigid (``scale=True``: similarity) transform with ``T(src) ~ dst``.

    Weighted Umeyama: minimises ``sum_i w_i |s R src_i + t - dst_i|^2``; the rotation comes
    from :meth:`scipy.spatial.transform.Rotation.align_vectors` (a proper rotation, no
    reflection). src, dst: (N, 3); weights: (N,) >= 0 with a positive sum.
    """
    where = "procrustes()"
    src = _points(src, where, "src")
    dst = _points(dst, where, "dst")
    check(src.shape == dst.shape, where, "dst", f"the shape of src {src.shape}", dst.shape)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    check(w.shape == (len(src),) and bool((w >= 0).all()) and w.sum() > 0, where, "weights",
          f"({len(src)},) non-negative with a positive sum", w.shape)
    if translate:
        ms = w @ src / w.sum()
        md = w @ dst / w.sum()
    else:
        ms = md = np.zeros(3)
    a, b = src - ms, dst - md
    if np.count_nonzero(w) == 1 or np.allclose(a, 0):
        R = np.eye(3)
    else:
        R = Rotation.align_vectors(b, a, weights=w)[0].as_matrix()
    s = 1.0
    if scale:
        den = float(w @ (a * a).sum(1))
        check(den > 0, where, "src", "points that are not all equal", "coincident points")
        s = float(w @ (b * (a @ R.T)).sum(1)) / den
    return RigidTransform(R, md - s * R @ ms, s)


def tukey_biweight(r: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """Tukey's biweight: (rho(r), IRLS weight w(r) = rho'(r) / r) for residual norms r.

    ``rho = c^2/6 (1 - (1 - (r/c)^2)^3)`` for ``|r| < c``, ``c^2/6`` beyond: residuals past
    the cut ``c`` add a constant and no pull (seed 3.5.2: c = 1 cm).
    """
    check(c > 0, "tukey_biweight()", "c", "> 0", c)
    r = np.asarray(r, dtype=np.float64)
    u = np.clip((r / c) ** 2, 0.0, 1.0)
    rho = c * c / 6.0 * (1.0 - (1.0 - u) ** 3)
    w = np.where(np.abs(r) < c, (1.0 - u) ** 2, 0.0)
    return rho, w


def _edges(meshes: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return meshes[..., edges[:, 1], :] - meshes[..., edges[:, 0], :]


def _closest_rotations(H: np.ndarray) -> np.ndarray:
    """(M, 3, 3) proper rotations R_t maximising trace(R_t^T H_t) (Kabsch, batched).

    H: (M, 3, 3) cross-covariances ``sum_e w_e dst_e src_e^T``, so R_t src ~ dst.
    """
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    D = np.ones(H.shape[:-1])
    D[..., 2] = d
    return np.einsum("mij,mj,mjk->mik", U, D, Vt)


def _rotation_between(src_vecs: np.ndarray, dst_vecs: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(M, 3, 3): per frame the rotation R minimising sum_e w_e |R src_e - dst_e|^2."""
    w = np.ones(src_vecs.shape[-2]) if weights is None else weights
    return _closest_rotations(np.einsum("e,mei,mej->mij", w, dst_vecs, src_vecs))


@dataclass(frozen=True, eq=False)
class RotationAlignment:
    """Result of :func:`rotation_alignment`.

    rotations: (M, 3, 3) R_t with ``meshes[t] ~ R_t (aligned shape)``: the aligned
        (rotation-removed) mesh is ``meshes[t] @ R_t`` (i.e. R_t^T x per vertex).
    suppressed_edges: (M, E, 3) the rotation-suppressed edge vectors of the last iteration.
    iterations: iterations run; converged: whether the update fell below ``tol_deg``;
    changes_deg: (iterations,) the largest per-frame rotation update of each iteration.
    """

    rotations: np.ndarray
    suppressed_edges: np.ndarray
    iterations: int
    converged: bool
    changes_deg: np.ndarray | None = None


def rotation_suppressed_projection(edges: np.ndarray, edge_weights: np.ndarray | None = None,
                                   *, rank_tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """One projection of seed 3.5.1: (rotation-suppressed edges (M, E, 3), rotational scores).

    edges: (M, E, 3) the current (roughly aligned) edge vectors X~_t. Builds
    ``X^ = [X~, G_x X~, G_y X~, G_z X~]`` (3E x 4M, eq 3.4; per-edge weights scale the rows
    by sqrt(w), which commutes with the block-diagonal generators), takes its principal
    components without mean subtraction, scores each by its rotation weight (squared
    coefficients in the last 3M columns) over its total weight, keeps the least rotational
    quarter, and projects X~ onto them. The components come from the 4M x 4M Gram matrix
    (``eigh``): with ``X^ V = U S`` the projection is ``U_k U_k^T X~ = X^ V_k V_k[:M]^T``, no
    division by small singular values. Components with eigenvalue below ``rank_tol`` times
    the largest are null (exactly low-rank data) and neither kept nor counted: of ``r``
    significant components ``min(M, ceil(r / 4))`` are kept (the seed's M of 4M when the
    data are full rank; K of 4K for an exact rank-K deformation).
    """
    Xe = np.asarray(edges, dtype=np.float64)
    M, E, _ = Xe.shape
    sw = np.ones(E) if edge_weights is None else np.sqrt(np.asarray(edge_weights, dtype=np.float64))
    cur = Xe * sw[None, :, None]
    Xt = cur.reshape(M, -1).T                                               # (3E, M), xyz interleaved
    Xh = np.concatenate([Xt] + [np.einsum("ij,mej->mei", G, cur).reshape(M, -1).T for G in GENERATORS], axis=1)
    C = Xh.T @ Xh                                                           # (4M, 4M)
    lam, Vc = np.linalg.eigh(C)
    sig = lam > rank_tol * max(float(lam[-1]), 1e-300)
    lam, Vc = lam[sig], Vc[:, sig]
    # W = S V^T: the per-component coefficients; the scale cancels in the score
    data = (Vc[:M] ** 2).sum(0)
    rot = (Vc[M:] ** 2).sum(0)
    score = rot / np.maximum(data + rot, 1e-300)
    n_keep = int(min(M, max(1, -(-len(lam) // 4))))
    keep = np.argsort(score, kind="stable")[:n_keep]
    Vk = Vc[:, keep]
    proj = Xh @ (Vk @ Vk[:M].T)                                             # (3E, M)
    return proj.T.reshape(M, E, 3) / sw[None, :, None].clip(1e-300), score


def rotation_alignment(meshes: np.ndarray, template: np.ndarray, edges: np.ndarray, *,
                       edge_weights: np.ndarray | None = None, iterations: int = 30,
                       tol_deg: float = 1e-5) -> RotationAlignment:
    """Rotation alignment of deforming meshes (seed 3.5.1), iterated to convergence.

    meshes: (M, N, 3) vertex positions of M frames; template: (N, 3); edges: (E, 2) vertex
    index pairs (translation drops out of edge vectors); edge_weights: (E,) >= 0 (e.g. 0 on
    edges touching the eyeballs or teeth, which do not move with the skull).

    Start: each frame's edges roughly aligned to the template's by Procrustes (R0_t). Each
    iteration: remove the current R_t from the original edges (``R_t^T X~_t``), project onto
    the rotation-suppressed basis (:func:`rotation_suppressed_projection`, eq 3.4), rigidly
    align the mean projected edges with the template's edges (the basis "may itself contain a
    global rotation") and apply that rotation to every frame, then take the closest rotation
    from the original edges to the projected ones as the new R_t. It stops when no R_t moved
    more than ``tol_deg`` (the seed observed 10-20 iterations; exactly rotated or smoothly
    deforming meshes converge in a handful).

    One deliberate difference from the seed's wording: each iteration re-derotates the
    *original* edges with the current R_t (an exact rotation) instead of projecting the
    previous projection again, so the linearisation error O(|r|^2) of the generators does
    not accumulate in the shapes; the fixed point is the same.

    A note on what "the" rotation of a deforming mesh is: a deformation whose edge vectors
    have a component along ``G_a X~`` (a first-order rotation of the mean shape) is, to first
    order, indistinguishable from a rotation, and the method assigns that component to R_t.
    Deformations free of it (a jaw that opens without swinging the whole face) leave R_t
    exact up to second-order terms.
    """
    where = "rotation_alignment()"
    X = np.asarray(meshes, dtype=np.float64)
    check(X.ndim == 3 and X.shape[2] == 3 and X.shape[0] >= 2, where, "meshes", "an (M >= 2, N, 3) array", X.shape)
    check(bool(np.isfinite(X).all()), where, "meshes", "finite", "NaN/Inf")
    Y = _points(template, where, "template")
    check(Y.shape[0] == X.shape[1], where, "template", f"({X.shape[1]}, 3)", Y.shape)
    e = np.asarray(edges, dtype=np.int64)
    check(e.ndim == 2 and e.shape[1] == 2 and len(e) >= 2 and e.min() >= 0 and e.max() < X.shape[1],
          where, "edges", f"an (E >= 2, 2) array of indices < {X.shape[1]}", e.shape)
    if edge_weights is None:
        w = np.ones(len(e))
    else:
        w = np.asarray(edge_weights, dtype=np.float64).reshape(-1)
        check(w.shape == (len(e),) and bool(np.isfinite(w).all() and (w >= 0).all()) and np.count_nonzero(w) >= 2,
              where, "edge_weights", f"({len(e)},) non-negative with >= 2 positive", w.shape)
        nz = w > 0
        e, w = e[nz], w[nz]
    check(isinstance(iterations, (int, np.integer)) and iterations >= 1, where, "iterations", "an int >= 1", iterations)
    check(tol_deg > 0, where, "tol_deg", "> 0", tol_deg)
    Xe = _edges(X, e)                     # (M, E, 3)
    Ye = _edges(Y, e)                     # (E, 3)
    # rough Procrustes alignment: meshes ~ Rt @ aligned
    Rt = _rotation_between(np.broadcast_to(Ye, Xe.shape), Xe, w)
    converged = False
    Xs = Xe
    changes = []
    for _ in range(int(iterations)):
        cur = np.einsum("mji,mej->mei", Rt, Xe)                            # R_t^T x : rotation removed
        Xs, _ = rotation_suppressed_projection(cur, w)
        Rg = _rotation_between(Xs.mean(0)[None], Ye[None], w)[0]           # mean projected edges -> template
        Xs = Xs @ Rg.T
        Rnew = _rotation_between(Xs, Xe, w)                                 # Xe ~ Rnew @ Xs
        change = float(np.degrees(Rotation.from_matrix(np.einsum("mji,mjk->mik", Rnew, Rt)).magnitude()).max())
        changes.append(change)
        Rt = Rnew
        if change < tol_deg:
            converged = True
            break
    return RotationAlignment(Rt, Xs, len(changes), converged, np.array(changes))


@dataclass(frozen=True, eq=False)
class TranslationAlignment:
    """Result of :func:`translation_alignment`.

    translations: (M, 3) t_t in the aligned space (``aligned[t] - t_t`` is registered);
    reference: (N, 3) the mean aligned mesh translated onto the template (A-bar);
    weights: (M, N) final Tukey weights (0 where a vertex moved more than the cut).
    """

    translations: np.ndarray
    reference: np.ndarray
    weights: np.ndarray


def translation_alignment(aligned: np.ndarray, template: np.ndarray, *, cut: float = 0.01,
                          iterations: int = 30) -> TranslationAlignment:
    """Translation alignment (seed 3.5.2, eq 3.5 surface term) by IRLS on Tukey's biweight.

    aligned: (M, N, 3) rotation-aligned meshes A_t; template: (N, 3); cut: the Tukey cut in
    metres (the seed's 1 cm). Each frame's translation is the Tukey-weighted mean of
    ``a_i^t - a-bar_i``, started from the per-coordinate median (robust to a wide-open
    mouth). Frames decouple without the eye terms, so IRLS per frame is exact here.
    """
    where = "translation_alignment()"
    A = np.asarray(aligned, dtype=np.float64)
    check(A.ndim == 3 and A.shape[2] == 3, where, "aligned", "an (M, N, 3) array", A.shape)
    Y = _points(template, where, "template")
    check(Y.shape[0] == A.shape[1], where, "template", f"({A.shape[1]}, 3)", Y.shape)
    check(cut > 0, where, "cut", "> 0 (metres)", cut)
    mean = A.mean(0)
    ref = mean + (Y.mean(0) - mean.mean(0))
    d = A - ref                                              # (M, N, 3)
    t = np.median(d, axis=1)
    w = np.ones(A.shape[:2])
    for _ in range(int(iterations)):
        r = np.linalg.norm(d - t[:, None], axis=2)
        _, w = tukey_biweight(r, cut)
        sw = w.sum(1, keepdims=True)
        check(bool((sw > 0).all()), where, "cut", "large enough that some vertices are inliers", cut)
        t_new = np.einsum("mn,mnk->mk", w, d) / sw
        if np.abs(t_new - t).max() < 1e-12:
            t = t_new
            break
        t = t_new
    return TranslationAlignment(t, ref, w)


@dataclass(frozen=True, eq=False)
class PCAModel:
    """Result of :func:`pca_reduce`.

    mean: (N, 3); basis: (K, N, 3) deformation basis in the frame space's least-squares
    sense; coefficients: (M, K); explained: (K,) fraction of the (weighted) variance per
    component; reconstruction: (M, N, 3) the denoised meshes.
    """

    mean: np.ndarray
    basis: np.ndarray
    coefficients: np.ndarray
    explained: np.ndarray
    reconstruction: np.ndarray

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[0])


def pca_reduce(meshes: np.ndarray, variance: float = 0.95,
               vertex_weights: np.ndarray | None = None) -> PCAModel:
    """Weighted PCA dimension reduction (seed 3.5.3): keep ``variance`` of the variance.

    meshes: (M, N, 3) pose-aligned meshes; variance: 0.95 in the first pass (3.3.3), 0.99
    in the final one (3.3.5); vertex_weights: (N,) >= 0, the mean flow confidence a_i of
    eq 3.3. The frame-space subspace is chosen on the weighted data; every vertex,
    zero-weight ones included, is then projected onto it.
    """
    where = "pca_reduce()"
    X = np.asarray(meshes, dtype=np.float64)
    check(X.ndim == 3 and X.shape[2] == 3 and X.shape[0] >= 2, where, "meshes", "an (M >= 2, N, 3) array", X.shape)
    check(0 < variance <= 1, where, "variance", "in (0, 1]", variance)
    M, N, _ = X.shape
    w = np.ones(N) if vertex_weights is None else np.asarray(vertex_weights, dtype=np.float64).reshape(-1)
    check(w.shape == (N,) and bool((w >= 0).all()) and w.sum() > 0, where, "vertex_weights",
          f"({N},) non-negative with a positive sum", w.shape)
    mean = X.mean(0)
    D = (X - mean).reshape(M, -1)
    U, S, Vt = np.linalg.svd(D * np.sqrt(np.repeat(w, 3)), full_matrices=False)
    var = S ** 2
    total = var.sum()
    if total <= 0:
        return PCAModel(mean, np.zeros((0, N, 3)), np.zeros((M, 0)), np.zeros(0), X.copy())
    frac = np.cumsum(var) / total
    k = int(min(np.searchsorted(frac, variance - 1e-12) + 1, len(S)))
    Uk = U[:, :k]
    coeff = Uk * S[:k]
    basis = (Uk.T @ D) / S[:k, None]                        # least-squares basis, all vertices
    recon = mean + (Uk @ (Uk.T @ D)).reshape(M, N, 3)
    return PCAModel(mean, basis.reshape(k, N, 3), coeff, var[:k] / total, recon)
