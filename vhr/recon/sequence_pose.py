"""Pose estimation and denoising over a whole sequence: phases 3 and 5 of seed ch. 3.

Plain arrays in, plain arrays out (no rendering): per-frame meshes in the template topology
(metres), the template's edges (or faces), optional per-frame eye evidence.

- :func:`phase3` (seed 3.3.3 with 3.5.1-3.5.3): rotation alignment on the mesh edges with the
  rotation-suppressed basis (eq 3.4, :func:`vhr.recon.pca.rotation_alignment`), translation
  alignment with globally consistent eye pivots and Tukey's biweight cut at 1 cm (eq 3.5,
  :func:`eye_translation_alignment`, ``scipy.optimize.least_squares`` with a robust loss in
  place of Ceres), weighted PCA keeping 95 % of the variance, the denoised meshes re-posed
  into world space, and the personalized template = the frame closest to the PCA mean.
- :func:`phase5` (seed 3.3.5): the same registration to the personalized template with PCA
  at 99 % (it removes the "sizzling" of optical flow), and the eye gaze smoothed by a
  Gaussian over time (:func:`smooth_gaze`).
- :func:`procrustes_baseline`: per-frame Procrustes alignment to the template, the seed's
  fig. 3.9 comparison.

Pose convention (all results): ``world = R_t head + T_t``; ``head = R_t^T (world - T_t)``.
The head frame is the template's (rotations are aligned with the template's edges, the mean
translation with the template's centroid), defined only up to what the template fixes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import least_squares

from vhr.errors import check
from vhr.recon import SEED_LENGTH_UNIT_M
from vhr.recon.eyes import BARRIER_RATE, barrier_residual
from vhr.recon.pca import (
    PCAModel,
    RotationAlignment,
    pca_reduce,
    procrustes,
    rotation_alignment,
    translation_alignment,
    tukey_biweight,
)

TUKEY_CUT_M = 0.01        #: Tukey biweight cut of eq 3.5 (seed 3.5.2: "ignore cumulative error past 1 cm")
PHASE3_VARIANCE = 0.95    #: PCA variance kept in phase 3 (seed 3.3.3)
PHASE5_VARIANCE = 0.99    #: PCA variance kept in phase 5 (seed 3.3.5)


# --------------------------------------------------------------------------- inputs

def edges_from_faces(faces: np.ndarray) -> np.ndarray:
    """(E, 2) unique undirected edges (sorted pairs) of an (F, 3) triangle array."""
    f = np.asarray(faces, dtype=np.int64)
    check(f.ndim == 2 and f.shape[1] == 3 and len(f) >= 1, "edges_from_faces()", "faces", "an (F >= 1, 3) array", f.shape)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _edges(edges, n_vertices: int, where: str) -> np.ndarray:
    e = np.asarray(edges, dtype=np.int64)
    check(e.ndim == 2 and e.shape[1] in (2, 3) and len(e) >= 2, where, "edges",
          "an (E, 2) edge or (F, 3) face array", e.shape)
    if e.shape[1] == 3:
        e = edges_from_faces(e)
    check(e.min() >= 0 and e.max() < n_vertices, where, "edges", f"vertex ids in [0, {n_vertices})",
          (int(e.min()), int(e.max())))
    return e


def _meshes(meshes, where: str, param: str = "meshes", min_frames: int = 2) -> np.ndarray:
    X = np.asarray(meshes, dtype=np.float64)
    check(X.ndim == 3 and X.shape[2] == 3 and X.shape[0] >= min_frames and X.shape[1] >= 3, where, param,
          f"an (N >= {min_frames} frames, V >= 3, 3) array", X.shape)
    check(bool(np.isfinite(X).all()), where, param, "finite", "NaN/Inf")
    return X


def _template(template, n_vertices: int, where: str) -> np.ndarray:
    Y = np.asarray(template, dtype=np.float64)
    check(Y.shape == (n_vertices, 3), where, "template", f"({n_vertices}, 3), the meshes' vertices", Y.shape)
    check(bool(np.isfinite(Y).all()), where, "template", "finite", "NaN/Inf")
    return Y


def _weights(weights, n_vertices: int, where: str, param: str = "weights") -> np.ndarray:
    if weights is None:
        return np.ones(n_vertices)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    check(w.shape == (n_vertices,) and bool(np.isfinite(w).all() and (w >= 0).all()) and np.count_nonzero(w) >= 3,
          where, param, f"({n_vertices},) non-negative with >= 3 positive", w.shape)
    return w


def _pivots(pivots, n_frames: int, where: str, param: str = "eye_pivots") -> np.ndarray | None:
    if pivots is None:
        return None
    P = np.asarray(pivots, dtype=np.float64)
    check(P.ndim == 3 and P.shape[0] == n_frames and P.shape[2] == 3 and P.shape[1] >= 1, where, param,
          f"an ({n_frames}, J, 3) array of per-frame world pivots", P.shape)
    check(bool(np.isfinite(P).all()), where, param, "finite", "NaN/Inf")
    return P


# --------------------------------------------------------------------------- poses

@dataclass(frozen=True, eq=False)
class Poses:
    """Rigid head poses of a sequence: ``world = R_t head + T_t``.

    rotations: (N, 3, 3); translations: (N, 3) metres.
    """

    rotations: np.ndarray
    translations: np.ndarray

    def to_head(self, world: np.ndarray) -> np.ndarray:
        """(N, V, 3) world points -> head frame, ``R_t^T (x - T_t)``."""
        return np.einsum("nji,nvj->nvi", self.rotations, np.asarray(world, np.float64) - self.translations[:, None])

    def to_world(self, head: np.ndarray) -> np.ndarray:
        """(N, V, 3) head-frame points -> world, ``R_t h + T_t``."""
        return np.einsum("nij,nvj->nvi", self.rotations, np.asarray(head, np.float64)) + self.translations[:, None]


def procrustes_baseline(meshes: np.ndarray, template: np.ndarray, weights: np.ndarray | None = None) -> Poses:
    """Per-frame Procrustes poses (the baseline of seed 3.5 / fig. 3.9).

    meshes: (N, V, 3) world; template: (V, 3); weights: (V,) >= 0 (e.g. 1 on skin, 0 on the
    eyeballs). Each frame's pose is the closest rigid transform from the template onto it,
    so the head frame is the template's.
    """
    where = "procrustes_baseline()"
    X = _meshes(meshes, where, min_frames=1)
    Y = _template(template, X.shape[1], where)
    w = _weights(weights, X.shape[1], where)
    fits = [procrustes(Y, x, w) for x in X]
    return Poses(np.stack([f.R for f in fits]), np.stack([f.t for f in fits]))


# --------------------------------------------------------------------------- eq 3.5

def _tukey_loss(c2: float, groups: np.ndarray, n_groups: int, robust: np.ndarray, scale: np.ndarray):
    """A ``least_squares`` loss: Tukey's biweight on the squared norm of each 3-vector residual.

    Residual element k belongs to group ``groups[k]`` (one vertex or pivot of one frame, its
    x, y, z); for robust groups the loss of the group is ``scale * tukey(s)`` with ``s`` the
    group's sum of squares and tukey(s) = c^2/3 (1 - (1 - s/c^2)^3) for s < c^2, c^2/3
    beyond (so tukey ~ s near 0 and 0.5 * the sum matches :func:`vhr.recon.pca.tukey_biweight`'s
    rho); other groups get ``scale * s``. The value is spread over the group's elements, the
    first derivative is the group's; the second is left at 0 (Gauss-Newton / IRLS weights).
    """

    def loss(z):
        s = np.bincount(groups, weights=z, minlength=n_groups)[groups]
        rho = np.empty((3, z.size))
        u = np.clip(s / c2, 0.0, 1.0)
        frac = np.divide(z, s, out=np.full_like(z, 1.0 / 3.0), where=s > 0)
        rho[0] = np.where(robust, c2 / 3.0 * (1.0 - (1.0 - u) ** 3) * frac, z)
        rho[1] = np.where(robust, np.where(s < c2, (1.0 - u) ** 2, 0.0), 1.0)
        rho[2] = 0.0
        return rho * scale

    return loss


@dataclass(frozen=True, eq=False)
class EyeTranslationAlignment:
    """Result of :func:`eye_translation_alignment`.

    translations: (M, 3) t_t in the aligned space (``aligned[t] - t_t`` is the head frame);
    pivots: (J, 3) the globally consistent eye pivots e-bar_j in the head frame, or None
        without eye evidence; reference: (N, 3) A-bar, the mean aligned mesh translated onto
        the template; weights: (M, N) final Tukey weights of the surface terms;
    cost: final half sum of squares (in cm^2, the seed's length unit); nfev; success.
    """

    translations: np.ndarray
    pivots: np.ndarray | None
    reference: np.ndarray
    weights: np.ndarray
    cost: float
    nfev: int
    success: bool


def eye_translation_alignment(aligned: np.ndarray, template: np.ndarray, *,
                              vertex_weights: np.ndarray | None = None,
                              eye_pivots: np.ndarray | None = None,
                              eye_sockets: Sequence[np.ndarray] | None = None,
                              template_pivots: np.ndarray | None = None,
                              pivot_weight: float = 1.0, cut: float = TUKEY_CUT_M,
                              unit_m: float = SEED_LENGTH_UNIT_M, max_nfev: int = 50) -> EyeTranslationAlignment:
    """Translations and globally consistent eye pivots minimising eq 3.5 (seed 3.5.2).

    ``sum_t [ sum_{i in S} w_i psi(|a_i^t - t_t - a-bar_i|)
              + sum_j sum_{i in E_j} f(|a_i^t - t_t - e-bar_j|, |y_i - e^Y_j|)
              + pivot_weight sum_j psi(|p_j^t - t_t - e-bar_j|) ]``

    aligned: (M, N, 3) rotation-aligned meshes A_t = R_t^T X_t; template: (N, 3) Y;
    vertex_weights: (N,) w_i >= 0, the surface set S = {w_i > 0}; eye_sockets: J arrays of
    vertex ids E_j (the socket / eyelid vertices of eye j) with ``template_pivots`` (J, 3)
    e^Y_j; f is the 3.4.5 barrier (:func:`vhr.recon.eyes.barrier_residual`); eye_pivots:
    (M, J, 3) per-frame pivots (the phase-2 eyeball fits) in the aligned space, a vhr
    addition: the third, Tukey-weighted sum, per-frame eye evidence when sockets are not
    given or to start the pivots. psi is Tukey's biweight cut at ``cut`` (1 cm). All
    residuals are read in ``unit_m`` (cm, the unit of the barrier's exponent). The start is
    the per-frame IRLS of :func:`vhr.recon.pca.translation_alignment` and the median of the
    per-frame pivots (else the template's); ``scipy.optimize.least_squares`` ('trf', sparse
    Jacobian, a callable Tukey loss on the surface and pivot residuals, plain squares on the
    barrier ones) then solves all t_t and e-bar_j together, as the seed does with Ceres.
    Without eye evidence the frames decouple and the IRLS start is the answer (pivots None).
    """
    where = "eye_translation_alignment()"
    A = _meshes(aligned, where, "aligned", min_frames=1)
    M, N, _ = A.shape
    Y = _template(template, N, where)
    w = _weights(vertex_weights, N, where, "vertex_weights")
    check(cut > 0, where, "cut", "> 0 (metres)", cut)
    check(unit_m > 0, where, "unit_m", "> 0 (metres)", unit_m)
    check(pivot_weight >= 0, where, "pivot_weight", ">= 0", pivot_weight)
    P = _pivots(eye_pivots, M, where)
    sockets = None
    if eye_sockets is not None:
        check(template_pivots is not None, where, "template_pivots", "given with eye_sockets (J, 3)", None)
        E_Y = np.asarray(template_pivots, dtype=np.float64)
        check(E_Y.ndim == 2 and E_Y.shape[1] == 3 and len(E_Y) == len(eye_sockets) >= 1, where, "template_pivots",
              f"({len(eye_sockets)}, 3), one per socket", E_Y.shape)
        sockets = [np.asarray(s, dtype=np.int64).reshape(-1) for s in eye_sockets]
        for s in sockets:
            check(len(s) >= 3 and s.min() >= 0 and s.max() < N, where, "eye_sockets",
                  f">= 3 vertex ids in [0, {N}) per eye", len(s))
        if P is not None:
            check(P.shape[1] == len(sockets), where, "eye_pivots", f"{len(sockets)} pivots per frame, one per socket",
                  P.shape)
    elif template_pivots is not None:
        E_Y = np.asarray(template_pivots, dtype=np.float64)
        check(E_Y.ndim == 2 and E_Y.shape[1] == 3, where, "template_pivots", "a (J, 3) array", E_Y.shape)
    else:
        E_Y = None
    J = len(sockets) if sockets is not None else (P.shape[1] if P is not None else 0)

    # start: the per-frame IRLS (surface term only) and the median per-frame pivots
    S = np.flatnonzero(w > 0)
    init = translation_alignment(A[:, S], Y[S], cut=cut)
    ref = np.empty_like(Y)
    mean = A.mean(0)
    ref[:] = mean + (Y[S].mean(0) - mean[S].mean(0))
    t0 = init.translations
    if J == 0:
        _, tw = tukey_biweight(np.linalg.norm(A - t0[:, None] - ref, axis=2), cut)
        return EyeTranslationAlignment(t0, None, ref, tw * (w > 0), 0.0, 0, True)
    if P is not None:
        e0 = np.median(P - t0[:, None], axis=0)
    elif E_Y is not None and len(E_Y) == J:
        e0 = E_Y.copy()
    else:
        e0 = np.zeros((J, 3))

    u = float(unit_m)
    eps = 1e-4 * u
    dS = A[:, S] - ref[S]                                   # (M, Ns, 3): residual = dS - t
    sw = w[S]
    n_s = M * len(S)
    if sockets is not None:
        s_ids = np.concatenate(sockets)
        s_eye = np.concatenate([np.full(len(s), j) for j, s in enumerate(sockets)])
        s_dist = np.linalg.norm(Y[s_ids] - E_Y[s_eye], axis=1)
        dE = A[:, s_ids]                                    # residual vector = dE - t - e_j
    else:
        s_ids = np.zeros(0, np.int64)
        s_eye = s_ids
        s_dist = np.zeros(0)
        dE = np.zeros((M, 0, 3))
    n_e = M * len(s_ids)
    n_p = M * J if (P is not None and pivot_weight > 0) else 0
    s_dist_t = np.tile(s_dist, M)
    frames_s = np.repeat(np.arange(M), len(S))
    frames_e = np.repeat(np.arange(M), len(s_ids))
    eyes_e = np.tile(s_eye, M)
    frames_p = np.repeat(np.arange(M), J)[:n_p]
    eyes_p = np.tile(np.arange(J), M)[:n_p]

    def unpack(x):
        return x[:3 * M].reshape(M, 3), x[3 * M:].reshape(J, 3)

    def parts(x):
        t, e = unpack(x)
        ds = (dS - t[:, None]).reshape(-1, 3)
        de = (dE - t[:, None]).reshape(-1, 3) - e[eyes_e]
        ne = np.sqrt((de * de).sum(1) + eps * eps)
        dp = (P - t[:, None] - e[None]).reshape(-1, 3) if n_p else np.zeros((0, 3))
        return ds, de, ne, dp

    def fun(x):
        ds, de, ne, dp = parts(x)
        rb, _ = barrier_residual(ne, s_dist_t, rate=BARRIER_RATE, unit_m=u)
        return np.concatenate([ds.ravel() / u, rb, dp.ravel() / u])

    # the linear blocks of the Jacobian (surface and pivot rows) are constant
    rs = np.arange(3 * n_s)
    cs = (3 * frames_s[:, None] + np.arange(3)).ravel()
    rp = 3 * n_s + n_e + np.arange(3 * n_p)
    cp_t = (3 * frames_p[:, None] + np.arange(3)).ravel()
    cp_e = (3 * M + 3 * eyes_p[:, None] + np.arange(3)).ravel()
    re = 3 * n_s + np.repeat(np.arange(n_e), 3)
    ce_t = (3 * frames_e[:, None] + np.arange(3)).ravel()
    ce_e = (3 * M + 3 * eyes_e[:, None] + np.arange(3)).ravel()
    shape = (3 * n_s + n_e + 3 * n_p, 3 * (M + J))

    def jac(x):
        _, de, ne, _ = parts(x)
        _, db = barrier_residual(ne, s_dist_t, rate=BARRIER_RATE, unit_m=u)
        ge = (-(db / u)[:, None] * de / ne[:, None]).ravel()
        rows = np.concatenate([rs, re, re, rp, rp])
        cols = np.concatenate([cs, ce_t, ce_e, cp_t, cp_e])
        vals = np.concatenate([np.full(3 * n_s, -1.0 / u), ge, ge, np.full(6 * n_p, -1.0 / u)])
        return sparse.csr_matrix((vals, (rows, cols)), shape=shape)

    # loss groups: one per surface vertex and frame, one per barrier residual, one per pivot and frame
    groups = np.concatenate([np.repeat(np.arange(n_s), 3), n_s + np.arange(n_e),
                             n_s + n_e + np.repeat(np.arange(n_p), 3)])
    robust = np.concatenate([np.ones(3 * n_s, bool), np.zeros(n_e, bool), np.ones(3 * n_p, bool)])
    scale = np.concatenate([np.repeat(np.tile(sw, M), 3), np.ones(n_e), np.full(3 * n_p, float(pivot_weight))])
    loss = _tukey_loss((cut / u) ** 2, groups, n_s + n_e + n_p, robust, scale)
    x0 = np.concatenate([t0.ravel(), e0.ravel()])
    sol = least_squares(fun, x0, jac=jac, method="trf", loss=loss, tr_solver="lsmr", x_scale=u,
                        xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=int(max_nfev))
    t, e = unpack(sol.x)
    _, tw = tukey_biweight(np.linalg.norm(A - t[:, None] - ref, axis=2), cut)
    return EyeTranslationAlignment(t, e, ref, tw * (w > 0), float(sol.cost), int(sol.nfev), bool(sol.success))


# --------------------------------------------------------------------------- phases

@dataclass(frozen=True, eq=False)
class Phase3Result:
    """Result of :func:`phase3` (and the registration part of :func:`phase5`).

    rotations: (N, 3, 3), translations: (N, 3) the rigid poses, ``world = R_t head + T_t``;
    eye_pivots: (J, 3) the globally consistent pivots in the head frame (None without eye
    evidence); world_pivots: (N, J, 3) them posed per frame (or None);
    stabilized: (N, V, 3) the input meshes in the head frame (rigid motion removed);
    denoised: (N, V, 3) their PCA reconstruction (head frame); meshes: (N, V, 3) the denoised
    meshes re-posed into world space; pca: the :class:`vhr.recon.pca.PCAModel`;
    template_index: the frame closest to the PCA mean (the personalized template of 3.3.3);
    tukey_weights: (N, V) the final surface weights of eq 3.5 (0 past the cut, e.g. an open
    mouth); rotation: the :class:`vhr.recon.pca.RotationAlignment` diagnostics (of the last
    robust round); translation: the :class:`EyeTranslationAlignment`.
    """

    rotations: np.ndarray
    translations: np.ndarray
    eye_pivots: np.ndarray | None
    world_pivots: np.ndarray | None
    stabilized: np.ndarray
    denoised: np.ndarray
    meshes: np.ndarray
    pca: PCAModel
    template_index: int
    tukey_weights: np.ndarray
    rotation: RotationAlignment
    translation: EyeTranslationAlignment

    @property
    def poses(self) -> Poses:
        return Poses(self.rotations, self.translations)

    @property
    def personalized_template(self) -> np.ndarray:
        """(V, 3) the denoised head-frame mesh of :attr:`template_index`."""
        return self.denoised[self.template_index]


@dataclass(frozen=True, eq=False)
class Phase5Result(Phase3Result):
    """Result of :func:`phase5`: the fields of :class:`Phase3Result` (PCA at 99 %) and
    gaze: the smoothed gaze, shaped like the input ((N, J, 2) angles or (N, J, 3) unit
    directions); gaze_sigma_frames: the Gaussian's sigma in frames."""

    gaze: np.ndarray | None = None
    gaze_sigma_frames: float = 0.0


def _register_and_denoise(meshes, edges, template, eye_pivots, weights, *, pca_weights, eye_sockets,
                          template_pivots, variance, cut, rigid_cut, robust_rounds, iterations, where) -> dict:
    X = _meshes(meshes, where)
    N, V, _ = X.shape
    Y = _template(template, V, where)
    e = _edges(edges, V, where)
    w = _weights(weights, V, where)
    pw = w if pca_weights is None else _weights(pca_weights, V, where, "pca_weights")
    P = _pivots(eye_pivots, N, where)
    check(0 < variance <= 1, where, "variance", "in (0, 1]", variance)
    check(rigid_cut is None or rigid_cut > 0, where, "rigid_cut", "None or > 0 (metres)", rigid_cut)
    check(isinstance(robust_rounds, (int, np.integer)) and robust_rounds >= 1, where, "robust_rounds",
          "an int >= 1", robust_rounds)
    ew = np.minimum(w[e[:, 0]], w[e[:, 1]])
    check(np.count_nonzero(ew) >= 2, where, "weights", "positive on both ends of >= 2 edges", int(np.count_nonzero(ew)))

    rounds = 1 if rigid_cut is None else int(robust_rounds)
    for k in range(rounds):
        ra = rotation_alignment(X, Y, e, edge_weights=ew, iterations=iterations)
        A = np.einsum("nji,nvj->nvi", ra.rotations, X)                     # aligned space, R_t^T X_t
        if rigid_cut is not None and k + 1 < rounds:
            # vhr option: down-weight vertices that move far from the mean shape (jaw, lips)
            ta = translation_alignment(A[:, w > 0], Y[w > 0], cut=cut)
            ref = np.zeros_like(Y)
            ref[w > 0] = ta.reference
            dev = np.sqrt((np.square(A - ta.translations[:, None] - ref).sum(2)).mean(0))
            _, rw = tukey_biweight(dev, rigid_cut)
            wv = w * rw
            ew = np.minimum(wv[e[:, 0]], wv[e[:, 1]])
            if np.count_nonzero(ew) < 2:
                break
    Pa = None if P is None else np.einsum("nji,nkj->nki", ra.rotations, P)
    tr = eye_translation_alignment(A, Y, vertex_weights=w, eye_pivots=Pa, eye_sockets=eye_sockets,
                                   template_pivots=template_pivots, cut=cut)
    H = A - tr.translations[:, None]                                       # head frame
    R = ra.rotations
    T = np.einsum("nij,nj->ni", R, tr.translations)                        # T_t = R_t t_t
    pca = pca_reduce(H, variance, vertex_weights=pw)
    poses = Poses(R, T)
    world = poses.to_world(pca.reconstruction)
    if pca.n_components:
        idx = int(np.argmin(np.linalg.norm(pca.coefficients, axis=1)))
    else:
        idx = 0
    wp = None if tr.pivots is None else np.einsum("nij,kj->nki", R, tr.pivots) + T[:, None]
    return dict(rotations=R, translations=T, eye_pivots=tr.pivots, world_pivots=wp, stabilized=H,
                denoised=pca.reconstruction, meshes=world, pca=pca, template_index=idx,
                tukey_weights=tr.weights, rotation=ra, translation=tr)


def phase3(meshes: np.ndarray, edges: np.ndarray, template: np.ndarray, eye_pivots: np.ndarray | None = None,
           weights: np.ndarray | None = None, *, pca_weights: np.ndarray | None = None,
           eye_sockets: Sequence[np.ndarray] | None = None, template_pivots: np.ndarray | None = None,
           variance: float = PHASE3_VARIANCE, cut: float = TUKEY_CUT_M, rigid_cut: float | None = None,
           robust_rounds: int = 3, iterations: int = 30) -> Phase3Result:
    """Phase 3 of seed ch. 3 (3.3.3, via 3.5.1-3.5.3): pose, denoising, personalized template.

    meshes: (N >= 2, V, 3) per-frame reconstructions (template topology, metres, world);
    edges: (E, 2) vertex pairs or (F, 3) triangles (``load_template().faces``) of the
    template; template: (V, 3) its shape (the head frame); eye_pivots: (N, J, 3) per-frame
    world eye pivots (the phase-2 eyeball fits), or None; weights: (V,) >= 0, which vertices
    carry the rigid head pose (1 on skin, 0 on eyeballs, teeth and tongue: they do not move
    with the skull); pca_weights: (V,) the PCA's vertex weights (the mean flow confidence
    a_i of eq 3.3; default ``weights``); eye_sockets / template_pivots: the eq-3.5 socket
    terms (:func:`eye_translation_alignment`); variance: kept PCA variance (95 %); cut:
    Tukey cut (1 cm).

    Steps: rotations by :func:`vhr.recon.pca.rotation_alignment` on the edges whose both ends
    have weight > 0 (edge weight = the smaller end weight), iterated to convergence; the
    translations and one pivot pair for the whole sequence by
    :func:`eye_translation_alignment`; the head-frame meshes ``R_t^T X_t - t_t`` reduced by
    :func:`vhr.recon.pca.pca_reduce`; re-posed as ``R_t D_t + T_t`` with ``T_t = R_t t_t``.

    Every vertex is carried through (zero-weight ones too: PCA projects them onto the
    frame-space basis); rigid eyeballs are best re-placed by the caller from the pivots and
    the gaze (phase 5 smooths the gaze).

    rigid_cut: a vhr option, off (None) by default as in the seed: a Tukey cut (metres, e.g.
    0.003) on each vertex's RMS distance from the mean head-frame shape; rotation alignment
    is rerun ``robust_rounds`` times with the edges reweighted, so vertices that move far
    (jaw, lips) stop steering the skull's rotation.
    """
    out = _register_and_denoise(meshes, edges, template, eye_pivots, weights, pca_weights=pca_weights,
                                eye_sockets=eye_sockets, template_pivots=template_pivots, variance=variance,
                                cut=cut, rigid_cut=rigid_cut, robust_rounds=robust_rounds, iterations=iterations,
                                where="phase3()")
    return Phase3Result(**out)


def smooth_gaze(gaze: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaze smoothed over time by a Gaussian of ``sigma_frames`` (seed 3.3.5).

    gaze: (N, J, 2) yaw/pitch angles, filtered as they are, or (N, J, 3) directions, filtered
    and renormalised to unit length; ``scipy.ndimage.gaussian_filter1d`` along time with
    'nearest' ends; sigma 0 returns a copy.
    """
    where = "smooth_gaze()"
    g = np.asarray(gaze, dtype=np.float64)
    check(g.ndim == 3 and g.shape[2] in (2, 3) and g.shape[0] >= 1, where, "gaze",
          "an (N, J, 2) angle or (N, J, 3) direction array", g.shape)
    check(bool(np.isfinite(g).all()), where, "gaze", "finite", "NaN/Inf")
    check(np.isfinite(sigma_frames) and sigma_frames >= 0, where, "sigma_frames", ">= 0", sigma_frames)
    if g.shape[2] == 3:
        n = np.linalg.norm(g, axis=2)
        check(bool((n > 0).all()), where, "gaze", "non-zero direction vectors", "a zero vector")
        g = g / n[..., None]
    if sigma_frames == 0:
        return g.copy()
    s = gaussian_filter1d(g, float(sigma_frames), axis=0, mode="nearest")
    if g.shape[2] == 3:
        s = s / np.linalg.norm(s, axis=2, keepdims=True)
    return s


def phase5(meshes: np.ndarray, edges: np.ndarray, template: np.ndarray, gaze: np.ndarray | None = None,
           sigma_frames: float = 1.0, eye_pivots: np.ndarray | None = None, weights: np.ndarray | None = None, *,
           pca_weights: np.ndarray | None = None, eye_sockets: Sequence[np.ndarray] | None = None,
           template_pivots: np.ndarray | None = None, variance: float = PHASE5_VARIANCE,
           cut: float = TUKEY_CUT_M, rigid_cut: float | None = None, robust_rounds: int = 3,
           iterations: int = 30) -> Phase5Result:
    """Phase 5 of seed ch. 3 (3.3.5): final rigid registration, PCA at 99 %, smoothed gaze.

    meshes: (N >= 2, V, 3) the consistent meshes of phase 4 (world); template: (V, 3) the
    personalized template (e.g. :attr:`Phase3Result.personalized_template`), which fixes
    the head frame; gaze: (N, J, 2) angles or (N, J, 3) directions per frame, smoothed by
    :func:`smooth_gaze` with ``sigma_frames``; the other arguments as in :func:`phase3`.
    Registration and denoising are those of phase 3 with ``variance`` 0.99 ("this helps
    remove 'sizzling' noise produced by variations in the optical flow").
    """
    where = "phase5()"
    X = _meshes(meshes, where)
    sg = None
    if gaze is not None:
        g = np.asarray(gaze, dtype=np.float64)
        check(g.ndim == 3 and g.shape[0] == X.shape[0], where, "gaze", f"({X.shape[0]}, J, 2 or 3), one row per frame",
              g.shape)
        sg = smooth_gaze(g, sigma_frames)
    out = _register_and_denoise(X, edges, template, eye_pivots, weights, pca_weights=pca_weights,
                                eye_sockets=eye_sockets, template_pivots=template_pivots, variance=variance,
                                cut=cut, rigid_cut=rigid_cut, robust_rounds=robust_rounds, iterations=iterations,
                                where=where)
    return Phase5Result(**out, gaze=sg, gaze_sigma_frames=float(sigma_frames))


__all__ = ["EyeTranslationAlignment", "PHASE3_VARIANCE", "PHASE5_VARIANCE", "Phase3Result", "Phase5Result", "Poses",
           "TUKEY_CUT_M", "edges_from_faces", "eye_translation_alignment", "phase3", "phase5", "procrustes_baseline",
           "smooth_gaze"]
