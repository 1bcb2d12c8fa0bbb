"""Rasterised correspondences and the complete flow fields (seed 3.4.1 "Image Warping").

The seed warps one photograph towards another before optical flow: it rasterises the
first mesh into the first view, writes the *second* view's projected image-plane
coordinates (from the second mesh) instead of colours, skips pixels occluded in either
view (a z-buffer per camera), fills the holes smoothly, blurs slightly, warps, runs
optical flow between the warped image and the target, and concatenates the warp field
with the flow.

- :func:`rasterize`: a vectorised numpy z-buffer rasteriser (perspective-correct
  barycentrics), the CPU stand-in for the seed's GPU pass. It tests only the pixels of each
  triangle's row spans (a superset of those the barycentric test of
  :func:`vhr.mesh.covered_pixels` accepts) and keeps the nearest per pixel with a
  scatter-min, equal depths going to the triangle that function sweeps first: the same
  rasters as sweeping every triangle's power-of-two box and sorting, at about a third of the
  time (``tests/test_recon_speed_equivalence.py``). Written here rather than cast as Mitsuba
  primary rays because the warp fields need float64 barycentrics, depths and OpenCV
  pixel-centre coverage at every pixel; Mitsuba's float32 ray-triangle tests decide edge and
  silhouette pixels differently, which would change every warp field, flow and score after them.
- :func:`coordinate_image`: view-l (or template view-j) coordinates rasterised into view k
  with both-view visibility (z-buffer and back faces); :func:`surface_points`, the part that
  depends on one view and one mesh only, is shared by the pairs that have them in common.
- :func:`correspondence_field`: the complete field k -> l (warp, flow, concatenation, the
  matching confidence of :func:`vhr.recon.confidence.matching_confidence`), in the whole
  image or in a window around the face (:func:`field_window`).

Both meshes share one topology (the template's), so the "second mesh" coordinates are its
vertices' projections interpolated with the first mesh's barycentrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.mesh import face_normals
from vhr.recon import warp as W
from vhr.recon.confidence import matching_confidence, visibility_from_depth
from vhr.stage.camera import Camera


@dataclass(frozen=True, eq=False)
class Raster:
    """Result of :func:`rasterize`.

    face: (H, W) int64 triangle id, -1 where empty; bary: (H, W, 3) perspective-correct
    barycentrics; depth: (H, W) camera-space z of the nearest surface (inf where empty);
    front: (F,) bool, the triangle faces the camera (counter-clockwise from outside).
    """

    face: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    front: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: a triangle covers the pixel."""
        return self.face >= 0

    def interpolate(self, values: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(H, W, C) per-vertex ``values`` (V, C) interpolated at every pixel (0 where empty)."""
        vals = np.asarray(values, dtype=np.float64)
        m = self.mask
        out = np.zeros(m.shape + (vals.shape[1],))
        out[m] = _bary_mix(self.bary[m], vals[np.asarray(faces)[self.face[m]]])
        return out


def _bary_mix(bary: np.ndarray, corner_values: np.ndarray) -> np.ndarray:
    """(N, C) ``sum_k bary[:, k] * corner_values[:, k]`` summed in the order k = 0, 1, 2 (the
    same float64 values as ``np.einsum("nk,nkc->nc", ...)``)."""
    return (bary[:, 0, None] * corner_values[:, 0] + bary[:, 1, None] * corner_values[:, 1]
            + bary[:, 2, None] * corner_values[:, 2])


def surface_points(raster: Raster, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) points of the mesh ``vertices`` (topology ``faces``) at the N covered pixels of
    ``raster`` in row-major order: ``raster.interpolate(vertices, faces)[raster.mask]``, for
    :func:`coordinate_image`, which every pair sharing the raster and the mesh can reuse."""
    m = raster.mask
    V = np.asarray(vertices, dtype=np.float64)
    return _bary_mix(raster.bary[m], V[np.asarray(faces, dtype=np.int64)[raster.face[m]]])


def _row_spans(p: np.ndarray, fid: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Candidate pixels of the triangles ``fid`` (corners ``p[fid]`` (F, 3, 2), integer bounding
    boxes lo, hi (n, 2) clipped to the image) for :func:`rasterize`.

    On each pixel row of a box: the columns whose centres lie within ``d`` of the triangle's
    intersection with the horizontal strip ``|y - row| <= d``, d = 1e-6 px + 1e-8 of the largest
    corner coordinate. The barycentric test accepts points of the triangle grown by its
    tolerance (scaled by 1 + 3e-9 about its centroid, so moved by less than d), and its
    rounding moves them far less, so every pixel it can accept is a candidate; the rest are
    the few columns that only the exact test rejects. Returns (tri (m,) index into fid, X (m,),
    Y (m,)) int64, in the order triangle, row, column.
    """
    c = p[fid]                                                  # (n, 3, 2)
    d = 1e-6 + 1e-8 * np.abs(c).max((1, 2))
    nr = hi[:, 1] - lo[:, 1] + 1
    tr = np.repeat(np.arange(len(fid)), nr)
    start = np.cumsum(nr) - nr
    yi = lo[tr, 1] + (np.arange(len(tr)) - start[tr])
    y_lo, y_hi = yi - d[tr], yi + d[tr]
    xmin = np.full(len(tr), np.inf)
    xmax = np.full(len(tr), -np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        xa, ya, xb, yb = c[:, i, 0], c[:, i, 1], c[:, j, 0], c[:, j, 1]
        e_lo, e_hi = np.minimum(ya, yb)[tr], np.maximum(ya, yb)[tr]
        hit = (e_hi >= y_lo) & (e_lo <= y_hi)                   # the edge enters the strip
        dy = (yb - ya)[tr]
        flat = dy == 0
        inv = 1.0 / np.where(flat, 1.0, dy)
        ya_r, xa_r, dx = ya[tr], xa[tr], (xb - xa)[tr]
        t0 = np.where(flat, 0.0, np.clip((y_lo - ya_r) * inv, 0.0, 1.0))
        t1 = np.where(flat, 1.0, np.clip((y_hi - ya_r) * inv, 0.0, 1.0))
        x0, x1 = xa_r + t0 * dx, xa_r + t1 * dx
        xmin = np.where(hit, np.minimum(xmin, np.minimum(x0, x1)), xmin)
        xmax = np.where(hit, np.maximum(xmax, np.maximum(x0, x1)), xmax)
    some = xmax >= xmin
    pad = 2.0 * d[tr] + 1e-9
    c0 = np.where(some, np.maximum(np.ceil(np.maximum(xmin - pad, -1.0)), lo[tr, 0]), 0).astype(np.int64)
    c1 = np.where(some, np.minimum(np.floor(np.minimum(xmax + pad, 1e9)), hi[tr, 0]), -1).astype(np.int64)
    nc = np.maximum(c1 - c0 + 1, 0)
    cr = np.repeat(np.arange(len(tr)), nc)
    cstart = np.cumsum(nc) - nc
    X = c0[cr] + (np.arange(len(cr)) - cstart[cr])
    return tr[cr], X, yi[cr]


def rasterize(camera: Camera, vertices: np.ndarray, faces: np.ndarray, *, near: float = 1e-3,
              cull_backfaces: bool = False) -> Raster:
    """Z-buffer rasterisation of a triangle mesh into ``camera`` at pixel centres (OpenCV).

    vertices: (V, 3) world metres; faces: (F, 3). Distortion is ignored (renders are
    distortion-free). Triangles with a vertex behind ``near`` are dropped.
    """
    where = "rasterize()"
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    check(V.ndim == 2 and V.shape[1] == 3, where, "vertices", "a (V, 3) array", V.shape)
    check(F.ndim == 2 and F.shape[1] == 3, where, "faces", "an (F, 3) array", F.shape)
    H, Wd = camera.height, camera.width
    Xc = camera.world_to_camera(V)
    z = Xc[:, 2]
    K = camera.K
    zs = np.where(z > near, z, np.nan)
    px = np.stack([K[0, 0] * Xc[:, 0] / zs + K[0, 1] * Xc[:, 1] / zs + K[0, 2], K[1, 1] * Xc[:, 1] / zs + K[1, 2]], 1)
    n = face_normals(V, F)
    centre = V[F].mean(1)
    front = (n * (centre - camera.center)).sum(1) < 0
    face = np.full(H * Wd, -1, np.int64)
    depth = np.full(H * Wd, np.inf)
    bary = np.zeros((H * Wd, 3))
    p = px[F]                                             # (F, 3, 2)
    ok = np.isfinite(p).all((1, 2))
    if cull_backfaces:
        ok &= front
    ids_all = np.flatnonzero(ok)
    if len(ids_all) == 0:
        return Raster(face.reshape(H, Wd), bary.reshape(H, Wd, 3), depth.reshape(H, Wd), front)
    lo = np.floor(p[ids_all].min(1)).astype(np.int64)
    hi = np.ceil(p[ids_all].max(1)).astype(np.int64)
    inside = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < Wd) & (lo[:, 1] < H)
    ids_all, lo, hi = ids_all[inside], lo[inside], hi[inside]
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [Wd - 1, H - 1])
    # per triangle: the edge vectors and the doubled signed area of vhr.mesh.covered_pixels
    a, v0, v1 = p[ids_all, 0], p[ids_all, 1] - p[ids_all, 0], p[ids_all, 2] - p[ids_all, 0]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    good = np.abs(den) > 1e-12                    # degenerate triangles cover nothing
    # covered_pixels' sweep order (boxes of 2^k pixels a side, ascending), for the z ties
    size = np.maximum(hi - lo + 1, 1).max(1)
    sweep = 2 ** np.ceil(np.log2(size)).astype(np.int64)
    ids_all, lo, hi, a, v0, v1, den, sweep = (x[good] for x in (ids_all, lo, hi, a, v0, v1, den, sweep))
    if len(ids_all) == 0:
        return Raster(face.reshape(H, Wd), bary.reshape(H, Wd, 3), depth.reshape(H, Wd), front)
    tri, Xp, Yp = _row_spans(p, ids_all, lo, hi)
    dx, dy = Xp - a[tri, 0], Yp - a[tri, 1]
    l1 = (dx * v1[tri, 1] - v1[tri, 0] * dy) / den[tri]
    l2 = (v0[tri, 0] * dy - dx * v0[tri, 1]) / den[tri]
    l0 = 1.0 - l1 - l2
    eps = -1e-9
    m = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    if m.any():
        tri, Xp, Yp, l0, l1, l2 = tri[m], Xp[m], Yp[m], l0[m], l1[m], l2[m]
        fid = ids_all[tri]
        zf = z[F[fid]]
        w0, w1, w2 = l0 / zf[:, 0], l1 / zf[:, 1], l2 / zf[:, 2]
        s = w0 + w1 + w2
        pix = Yp * Wd + Xp
        zz = 1.0 / s
        # the nearest candidate per pixel; equal depths go to the triangle covered_pixels sweeps first
        np.minimum.at(depth, pix, zz)
        near_ = np.flatnonzero(zz == depth[pix])
        key = sweep[tri[near_]] * len(F) + fid[near_]
        best = np.full(H * Wd, np.iinfo(np.int64).max)
        np.minimum.at(best, pix[near_], key)
        win = near_[key == best[pix[near_]]]
        face[pix[win]] = fid[win]
        bary[pix[win]] = np.stack([w0[win], w1[win], w2[win]], 1) / s[win, None]
    return Raster(face.reshape(H, Wd), bary.reshape(H, Wd, 3), depth.reshape(H, Wd), front)


def vertex_visibility(camera: Camera, vertices: np.ndarray, raster: Raster, *, tol_m: float = 2e-3) -> np.ndarray:
    """(V,) bool: vertex in front of the camera, inside the image and not behind the z-buffer."""
    return visibility_from_depth(camera, vertices, raster.depth, tol_m=tol_m)


def _in_chunks(fn, pts: np.ndarray, rows: int = 8192) -> np.ndarray:
    """``fn(pts)`` for a row-wise ``fn`` (a camera's projection), ``rows`` points at a time: the
    same values, while a whole face's (N, 3) @ (3, 3) product would start BLAS's thread pool,
    which on a busy machine costs ten times the product."""
    if len(pts) <= rows:
        return fn(pts)
    return np.concatenate([fn(pts[i:i + rows]) for i in range(0, len(pts), rows)])


def coordinate_image(cam_k: Camera, raster_k: Raster, verts_k: np.ndarray, cam_l: Camera, raster_l: Raster,
                     verts_l: np.ndarray, faces: np.ndarray, *, tol_m: float = 2e-3, points_l: np.ndarray | None = None,
                     normals_l: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """View-l coordinates written into view k (seed 3.4.1).

    raster_k: ``verts_k`` (mesh estimate seen by view k) rasterised into cam_k; verts_l: the
    same-topology mesh seen by view l (the same estimate for a stereo pair, the template for
    a reference pair) and raster_l its raster in cam_l. Returns (coords (H, W, 2) view-l
    pixels, valid (H, W) bool: covered in k, front-facing and unoccluded in l).

    points_l: :func:`surface_points` of (raster_k, verts_l) and normals_l: ``face_normals(verts_l,
    faces)``, when the caller has them (both depend on one view and one mesh, not the pair).
    """
    F = np.asarray(faces, dtype=np.int64)
    H, Wd = raster_k.face.shape
    m = raster_k.mask.ravel()
    coords = np.zeros((H * Wd, 2), np.float32)      # uv rounded to float32 as it is written
    valid = np.zeros(H * Wd, dtype=bool)
    if m.any():
        pts = surface_points(raster_k, verts_l, F) if points_l is None else points_l   # mesh l at k's pixels
        if np.any(cam_l.dist):
            uv = _in_chunks(cam_l.project, pts)
            zl = _in_chunks(cam_l.depth, pts)
        else:       # Camera.project and Camera.depth from one world_to_camera
            Xc = _in_chunks(cam_l.world_to_camera, pts)
            zl = Xc[:, 2]
            x, y = Xc[:, 0] / zl, Xc[:, 1] / zl
            K = cam_l.K
            uv = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1)
        u = np.rint(uv[:, 0]).astype(np.int64)
        v = np.rint(uv[:, 1]).astype(np.int64)
        ins = (zl > 0) & (u >= 0) & (u < cam_l.width) & (v >= 0) & (v < cam_l.height) & np.isfinite(uv).all(1)
        uc, vc = np.clip(u, 0, cam_l.width - 1), np.clip(v, 0, cam_l.height - 1)
        unocc = zl <= raster_l.depth[vc, uc] + tol_m
        fk = raster_k.face.ravel()[m]
        nl = (face_normals(verts_l, F) if normals_l is None else normals_l)[fk]
        facing = (nl * (pts - cam_l.center)).sum(1) < 0
        coords[m] = uv
        valid[m] = ins & unocc & facing
    return coords.reshape(H, Wd, 2), valid.reshape(H, Wd)


@dataclass(frozen=True, eq=False)
class CorrespondenceField:
    """A complete flow field from view k (of X) to view l (of X, or view j of the template).

    field: (H, W, 2) absolute view-l pixel of every view-k pixel (warp field concatenated with
    the optical flow); flow: (H, W, 2) the same in displacement form ``field - p``;
    matching: (H, W) matching confidence in [0, 1]; valid_fraction: share of the face pixels
    whose warp coordinates were rasterised (not hole-filled); window: (y0, y1, x0, x1) the part
    of view k it was computed in (None: all of it).
    """

    field: np.ndarray
    flow: np.ndarray
    matching: np.ndarray
    valid_fraction: float
    window: tuple | None = None


def correspondence_field(image_k: np.ndarray, image_l: np.ndarray, coords: np.ndarray, valid: np.ndarray, *,
                         blur_sigma_px: float = 2.0, flow_method: str = "dis", fill: str = "auto",
                         match_sigma_px: float = 2.0, finest_scale: int | None = 0,
                         window: tuple[int, int, int, int] | None = None,
                         flow_options: dict | None = None) -> CorrespondenceField:
    """Seed 3.4.1: smooth warp field, warp view l to look like view k, flow, concatenate.

    image_k, image_l: (H, W) float images (pre-processed for flow: e.g. gamma-encoded);
    coords, valid: from :func:`coordinate_image`; finest_scale: DIS's finest pyramid level
    (:func:`vhr.recon.warp.compute_flow`); window: (y0, y1, x0, x1), compute the warp field
    and the flow only in that part of view k, which holds every valid pixel (e.g. the face's
    bounding box with a margin, :func:`field_window`): outside it the field is the identity,
    the flow and the matching confidence zero, and within 4 sigma of the window's inner edges
    the matching confidence sees the window only (None: the whole image); flow_options: more
    keywords of :func:`vhr.recon.warp.compute_flow` (DIS's patch_stride, refine_iterations).
    With no valid pixel the field is the identity with zero matching confidence.
    """
    H, Wd = np.asarray(image_k).shape[:2]
    if not np.asarray(valid).any():
        ident = W.identity_field(H, Wd)
        return CorrespondenceField(ident, np.zeros_like(ident), np.zeros((H, Wd), np.float32), 0.0)
    img_k = np.asarray(image_k, np.float32)
    img_l = np.asarray(image_l, np.float32)
    if window is None:
        field = W.smooth_warp_field(coords, valid, blur_sigma_px=blur_sigma_px, method=fill)
        warped = W.warp_image(img_l, field)
        flow = W.compute_flow(img_k, warped, flow_method, finest_scale=finest_scale, **(flow_options or {}))
        full = W.concatenate(field, flow)
    else:
        y0, y1, x0, x1 = (int(v) for v in window)
        check(0 <= y0 < y1 <= H and 0 <= x0 < x1 <= Wd, "correspondence_field()", "window",
              f"(y0, y1, x0, x1) inside the {Wd}x{H} image", window)
        check(not np.asarray(valid)[:y0].any() and not np.asarray(valid)[y1:].any()
              and not np.asarray(valid)[:, :x0].any() and not np.asarray(valid)[:, x1:].any(),
              "correspondence_field()", "window", "a box holding every valid pixel", window)
        win = (slice(y0, y1), slice(x0, x1))
        field = W.smooth_warp_field(np.asarray(coords)[win], np.asarray(valid)[win], blur_sigma_px=blur_sigma_px,
                                    method=fill)
        warped = W.warp_image(img_l, field)
        flow = W.compute_flow(np.ascontiguousarray(img_k[win]), warped, flow_method, finest_scale=finest_scale,
                              **(flow_options or {}))
        full = W.identity_field(H, Wd)
        full[win] = W.concatenate(field, flow)
    disp = W.to_flow(full)
    if window is None:
        match = matching_confidence(image_k, image_l, disp, sigma_px=match_sigma_px)
    else:       # zero outside; inside, away from the window's edges, the whole image's values
        match = np.zeros((H, Wd), np.float32)
        match[win] = matching_confidence(img_k[win], image_l, disp[win], sigma_px=match_sigma_px, origin=(x0, y0),
                                         image_var=float(_gray_var(image_k)))
    return CorrespondenceField(full, disp, match, float(np.mean(valid)),
                               None if window is None else (y0, y1, x0, x1))


def _gray_var(image: np.ndarray) -> float:
    a = np.asarray(image, np.float32)
    return float((a.mean(2) if a.ndim == 3 else a).var())


def field_window(mask: np.ndarray, margin_px: int) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1): the bounding box of a view's covered pixels ``mask`` (H, W) grown by
    ``margin_px`` and clipped to the image, for :func:`correspondence_field`'s window."""
    ys = np.flatnonzero(mask.any(1))
    xs = np.flatnonzero(mask.any(0))
    H, Wd = mask.shape
    if len(ys) == 0:
        return 0, H, 0, Wd
    m = int(margin_px)
    return max(int(ys[0]) - m, 0), min(int(ys[-1]) + m + 1, H), max(int(xs[0]) - m, 0), min(int(xs[-1]) + m + 1, Wd)
