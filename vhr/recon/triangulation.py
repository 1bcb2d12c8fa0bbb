"""Triangulation (seed 3.4.2 eq 3.1/3.2; 3.3.1 landmark triangulation with outlier rejection).

- :func:`intersect_rays`: the closed-form minimiser of ``sum_r w_r |D_r (x - c_r)|^2`` with
  ``D_r = I - d_r d_r^T`` (eq 3.1), batched over points.
- :func:`triangulate_cues`: eq 3.2, stereo cues weighted ``gamma s^2`` and reference cues
  ``(1 - gamma) r s``, both rays of every cue pair, one solve per vertex; it also returns the
  summed cue weight that eq 3.3 scales by sigma into the constraint strength a_i.
- :func:`triangulate_dlt`, :func:`triangulate_robust`: linear (DLT) multi-view
  triangulation and a RANSAC over view pairs with reprojection-error inliers, for the dlib
  landmarks of 3.3.1 (hand-written: OpenCV's ``triangulatePoints`` takes two views only).

Pixels are OpenCV continuous coordinates of distortion-free images (renders are
distortion-free; undistort real photos with ``cv2.undistortPoints`` first).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Sequence

import numpy as np

from vhr.errors import check
from vhr.stage.camera import Camera


@dataclass(frozen=True, eq=False)
class RayIntersection:
    """Result of :func:`intersect_rays`.

    points: (N, 3) least-squares intersections (NaN where ``valid`` is False);
    weight: (N,) summed ray weight per point; valid: (N,) bool, False where the weighted
    rays do not determine a point (total weight 0 or all rays parallel);
    cond: (N,) condition number of the 3x3 normal matrix.
    """

    points: np.ndarray
    weight: np.ndarray
    valid: np.ndarray
    cond: np.ndarray


def intersect_rays(origins: np.ndarray, directions: np.ndarray, weights: np.ndarray | None = None, *,
                   max_cond: float = 1e8) -> RayIntersection:
    """Weighted least-squares intersection of rays, in closed form (seed eq 3.1).

    origins, directions: (N, R, 3) (R rays per point; directions need not be unit length);
    weights: (N, R) >= 0 (default 1). Solves ``(sum_r w_r D_r) x = sum_r w_r D_r c_r`` per
    point with ``D_r = I - d_r d_r^T``.
    """
    where = "intersect_rays()"
    org = np.asarray(origins, dtype=np.float64)
    Dd = np.asarray(directions, dtype=np.float64)
    check(org.ndim == 3 and org.shape[2] == 3, where, "origins", "an (N, R, 3) array", org.shape)
    check(Dd.shape == org.shape, where, "directions", f"the shape of origins {org.shape}", Dd.shape)
    W = np.ones(org.shape[:2]) if weights is None else np.asarray(weights, dtype=np.float64)
    check(W.shape == org.shape[:2], where, "weights", f"shape {org.shape[:2]}", W.shape)
    check(bool((W >= 0).all()) and bool(np.isfinite(W).all()), where, "weights", "finite and >= 0", "negative or NaN")
    n = np.linalg.norm(Dd, axis=2, keepdims=True)
    check(bool((n > 0).all()), where, "directions", "non-zero vectors", "a zero direction")
    d = Dd / n
    P = np.eye(3) - d[..., :, None] * d[..., None, :]            # (N, R, 3, 3)
    A = np.einsum("nr,nrij->nij", W, P)
    b = np.einsum("nr,nrij,nrj->ni", W, P, org)
    wsum = W.sum(1)
    ev = np.linalg.eigvalsh(A)
    cond = np.where(ev[:, 0] > 0, ev[:, 2] / np.maximum(ev[:, 0], 1e-300), np.inf)
    valid = (wsum > 0) & (cond < max_cond)
    X = np.full((len(org), 3), np.nan)
    if valid.any():
        X[valid] = np.linalg.solve(A[valid], b[valid][..., None])[..., 0]
    return RayIntersection(X, wsum, valid, cond)


@dataclass(frozen=True, eq=False)
class CuePair:
    """One flow-derived pixel pair for eq 3.2: view k at ``p_k``, view l at ``p_l``.

    k, l: indices into the camera list; p_k, p_l: (N, 2) pixels for the N vertices;
    weight: (N,) the cue's confidence before the gamma split: ``s_k^l(p_k)`` for a stereo
    cue (squared inside :func:`triangulate_cues`), ``r_j^k(q_j) s_k^l(G_j^k(q_j))`` for a
    reference cue. Zero weight drops a vertex's cue (not visible, skipped flow).
    """

    k: int
    l: int  # noqa: E741 - the seed's view index
    p_k: np.ndarray
    p_l: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True, eq=False)
class CueTriangulation:
    """Result of :func:`triangulate_cues`.

    points: (N, 3) updated vertex estimates x-hat_i (NaN where not ``valid``);
    weight: (N,) ``gamma sum s^2 + (1 - gamma) sum r s``, the bracket of a_i in eq 3.3;
    valid: (N,) bool.
    """

    points: np.ndarray
    weight: np.ndarray
    valid: np.ndarray


def triangulate_cues(cameras: Sequence[Camera], stereo: Sequence[CuePair], reference: Sequence[CuePair],
                     gamma: float, *, max_cond: float = 1e8) -> CueTriangulation:
    """Eq 3.2: one weighted triangulation of all stereo and reference cues per vertex.

    Each cue pair contributes the rays through ``p_k`` (camera k) and ``p_l`` (camera l),
    both with the weight ``gamma * s^2`` (stereo) or ``(1 - gamma) * r s`` (reference).
    gamma goes from 0 (first iteration: trust the reference) to 1 (last: trust stereo).
    """
    where = "triangulate_cues()"
    check(0.0 <= gamma <= 1.0, where, "gamma", "in [0, 1]", gamma)
    check(len(stereo) + len(reference) >= 1, where, "stereo/reference", "at least one cue pair", 0)
    cues = [(c, gamma * np.asarray(c.weight, dtype=np.float64) ** 2) for c in stereo]
    cues += [(c, (1.0 - gamma) * np.asarray(c.weight, dtype=np.float64)) for c in reference]
    N = None
    orgs, D, W = [], [], []
    for c, w in cues:
        for idx, p in ((c.k, c.p_k), (c.l, c.p_l)):
            check(0 <= idx < len(cameras), where, "k/l", f"camera indices in [0, {len(cameras)})", idx)
            p = np.asarray(p, dtype=np.float64)
            check(p.ndim == 2 and p.shape[1] == 2, where, "p_k/p_l", "(N, 2) pixel arrays", p.shape)
            N = len(p) if N is None else N
            check(len(p) == N and w.shape == (N,), where, "weight", f"({N},) per cue like the pixels", w.shape)
            bad = ~np.isfinite(p).all(1)
            o, d = cameras[idx].rays(np.where(bad[:, None], 0.0, p))
            orgs.append(o)
            D.append(d)
            W.append(np.where(bad, 0.0, w))
    res = intersect_rays(np.stack(orgs, 1), np.stack(D, 1), np.stack(W, 1), max_cond=max_cond)
    # the bracket of a_i counts each cue once (its two rays share the weight)
    return CueTriangulation(res.points, res.weight / 2.0, res.valid)


def gamma_schedule(iterations: int = 5) -> np.ndarray:
    """(iterations,) gamma of eq 3.2 per flow-update iteration: 0 (reference) to 1 (stereo).

    The seed runs 5 iterations and recomputes the flows after the second (3.4.2).
    """
    check(int(iterations) >= 1, "gamma_schedule()", "iterations", ">= 1", iterations)
    return np.linspace(0.0, 1.0, int(iterations)) if int(iterations) > 1 else np.ones(1)


def projection_matrix(cam: Camera) -> np.ndarray:
    """(3, 4) ``K [R | t]``."""
    return cam.K @ np.c_[cam.R, cam.t]


def triangulate_dlt(cameras: Sequence[Camera], pixels: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Linear (DLT) triangulation of N points seen in V views.

    pixels: (V, N, 2); mask: (V, N) bool of the observations to use (default all finite).
    Returns (N, 3); NaN for points seen in fewer than two views. Rows of the DLT system are
    normalised by the focal length so views weigh alike.
    """
    where = "triangulate_dlt()"
    x = np.asarray(pixels, dtype=np.float64)
    check(x.ndim == 3 and x.shape[0] == len(cameras) and x.shape[2] == 2, where, "pixels",
          f"a ({len(cameras)}, N, 2) array", x.shape)
    m = np.isfinite(x).all(2) if mask is None else (np.asarray(mask, dtype=bool) & np.isfinite(x).all(2))
    check(m.shape == x.shape[:2], where, "mask", f"shape {x.shape[:2]}", m.shape)
    V, N, _ = x.shape
    P = np.stack([projection_matrix(c) / c.K[0, 0] for c in cameras])   # (V, 3, 4)
    xs = np.where(m[..., None], x, 0.0)
    rows1 = xs[..., 0, None] * P[:, None, 2] - P[:, None, 0]            # (V, N, 4)
    rows2 = xs[..., 1, None] * P[:, None, 2] - P[:, None, 1]
    A = np.concatenate([rows1, rows2], 0) * np.concatenate([m, m], 0)[..., None]   # (2V, N, 4)
    A = np.transpose(A, (1, 0, 2))                                     # (N, 2V, 4)
    _, _, Vt = np.linalg.svd(A)
    Xh = Vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):    # w = 0 (a point at infinity): NaN below
        out = Xh[:, :3] / Xh[:, 3:4]
    out[(m.sum(0) < 2) | (np.abs(Xh[:, 3]) < 1e-14)] = np.nan
    return out


