"""Optical-flow confidences (seed 3.4.2): the factors of s_k^l and r_j^k in eq 3.2.

- :func:`matching_confidence`: the flow's matching term. OpenCV's DIS and DeepFlow return
  no confidence, so vhr scores the match itself: the zero-normalised cross-correlation of
  Gaussian windows of the source image and the flow-warped target (robust to the exposure
  differences between views), clipped to [0, 1].
- :func:`round_trip_confidence`: ``exp(-kappa |p - F_l^k(F_k^l(p))|^2)``, kappa = 20.
- :func:`ray_distance`, :func:`epipolar_confidence`: ``exp(-lambda dl^2)``, lambda = 500,
  with dl the closest distance between the two viewing rays, measured in ``unit_m`` metres
  (default centimetres, see :data:`vhr.recon.SEED_LENGTH_UNIT_M`).
- :func:`visibility_from_depth`, :func:`facing_factor`: z-buffer visibility and the
  ``(n_i . d_k)^2`` softening (0 for back-facing or hidden vertices).
- :func:`relative_head_rotation_deg`, :func:`should_flow`: skip a pair of views when the
  closest rigid transform between the head estimates in the two cameras rotates more than
  20 degrees.

Flow fields follow OpenCV: ``flow[v, u] = (du, dv)`` maps pixel (u, v) of the first image
to (u + du, v + dv) in the second.
"""

from __future__ import annotations

import cv2
import numpy as np

from vhr.errors import check
from vhr.recon import SEED_LENGTH_UNIT_M
from vhr.recon.pca import procrustes
from vhr.stage.camera import Camera

KAPPA = 20.0          #: round-trip strictness (seed 3.4.2)
LAMBDA = 500.0        #: epipolar strictness (seed 3.4.2), per unit_m^2
MAX_PAIR_ROTATION_DEG = 20.0  #: pairs rotating more than this are not flowed (3.4.2)


def _flow(flow: np.ndarray, where: str, param: str) -> np.ndarray:
    f = np.asarray(flow, dtype=np.float32)
    check(f.ndim == 3 and f.shape[2] == 2, where, param, "an (H, W, 2) flow field", f.shape)
    return f


