"""Scores of a reconstructed sequence against exact ground truth (issue 16's evaluation).

All inputs are plain arrays in metres (poses ``world = R_t head + T_t``, as in
:mod:`vhr.recon.sequence_pose`); lengths come out in millimetres.

- :func:`pose_errors`: per-frame rotation error (degrees) and translation error (mm) after
  the unknown fixed head-frame transform is removed. An estimated head frame is only defined
  up to a fixed rigid transform of the true one (h_true = Q h_est + q), so the estimated
  poses are ``R_est ~ R_gt Q`` and ``T_est ~ R_gt q + T_gt``: Q (the chordal mean of
  ``R_gt^T R_est``) and q (linear least squares) are fitted over the whole sequence,
  then every frame is scored.
- :func:`mesh_rotation_error_deg`: the rotation error that the meshes themselves carry (each
  frame's best rigid fit to the true mesh in the true head frame, its fixed part removed),
  on given pose vertices: how far those vertices' rigid part is turned from the truth.
- :func:`pivot_drift_mm`: how far estimated world eye pivots wander in the true skull frame
  (RMS about their mean); :func:`pivot_errors_mm`: their distance to the true pivots.
- :func:`jitter_mm`: added temporal "sizzling" (seed 3.3.5): the mean over interior frames
  and vertices of ``|dd(X_est - X_gt)|``, the second difference in time of the error.
- :func:`correspondence_errors_mm` (per-frame median vertex-to-true-vertex distance) and
  :func:`drift_per_100` (least-squares slope of such a series, mm per 100 frames) and
  :func:`drift_stderr_per_100` (that slope's standard error).
- :func:`consistency_errors_mm`: the correspondence error less the part that one reference
  frame's own correspondence error explains: how far each vertex moves off the material
  point it sat on in that frame (the "one consistent topology" of seed 3.3.4-3.3.5).
- :class:`SequenceScore` and :func:`format_line`: the evaluation's last line.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vhr.errors import check
from vhr.recon.pca import RigidTransform, procrustes

MM = 1e3


def _rotations(R, where: str, param: str, n: int | None = None) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    check(R.ndim == 3 and R.shape[1:] == (3, 3) and len(R) >= 1, where, param, "an (N, 3, 3) array", R.shape)
    if n is not None:
        check(len(R) == n, where, param, f"{n} rotations, one per frame", len(R))
    check(bool(np.isfinite(R).all()), where, param, "finite", "NaN/Inf")
    orth = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()
    check(orth < 1e-6 and bool((np.linalg.det(R) > 0).all()), where, param, "proper rotation matrices",
          f"orthogonality error {orth:.2g}")
    return R


def _vectors(t, n: int, where: str, param: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    check(t.shape == (n, 3), where, param, f"({n}, 3), one per frame", t.shape)
    check(bool(np.isfinite(t).all()), where, param, "finite", "NaN/Inf")
    return t


def _sequences(est, gt, where: str, min_frames: int, ids=None) -> tuple[np.ndarray, np.ndarray]:
    E = np.asarray(est, dtype=np.float64)
    G = np.asarray(gt, dtype=np.float64)
    check(G.ndim == 3 and G.shape[2] == 3 and G.shape[0] >= min_frames, where, "gt",
          f"an (N >= {min_frames}, V, 3) array", G.shape)
    check(E.shape == G.shape, where, "est", f"the shape of gt {G.shape}", E.shape)
    check(bool(np.isfinite(E).all() and np.isfinite(G).all()), where, "est/gt", "finite", "NaN/Inf")
    if ids is not None:
        i = np.asarray(ids)
        if i.dtype == bool:
            check(i.shape == (G.shape[1],), where, "ids", f"a ({G.shape[1]},) mask or vertex ids", i.shape)
            i = np.flatnonzero(i)
        check(i.ndim == 1 and len(i) >= 1 and i.min() >= 0 and i.max() < G.shape[1], where, "ids",
              f">= 1 vertex ids in [0, {G.shape[1]})", i.shape)
        E, G = E[:, i], G[:, i]
    return E, G


# --------------------------------------------------------------------------- poses

@dataclass(frozen=True, eq=False)
class PoseErrors:
    """Result of :func:`pose_errors`.

    rotation_deg: (N,) per-frame rotation error; translation_mm: (N,) per-frame error of the
    head-frame origin; fixed: the removed transform (Q, q): ``h_true = Q h_est + q``.
    """

    rotation_deg: np.ndarray
    translation_mm: np.ndarray
    fixed: RigidTransform

    @property
    def mean_rotation_deg(self) -> float:
        return float(self.rotation_deg.mean())

    @property
    def mean_translation_mm(self) -> float:
        return float(self.translation_mm.mean())


def fixed_transform(rotations, translations, true_rotations, true_translations) -> RigidTransform:
    """The fixed head-frame transform (Q, q) best mapping true poses onto estimated ones.

    Minimises ``sum_t |R_est,t - R_gt,t Q|_F^2`` (Q: the closest rotation to the mean of
    ``R_gt,t^T R_est,t``), then ``sum_t |T_est,t - R_gt,t q - T_gt,t|^2`` (q: the mean of
    ``R_gt,t^T (T_est,t - T_gt,t)``). Shapes: (N, 3, 3), (N, 3), (N, 3, 3), (N, 3).
    """
    where = "fixed_transform()"
    Rg = _rotations(true_rotations, where, "true_rotations")
    n = len(Rg)
    Re = _rotations(rotations, where, "rotations", n)
    Te = _vectors(translations, n, where, "translations")
    Tg = _vectors(true_translations, n, where, "true_translations")
    Mq = np.einsum("nji,njk->ik", Rg, Re) / n
    U, _, Vt = np.linalg.svd(Mq)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    Q = U @ D @ Vt
    q = np.einsum("nji,nj->i", Rg, Te - Tg) / n
    return RigidTransform(Q, q)


def pose_errors(rotations, translations, true_rotations, true_translations) -> PoseErrors:
    """Per-frame rigid pose errors after the fixed head-frame transform is removed.

    rotation_deg[t] = angle of ``(R_gt,t Q)^T R_est,t``; translation_mm[t] =
    ``|T_est,t - R_gt,t q - T_gt,t|`` (the estimated head origin against its true place),
    with (Q, q) from :func:`fixed_transform`.
    """
    fx = fixed_transform(rotations, translations, true_rotations, true_translations)
    Re = np.asarray(rotations, np.float64)
    Rg = np.asarray(true_rotations, np.float64)
    D = np.einsum("ij,nkj,nkl->nil", fx.R.T, Rg, Re)                    # Q^T R_gt^T R_est
    rot = np.degrees(Rotation.from_matrix(D).magnitude())
    res = np.asarray(translations, np.float64) - np.einsum("nij,j->ni", Rg, fx.t) - np.asarray(true_translations)
    return PoseErrors(rot, np.linalg.norm(res, axis=1) * MM, fx)


def mesh_rotation_error_deg(meshes, true_meshes, true_rotations, true_translations, weights) -> np.ndarray:
    """(N,) degrees: the rotation error the meshes carry themselves, per frame.

    meshes, true_meshes: (N, V, 3) estimated and true vertices (world, same topology);
    true_rotations, true_translations: (N, 3, 3), (N, 3) the true poses; weights: (V,) >= 0,
    the vertices that carry the pose (e.g. an alignment's pose weights). Each frame's
    estimate and truth are taken into the true head frame, ``R_gt^T (X - T_gt)``, and the
    estimate's best weighted rigid fit to the truth (:func:`vhr.recon.pca.procrustes`) gives
    a rotation Q_t; the result is :func:`pose_errors` of the poses ``R_gt,t Q_t``, so the
    fixed part (how the estimate's frame sits on the truth's) is removed as it is for an
    alignment's poses. Exact meshes score 0. It is not a strict bound on an alignment: one
    that weights the vertices otherwise (a robust cut) reads another rigid part.
    """
    where = "mesh_rotation_error_deg()"
    X = np.asarray(meshes, np.float64)
    G = np.asarray(true_meshes, np.float64)
    check(X.ndim == 3 and X.shape[2] == 3 and X.shape == G.shape and len(X) >= 1, where, "meshes",
          f"an (N, V, 3) array like true_meshes {G.shape}", X.shape)
    Rg = _rotations(true_rotations, where, "true_rotations", len(X))
    Tg = _vectors(true_translations, len(X), where, "true_translations")
    w = np.asarray(weights, np.float64).reshape(-1)
    check(w.shape == (X.shape[1],) and bool((w >= 0).all()) and np.count_nonzero(w) >= 3, where, "weights",
          f"({X.shape[1]},) non-negative with >= 3 positive", w.shape)
    H = np.einsum("nji,nvj->nvi", Rg, X - Tg[:, None])
    Hg = np.einsum("nji,nvj->nvi", Rg, G - Tg[:, None])
    nz = w > 0
    Q = np.stack([procrustes(Hg[t, nz], H[t, nz], w[nz]).R for t in range(len(X))])   # H ~ Q Hg
    Re = np.einsum("nij,njk->nik", Rg, Q)
    return pose_errors(Re, Tg, Rg, Tg).rotation_deg


# --------------------------------------------------------------------------- eyes

def _world_pivots(p, where: str, param: str, n: int | None = None) -> np.ndarray:
    P = np.asarray(p, dtype=np.float64)
    check(P.ndim == 3 and P.shape[2] == 3 and P.shape[0] >= 1, where, param, "an (N, J, 3) array", P.shape)
    if n is not None:
        check(P.shape[0] == n, where, param, f"{n} frames", P.shape[0])
    check(bool(np.isfinite(P).all()), where, param, "finite", "NaN/Inf")
    return P


def pivot_drift_mm(world_pivots, true_rotations, true_translations) -> float:
    """Eye-pivot drift: RMS over frames (mean over eyes) of the estimated pivots' distance from
    their mean, both in the TRUE head frame (``R_gt^T (p - T_gt)``).

    world_pivots: (N, J, 3) estimated per-frame world pivots. A pivot that is fixed to the
    skull scores 0 whatever its (constant) offset; one that follows per-frame noise or a drift
    scores its spread. Independent of the estimate's own head frame.
    """
    where = "pivot_drift_mm()"
    Rg = _rotations(true_rotations, where, "true_rotations")
    P = _world_pivots(world_pivots, where, "world_pivots", len(Rg))
    Tg = _vectors(true_translations, len(Rg), where, "true_translations")
    H = np.einsum("nji,nkj->nki", Rg, P - Tg[:, None])
    d = np.linalg.norm(H - H.mean(0), axis=2)
    return float(np.sqrt((d ** 2).mean(0)).mean() * MM)


def pivot_errors_mm(world_pivots, true_world_pivots) -> np.ndarray:
    """(N,) per-frame distance between estimated and true world pivots, mean over eyes, mm."""
    where = "pivot_errors_mm()"
    G = _world_pivots(true_world_pivots, where, "true_world_pivots")
    P = _world_pivots(world_pivots, where, "world_pivots", len(G))
    check(P.shape == G.shape, where, "world_pivots", f"the shape of true_world_pivots {G.shape}", P.shape)
    return np.linalg.norm(P - G, axis=2).mean(1) * MM


# --------------------------------------------------------------------------- vertices

def jitter_mm(est, gt, ids=None) -> float:
    """Added temporal jitter ("sizzling"), mm: ``mean_{t, i} |dd E_t,i|`` with ``E = est - gt``
    and ``dd E_t = E_{t+1} - 2 E_t + E_{t-1}`` over the interior frames.

    est, gt: (N >= 3, V, 3) world vertex positions of the same topology; ids: optional vertex
    ids or (V,) mask. The second difference of the *error* is used, not ``|dd est| - |dd gt|``:
    the latter nearly cancels on frames where the head moves fast (the noise's component
    across the true acceleration averages out) and can go negative for over-smoothed
    estimates, while this one is 0 exactly when the error is constant or linear in time and
    grows with any frame-to-frame noise the reconstruction adds.
    """
    E, G = _sequences(est, gt, "jitter_mm()", 3, ids)
    err = E - G
    dd = err[2:] - 2.0 * err[1:-1] + err[:-2]
    return float(np.linalg.norm(dd, axis=2).mean() * MM)


def second_difference_mm(meshes, ids=None) -> float:
    """``mean_{t, i} |dd X_t,i|`` of one (N >= 3, V, 3) sequence, mm (for reference plots)."""
    X = np.asarray(meshes, dtype=np.float64)
    X, _ = _sequences(X, X, "second_difference_mm()", 3, ids)
    dd = X[2:] - 2.0 * X[1:-1] + X[:-2]
    return float(np.linalg.norm(dd, axis=2).mean() * MM)


def correspondence_errors_mm(est, gt, ids=None) -> np.ndarray:
    """(N,) per-frame median distance between each estimated vertex and its true position, mm.

    est, gt: (N, V, 3) in the same topology (the template's vertex order is the
    correspondence); ids: optional vertex ids or (V,) mask (e.g. the visible face).
    """
    E, G = _sequences(est, gt, "correspondence_errors_mm()", 1, ids)
    return np.median(np.linalg.norm(E - G, axis=2), axis=1) * MM


def consistency_errors_mm(est, gt, faces, ref: int, ids=None) -> np.ndarray:
    """(N,) per-frame median distance, mm, between each estimated vertex and the true
    position of the material point it sat on in frame ``ref``.

    est, gt: (N, V, 3) in the same topology; faces: (F, 3) the true surface's triangles (the
    template's skin); ref: the reference frame (e.g. the personalized template's); ids:
    optional vertex ids or (V,) mask. Each estimated vertex of frame ``ref`` is put on the
    closest point of the true surface of that frame (:func:`vhr.mesh.closest_surface_points`),
    kept as barycentric coordinates of its triangle, and followed through every frame on
    the true surface. Where :func:`correspondence_errors_mm` scores vertex i against true
    vertex i, this scores it against where it was: a fixed sliding of the whole estimate
    (the reference frame's own correspondence error, which every frame inherits from a
    personalized template) does not count, motion off that point does; at ``ref`` it is the
    distance to the true surface.
    """
    from vhr.mesh import closest_surface_points

    where = "consistency_errors_mm()"
    E, G = _sequences(est, gt, where, 1, None)
    check(isinstance(ref, (int, np.integer)) and 0 <= ref < len(G), where, "ref", f"a frame index in [0, {len(G)})",
          ref)
    F = np.asarray(faces, np.int64)
    check(F.ndim == 2 and F.shape[1] == 3 and len(F) >= 1 and F.min() >= 0 and F.max() < G.shape[1], where, "faces",
          f"an (F >= 1, 3) array of vertex ids in [0, {G.shape[1]})", F.shape)
    i = np.arange(G.shape[1]) if ids is None else np.asarray(ids)
    if i.dtype == bool:
        i = np.flatnonzero(i)
    _, Ei = _sequences(E, E, where, 1, i)      # checks the ids
    _, tri, bary = closest_surface_points(Ei[ref], G[ref], F)
    P = np.einsum("ntkc,tk->ntc", G[:, F[tri]], bary)               # (N, n, 3) the points, followed
    return np.median(np.linalg.norm(Ei - P, axis=2), axis=1) * MM


def drift_per_100(series, frames=None) -> float:
    """Least-squares slope of a per-frame series, in its units per 100 frames.

    series: (N >= 2,) e.g. :func:`correspondence_errors_mm`; frames: (N,) frame indices
    (default 0..N-1). A series ``a + b t`` gives exactly ``100 b``.
    """
    where = "drift_per_100()"
    y = np.asarray(series, dtype=np.float64).reshape(-1)
    check(len(y) >= 2, where, "series", "at least 2 frames", len(y))
    check(bool(np.isfinite(y).all()), where, "series", "finite", "NaN/Inf")
    x = np.arange(len(y), dtype=np.float64) if frames is None else np.asarray(frames, dtype=np.float64).reshape(-1)
    check(x.shape == y.shape and bool(np.isfinite(x).all()), where, "frames", f"({len(y)},) finite indices", x.shape)
    xc = x - x.mean()
    den = float(xc @ xc)
    check(den > 0, where, "frames", "at least two distinct frames", "all equal")
    return float(100.0 * (xc @ (y - y.mean())) / den)


def drift_stderr_per_100(series, frames=None) -> float:
    """Standard error of :func:`drift_per_100`'s slope (ordinary least squares, the residuals'
    variance over N - 2 degrees of freedom), in the series' units per 100 frames: how finely
    the frames resolve a drift (a per-frame error that varies with the expression gives a
    slope of this order without any drift). NaN for fewer than 3 frames."""
    y = np.asarray(series, dtype=np.float64).reshape(-1)
    x = np.arange(len(y), dtype=np.float64) if frames is None else np.asarray(frames, dtype=np.float64).reshape(-1)
    b = drift_per_100(y, x) / 100.0
    if len(y) < 3:
        return float("nan")
    xc = x - x.mean()
    r = (y - y.mean()) - b * xc
    return float(100.0 * np.sqrt((r @ r) / (len(y) - 2) / float(xc @ xc)))


# --------------------------------------------------------------------------- summary

LINE_KEYS = ("rot_err_deg", "rot_err_procrustes_deg", "trans_err_mm", "jitter_mm", "jitter_phase2_mm",
             "corr_err_mm", "drift_mm_per_100", "drift_tracking_mm_per_100", "seconds_per_frame")


@dataclass(frozen=True)
class SequenceScore:
    """One sequence's scores (the method's final phase, then the baselines').

    rot_err_deg / trans_err_mm: mean per-frame pose errors (:func:`pose_errors`);
    rot_err_procrustes_deg: the same for :func:`vhr.recon.sequence_pose.procrustes_baseline`;
    jitter_mm / jitter_phase2_mm: :func:`jitter_mm` of the final and of the per-frame (phase 2)
    meshes; corr_err_mm: median of :func:`correspondence_errors_mm`;
    drift_mm_per_100 / drift_tracking_mm_per_100: :func:`drift_per_100` of the method's and of
    the sequential-tracking baseline's correspondence series; seconds_per_frame: one worker's seconds per frame;
    pivot_drift_mm: :func:`pivot_drift_mm` (not on the line; NaN when not measured).
    """

    rot_err_deg: float
    rot_err_procrustes_deg: float
    trans_err_mm: float
    jitter_mm: float
    jitter_phase2_mm: float
    corr_err_mm: float
    drift_mm_per_100: float
    drift_tracking_mm_per_100: float
    seconds_per_frame: float
    pivot_drift_mm: float = float("nan")

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}

    def line(self) -> str:
        return format_line(self)


def format_line(score: SequenceScore) -> str:
    """``rot_err_deg=<x> rot_err_procrustes_deg=<p> trans_err_mm=<y> jitter_mm=<z>
    jitter_phase2_mm=<j> corr_err_mm=<w> drift_mm_per_100=<v> drift_tracking_mm_per_100=<d>
    seconds_per_frame=<s>`` on one line, each number ``%.4g`` (nan where not measured)."""
    check(isinstance(score, SequenceScore), "format_line()", "score", "a SequenceScore", type(score).__name__)
    return " ".join(f"{k}={float(getattr(score, k)):.4g}" for k in LINE_KEYS)


__all__ = ["LINE_KEYS", "PoseErrors", "SequenceScore", "consistency_errors_mm", "correspondence_errors_mm", "drift_per_100", "mesh_rotation_error_deg",
           "drift_stderr_per_100", "fixed_transform", "format_line", "jitter_mm", "pivot_drift_mm", "pivot_errors_mm", "pose_errors", "second_difference_mm"]