def reprojection_errors(cameras: Sequence[Camera], points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(V, N) pixel distance between each view's projection of ``points`` (N, 3) and ``pixels``."""
    x = np.asarray(pixels, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    err = np.full(x.shape[:2], np.inf)
    ok = np.isfinite(pts).all(1)
    for v, cam in enumerate(cameras):
        if ok.any():
            proj = cam.project(pts[ok])
            front = cam.depth(pts[ok]) > 0
            e = np.linalg.norm(proj - x[v, ok], axis=1)
            err[v, ok] = np.where(front & np.isfinite(e), e, np.inf)
    return err


@dataclass(frozen=True, eq=False)
class RobustTriangulation:
    """Result of :func:`triangulate_robust`.

    points: (N, 3), NaN where fewer than ``min_inliers`` views agree;
    inliers: (V, N) bool; errors: (V, N) reprojection errors (pixels) of the final points.
    """

    points: np.ndarray
    inliers: np.ndarray
    errors: np.ndarray


def triangulate_robust(cameras: Sequence[Camera], pixels: np.ndarray, *, threshold_px: float = 4.0,
                       min_inliers: int = 2) -> RobustTriangulation:
    """Multi-view triangulation with outlier rejection (seed 3.3.1, noisy dlib landmarks).

    pixels: (V, N, 2), NaN for missing detections. For every point, every pair of views is
    triangulated (DLT); the hypothesis with the most views within ``threshold_px`` (ties:
    the smallest summed inlier error) wins, and its inliers are re-triangulated together
    (exhaustive over pairs: 66 pairs for 12 views, cheaper and deterministic next to RANSAC).
    """
    where = "triangulate_robust()"
    check(threshold_px > 0, where, "threshold_px", "> 0", threshold_px)
    check(int(min_inliers) >= 2, where, "min_inliers", ">= 2", min_inliers)
    x = np.asarray(pixels, dtype=np.float64)
    check(x.ndim == 3 and x.shape[0] == len(cameras) and x.shape[2] == 2 and len(cameras) >= 2, where,
          "pixels", f"a ({len(cameras)}, N, 2) array with >= 2 views", x.shape)
    V, N, _ = x.shape
    seen = np.isfinite(x).all(2)
    best_count = np.zeros(N, dtype=np.int64)
    best_cost = np.full(N, np.inf)
    best_in = np.zeros((V, N), dtype=bool)
    for a, b in combinations(range(V), 2):
        pair = np.zeros((V, N), dtype=bool)
        pair[[a, b]] = seen[[a, b]]
        X = triangulate_dlt(cameras, x, pair)
        err = reprojection_errors(cameras, X, x)
        inl = (err < threshold_px) & seen
        count = inl.sum(0)
        cost = np.where(inl, err, 0.0).sum(0)
        better = (count > best_count) | ((count == best_count) & (cost < best_cost) & (count > 0))
        best_count = np.where(better, count, best_count)
        best_cost = np.where(better, cost, best_cost)
        best_in[:, better] = inl[:, better]
    X = triangulate_dlt(cameras, x, best_in)
    X[best_count < int(min_inliers)] = np.nan
    err = reprojection_errors(cameras, X, x)
    final_in = best_in & (err < threshold_px)
    return RobustTriangulation(X, final_in, err)
