"""Rasterised correspondences and the complete flow fields (seed 3.4.1 "Image Warping").

The seed warps one photograph towards another before optical flow: it rasterises the
first mesh into the first view, writes the *second* view's projected image-plane
coordinates (from the second mesh) instead of colours, skips pixels occluded in either
view (a z-buffer per camera), fills the holes smoothly, blurs slightly, warps, runs
optical flow between the warped image and the target, and concatenates the warp field
with the flow.

- :func:`rasterize`: a vectorised numpy z-buffer rasteriser (perspective-correct
  barycentrics), the CPU stand-in for the seed's GPU pass; triangles are processed in
  groups of similar bounding-box size like :func:`vhr.mesh.rasterize_uv`. Written here
  rather than cast as Mitsuba primary rays because the warp fields need float64
  barycentrics, depths and OpenCV pixel-centre coverage at every pixel; Mitsuba's float32
  ray-triangle tests decide edge and silhouette pixels differently, which would change
  every warp field, flow and score after them.
- :func:`coordinate_image`: view-l (or template view-j) coordinates rasterised into view k
  with both-view visibility (z-buffer and back faces).
- :func:`correspondence_field`: the complete field k -> l (warp, flow, concatenation, the
  matching confidence of :func:`vhr.recon.confidence.matching_confidence`).

Both meshes share one topology (the template's), so the "second mesh" coordinates are its
vertices' projections interpolated with the first mesh's barycentrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.mesh import covered_pixels, face_normals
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
        f = np.where(self.face >= 0, self.face, 0)
        out = np.einsum("hwk,hwkc->hwc", self.bary, vals[np.asarray(faces)[f]])
        return np.where(self.mask[..., None], out, 0.0)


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
    cand_pix, cand_z, cand_f, cand_b = [], [], [], []
    for fid, X, Y, l0, l1, l2, m in covered_pixels(p, ids_all, lo, hi, Wd, H, eps=-1e-9, budget=2_000_000,
                                                   skip_degenerate=True):
        if not m.any():
            continue
        r, cidx = np.nonzero(m)
        zf = z[F[fid]]                                  # (n, 3)
        w = np.stack([l0[r, cidx], l1[r, cidx], l2[r, cidx]], 1) / zf[r]
        s = w.sum(1)
        cand_b.append(w / s[:, None])
        cand_z.append(1.0 / s)
        cand_pix.append(Y[r, cidx] * Wd + X[r, cidx])
        cand_f.append(fid[r])
    if cand_pix:
        pix = np.concatenate(cand_pix)
        zz = np.concatenate(cand_z)
        order = np.lexsort((zz, pix))
        pix_s = pix[order]
        first = np.r_[True, pix_s[1:] != pix_s[:-1]]
        win = order[first]
        face[pix[win]] = np.concatenate(cand_f)[win]
        depth[pix[win]] = zz[win]
        bary[pix[win]] = np.concatenate(cand_b)[win]
    return Raster(face.reshape(H, Wd), bary.reshape(H, Wd, 3), depth.reshape(H, Wd), front)


def vertex_visibility(camera: Camera, vertices: np.ndarray, raster: Raster, *, tol_m: float = 2e-3) -> np.ndarray:
    """(V,) bool: vertex in front of the camera, inside the image and not behind the z-buffer."""
    return visibility_from_depth(camera, vertices, raster.depth, tol_m=tol_m)


def coordinate_image(cam_k: Camera, raster_k: Raster, verts_k: np.ndarray, cam_l: Camera, raster_l: Raster,
                     verts_l: np.ndarray, faces: np.ndarray, *, tol_m: float = 2e-3) -> tuple[np.ndarray, np.ndarray]:
    """View-l coordinates written into view k (seed 3.4.1).

    raster_k: ``verts_k`` (mesh estimate seen by view k) rasterised into cam_k; verts_l: the
    same-topology mesh seen by view l (the same estimate for a stereo pair, the template for
    a reference pair) and raster_l its raster in cam_l. Returns (coords (H, W, 2) view-l
    pixels, valid (H, W) bool: covered in k, front-facing and unoccluded in l).
    """
    F = np.asarray(faces, dtype=np.int64)
    P_l = raster_k.interpolate(verts_l, F)                    # (H, W, 3) surface point, mesh l
    flat = P_l.reshape(-1, 3)
    m = raster_k.mask.ravel()
    coords = np.zeros((flat.shape[0], 2))
    valid = np.zeros(flat.shape[0], dtype=bool)
    if m.any():
        pts = flat[m]
        uv = cam_l.project(pts)
        zl = cam_l.depth(pts)
        u = np.rint(uv[:, 0]).astype(np.int64)
        v = np.rint(uv[:, 1]).astype(np.int64)
        ins = (zl > 0) & (u >= 0) & (u < cam_l.width) & (v >= 0) & (v < cam_l.height) & np.isfinite(uv).all(1)
        uc, vc = np.clip(u, 0, cam_l.width - 1), np.clip(v, 0, cam_l.height - 1)
        unocc = zl <= raster_l.depth[vc, uc] + tol_m
        fk = raster_k.face.ravel()[m]
        nl = face_normals(verts_l, F)[fk]
        facing = (nl * (pts - cam_l.center)).sum(1) < 0
        coords[m] = uv
        valid[m] = ins & unocc & facing
    H, Wd = raster_k.face.shape
    return coords.reshape(H, Wd, 2).astype(np.float32), valid.reshape(H, Wd)


@dataclass(frozen=True, eq=False)
class CorrespondenceField:
    """A complete flow field from view k (of X) to view l (of X, or view j of the template).

    field: (H, W, 2) absolute view-l pixel of every view-k pixel (warp field concatenated with
    the optical flow); flow: (H, W, 2) the same in displacement form ``field - p``;
    matching: (H, W) matching confidence in [0, 1]; valid_fraction: share of the face pixels
    whose warp coordinates were rasterised (not hole-filled).
    """

    field: np.ndarray
    flow: np.ndarray
    matching: np.ndarray
    valid_fraction: float


def correspondence_field(image_k: np.ndarray, image_l: np.ndarray, coords: np.ndarray, valid: np.ndarray, *,
                         blur_sigma_px: float = 2.0, flow_method: str = "dis", fill: str = "auto",
                         match_sigma_px: float = 2.0, finest_scale: int | None = 0) -> CorrespondenceField:
    """Seed 3.4.1: smooth warp field, warp view l to look like view k, flow, concatenate.

    image_k, image_l: (H, W) float images (pre-processed for flow: e.g. gamma-encoded);
    coords, valid: from :func:`coordinate_image`; finest_scale: DIS's finest pyramid level
    (:func:`vhr.recon.warp.compute_flow`). With no valid pixel the field is the
    identity with zero matching confidence.
    """
    H, Wd = np.asarray(image_k).shape[:2]
    if not np.asarray(valid).any():
        ident = W.identity_field(H, Wd)
        return CorrespondenceField(ident, np.zeros_like(ident), np.zeros((H, Wd), np.float32), 0.0)
    field = W.smooth_warp_field(coords, valid, blur_sigma_px=blur_sigma_px, method=fill)
    warped = W.warp_image(np.asarray(image_l, np.float32), field)
    flow = W.compute_flow(np.asarray(image_k, np.float32), warped, flow_method, finest_scale=finest_scale)
    full = W.concatenate(field, flow)
    disp = W.to_flow(full)
    match = matching_confidence(image_k, image_l, disp, sigma_px=match_sigma_px)
    return CorrespondenceField(full, disp, match, float(np.mean(valid)))