def sample_field(field: np.ndarray, points: np.ndarray, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """Bilinear lookup (float32) of an (H, W, C) field at (N, 2) continuous pixel coordinates -> (N, C).

    Uses ``cv2.remap`` with the points as a map of rows of at most 4096 (pixel centres at
    integers, OpenCV; remap's maps must be under 32767 a side). Kept rather than
    :func:`vhr.io.images.sample_bilinear` (exact float64 weights): remap works in float32 with
    sub-pixel weights quantized to 1/32, the same lookup as the flows' own warps
    (:func:`vhr.recon.warp.warp_image`, :func:`round_trip_error`); switching changes every
    confidence and cue position and with them the reconstruction's scores.
    """
    f = np.asarray(field, dtype=np.float32)
    squeeze = f.ndim == 2
    if squeeze:
        f = f[..., None]
    p = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    n = len(p)
    if n == 0:
        return np.zeros((0,) if squeeze else (0, f.shape[2]), np.float32)
    w = min(n, 4096)
    rows = -(-n // w)
    q = np.zeros((rows * w, 2), np.float32)
    q[:n] = p
    q = q.reshape(rows, w, 2)
    out = cv2.remap(f, q[..., 0].copy(), q[..., 1].copy(), cv2.INTER_LINEAR, borderMode=border)
    out = out.reshape(rows * w, -1)[:n]
    return out[:, 0] if squeeze else out


def round_trip_error(flow_kl: np.ndarray, flow_lk: np.ndarray,
                     window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(H, W) pixel distance ``|p - F_l^k(F_k^l(p))|`` for every pixel p of view k.

    window: (y0, y1, x0, x1), only the pixels p of that part of view k (inf elsewhere)."""
    where = "round_trip_error()"
    fk = _flow(flow_kl, where, "flow_kl")
    fl = _flow(flow_lk, where, "flow_lk")
    H, W = fk.shape[:2]
    y0, y1, x0, x1 = (0, H, 0, W) if window is None else (int(v) for v in window)
    u, v = np.meshgrid(np.arange(x0, x1, dtype=np.float32), np.arange(y0, y1, dtype=np.float32))
    f = fk[y0:y1, x0:x1]
    mx, my = u + f[..., 0], v + f[..., 1]
    back = cv2.remap(fl, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    err = np.hypot(mx + back[..., 0] - u, my + back[..., 1] - v)
    if window is None:
        return err
    out = np.full((H, W), np.inf, err.dtype)
    out[y0:y1, x0:x1] = err
    return out


def round_trip_confidence(flow_kl: np.ndarray, flow_lk: np.ndarray, kappa: float = KAPPA, *,
                          unit_px: float = 1.0, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(H, W) ``exp(-kappa |p - F_l^k(F_k^l(p))|^2)`` (seed 3.4.2, kappa = 20).

    The distance is measured in units of ``unit_px`` pixels. The seed says "normalised image
    coordinates" without the normalisation; in [0, 1] image coordinates kappa = 20 would
    keep weight e^-1 for a round trip of a fifth of the image, so vhr measures in pixels of
    the flowed images by default (weight 1/e at 0.22 px, 2e-9 at 1 px). window: (y0, y1, x0,
    x1), only that part of view k (0 elsewhere; the same values inside).
    """
    check(kappa >= 0, "round_trip_confidence()", "kappa", ">= 0", kappa)
    check(unit_px > 0, "round_trip_confidence()", "unit_px", "> 0", unit_px)
    e = round_trip_error(flow_kl, flow_lk, window) / unit_px
    c = np.exp(-kappa * e * e).astype(np.float32)
    return c if window is None else np.where(np.isfinite(e), c, np.float32(0.0))


def ray_distance(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """(N,) closest distance between the rays ``o1 + s d1`` and ``o2 + t d2`` with s, t >= 0.

    (N, 3) inputs; directions need not be unit length. Parallel rays use the distance of
    the first origin's projection; parameters behind an origin are clamped to 0.
    """
    o1, d1, o2, d2 = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (o1, d1, o2, d2))
    d1 = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = d2 / np.linalg.norm(d2, axis=1, keepdims=True)
    w = o1 - o2
    b = (d1 * d2).sum(1)
    dd = (d1 * w).sum(1)
    e = (d2 * w).sum(1)
    den = 1.0 - b * b
    par = den < 1e-12
    s = np.where(par, 0.0, (b * e - dd) / np.where(par, 1.0, den))
    t = np.where(par, e, (e - b * dd) / np.where(par, 1.0, den))
    # clamp to the rays: fix one parameter at 0 and re-optimise the other
    s = np.maximum(s, 0.0)
    t = np.maximum((d2 * (o1 + s[:, None] * d1 - o2)).sum(1), 0.0)
    s = np.maximum((d1 * (o2 + t[:, None] * d2 - o1)).sum(1), 0.0)
    return np.linalg.norm(o1 + s[:, None] * d1 - o2 - t[:, None] * d2, axis=1)


def epipolar_distance(cam_k: Camera, cam_l: Camera, p_k: np.ndarray, p_l: np.ndarray) -> np.ndarray:
    """(N,) ``dl(c_k, d_k(p_k), c_l, d_l(p_l))`` in metres: how far the two viewing rays miss."""
    o1, d1 = cam_k.rays(p_k)
    o2, d2 = cam_l.rays(p_l)
    return ray_distance(o1, d1, o2, d2)


def epipolar_confidence(distance_m: np.ndarray, lam: float = LAMBDA, *,
                        unit_m: float = SEED_LENGTH_UNIT_M) -> np.ndarray:
    """``exp(-lambda (d / unit_m)^2)`` for ray distances d in metres (seed 3.4.2, lambda = 500).

    With the default unit (cm) the factor is 1/e at 0.45 mm and 0.007 at 1 mm.
    """
    check(lam >= 0, "epipolar_confidence()", "lam", ">= 0", lam)
    check(unit_m > 0, "epipolar_confidence()", "unit_m", "> 0 (metres)", unit_m)
    d = np.asarray(distance_m, dtype=np.float64) / unit_m
    return np.exp(-lam * d * d)


def visibility_from_depth(cam: Camera, points: np.ndarray, depth: np.ndarray, *,
                          tol_m: float = 1e-3) -> np.ndarray:
    """(N,) bool: in front of ``cam``, inside its image, and not behind the z-buffer.

    depth: (H, W) camera-space z of the nearest surface per pixel (the renderer's z-buffer,
    inf where empty); a point is visible when its z is within ``tol_m`` of the buffer at its
    nearest pixel. The z-buffer is :func:`vhr.recon.correspond.rasterize`'s, which the warp
    fields need anyway; Mitsuba ray casts (:func:`vhr.render.texture.visible`) test the
    segment to the camera instead of the nearest pixel's depth and decide silhouette
    vertices differently, which would change the cues' weights.
    """
    D = np.asarray(depth, dtype=np.float64)
    check(D.shape == (cam.height, cam.width), "visibility_from_depth()", "depth",
          f"an ({cam.height}, {cam.width}) z-buffer", D.shape)
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = cam.depth(X)
    p = cam.project(X)
    u = np.rint(p[:, 0]).astype(np.int64)
    v = np.rint(p[:, 1]).astype(np.int64)
    inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    vis = np.zeros(len(X), dtype=bool)
    vis[inside] = z[inside] <= D[v[inside], u[inside]] + tol_m
    return vis


def facing_factor(cam: Camera, points: np.ndarray, normals: np.ndarray,
                  visible: np.ndarray | None = None) -> np.ndarray:
    """(N,) ``(n_i . d_k)^2`` for front-facing visible vertices, 0 otherwise (seed 3.4.2).

    d_k is the unit viewing direction from the camera centre to the vertex; a vertex faces
    the camera when ``n . d < 0`` (back-face culling).
    """
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    check(n.shape == X.shape, "facing_factor()", "normals", f"shape {X.shape}", n.shape)
    d = X - cam.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    c = (n * d).sum(1)
    f = np.where(c < 0, c * c, 0.0)
    if visible is not None:
        f = np.where(np.asarray(visible, dtype=bool).reshape(-1), f, 0.0)
    return f


def _gray(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, dtype=np.float32)
    return a.mean(2) if a.ndim == 3 else a


def matching_confidence(image_k: np.ndarray, image_l: np.ndarray, flow_kl: np.ndarray, *,
                        sigma_px: float = 2.0, eps: float = 1e-4, origin: tuple[int, int] = (0, 0),
                        image_var: float | None = None) -> np.ndarray:
    """(H, W) flow matching confidence in [0, 1]: local ZNCC of ``I_k`` and ``I_l(p + F(p))``.

    Gaussian windows of standard deviation ``sigma_px``; textureless windows (variance
    below ``eps`` times the image variance) get confidence 0 (their match is arbitrary).

    origin: (x0, y0) when image_k and flow_kl are a window of view k whose pixel (0, 0) is
    pixel (x0, y0) of the view; image_var: then the whole view's variance (default: image_k's).
    More than 4 sigma from the window's inner edges the values are the whole view's.
    """
    where = "matching_confidence()"
    a = _gray(image_k)
    b = _gray(image_l)
    f = _flow(flow_kl, where, "flow_kl")
    check(a.shape == f.shape[:2], where, "flow_kl", f"the size of image_k {a.shape}", f.shape[:2])
    check(sigma_px > 0, where, "sigma_px", "> 0", sigma_px)
    H, W = a.shape
    x0, y0 = (int(o) for o in origin)
    u, v = np.meshgrid(np.arange(x0, x0 + W, dtype=np.float32), np.arange(y0, y0 + H, dtype=np.float32))
    bw = cv2.remap(b, u + f[..., 0], v + f[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def g(x):
        return cv2.GaussianBlur(x, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)

    ma, mb = g(a), g(bw)
    va = g(a * a) - ma * ma
    vb = g(bw * bw) - mb * mb
    cab = g(a * bw) - ma * mb
    floor = eps * max(float(a.var()) if image_var is None else float(image_var), 1e-12)
    ok = (va > floor) & (vb > floor)
    ncc = np.where(ok, cab / np.sqrt(np.maximum(va * vb, 1e-30)), 0.0)
    return np.clip(ncc, 0.0, 1.0).astype(np.float32)


def relative_head_rotation_deg(head_in_k: np.ndarray, head_in_l: np.ndarray) -> float:
    """Rotation angle (degrees) of the closest rigid transform between two head estimates.

    head_in_k, head_in_l: (N, 3) the same vertices expressed in the camera coordinates of
    the two views (``cam.world_to_camera(mesh)``; for a reference cue, the reference mesh
    in view j's camera and the current estimate in view k's).
    """
    return procrustes(head_in_k, head_in_l).angle_deg


def should_flow(head_in_k: np.ndarray, head_in_l: np.ndarray,
                max_deg: float = MAX_PAIR_ROTATION_DEG) -> bool:
    """False when the relative head rotation between the views exceeds ``max_deg`` (20)."""
    check(max_deg >= 0, "should_flow()", "max_deg", ">= 0", max_deg)
    return relative_head_rotation_deg(head_in_k, head_in_l) <= max_deg


def stereo_confidence(cam_k: Camera, cam_l: Camera, p_k: np.ndarray, flow_kl: np.ndarray,
                      flow_lk: np.ndarray, *, matching: np.ndarray | None = None,
                      facing_k: np.ndarray | None = None, facing_l: np.ndarray | None = None,
                      kappa: float = KAPPA, lam: float = LAMBDA, unit_px: float = 1.0,
                      unit_m: float = SEED_LENGTH_UNIT_M) -> tuple[np.ndarray, np.ndarray]:
    """s_k^l at the vertices' pixels p_k (N, 2): the product of the 3.4.2 factors.

    Returns (p_l (N, 2), s (N,)): p_l = F_k^l(p_k); s = matching * round trip * epipolar *
    facing_k * facing_l, where matching is an (H, W) map (e.g. :func:`matching_confidence`)
    and facing_* are (N,) factors from :func:`facing_factor` (1 when omitted).
    """
    def epipolar(p_k, p_l):
        return epipolar_confidence(epipolar_distance(cam_k, cam_l, p_k, p_l), lam, unit_m=unit_m)

    return _cue_confidence(p_k, flow_kl, flow_lk, kappa, unit_px, epipolar, matching, (facing_k, facing_l))


def reference_confidence(q_j: np.ndarray, flow_jk: np.ndarray, flow_kj: np.ndarray, *,
                         matching: np.ndarray | None = None, facing_j: np.ndarray | None = None,
                         facing_k: np.ndarray | None = None, kappa: float = KAPPA,
                         unit_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """r_j^k at the reference vertices' pixels q_j (N, 2) in view j of Y (seed 3.4.2).

    Returns (p_k (N, 2), r (N,)): p_k = G_j^k(q_j); r = matching * round trip of G both ways
    * facing_j (view j of Y) * facing_k (view k of X). No epipolar factor: the two images
    show different poses or subjects.
    """
    return _cue_confidence(q_j, flow_jk, flow_kj, kappa, unit_px, None, matching, (facing_j, facing_k))


def _cue_confidence(p, flow_ab, flow_ba, kappa, unit_px, extra, matching, facings):
    """(p_b, c): the pixels ``p`` (N, 2) carried by ``flow_ab`` and the product, in this
    order, of the round trip, ``extra(p, p_b)`` (if given), the matching map and the facings."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    p_b = p + sample_field(flow_ab, p)
    c = sample_field(round_trip_confidence(flow_ab, flow_ba, kappa, unit_px=unit_px), p).astype(np.float64)
    if extra is not None:
        c *= extra(p, p_b)
    if matching is not None:
        c *= sample_field(matching, p)
    for fct in facings:
        if fct is not None:
            c *= np.asarray(fct, dtype=np.float64).reshape(-1)
    return p_b, c
