"""Texture extraction: multi-view images under flat light -> one UV texture (seed 3.6, 4.4).

The shared step between the renders (or a capture) and the texture-space pipelines
(mesoscopic detail, ch. 4). For every texel of the mesh's UV layout:

1. its 3D point and smooth normal come from rasterizing the UV layout (per texel the
   covering triangle and its barycentric coordinates, :func:`rasterize_uv`), the points
   interpolated from the mesh's vertices (:func:`texel_geometry`);
2. the point is projected into every camera (:meth:`vhr.stage.camera.Camera.project`,
   OpenCV pixel centres) and the image sampled bilinearly there;
3. each sample is weighted by its visibility (a shadow ray from the point, lifted by
   ``offset`` along its normal, to the camera centre, tested against every part with
   Mitsuba's ``scene.ray_test``; points behind the camera or outside the image get 0)
   and by the angle to the camera, ``max(cos, 0) ** cos_power``; views with
   ``cos < min_cos`` (grazing, silhouette pixels mixed with the background) get 0;
4. the samples are blended with those weights (a weighted mean); texels no camera sees
   are filled from the nearest seen texel (``fill="nearest"``) so the map has no holes,
   and reported in :attr:`Extracted.seen`.

Under a flat, uniform dome a Lambertian surface's radiance is its albedo times a constant,
so on a convex object the extracted texture is the albedo up to one scale
(tests/test_texture_extraction.py measures the error on a checker sphere).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.io.images import sample_bilinear
from vhr.mesh import RenderPart, rasterize_uv, vertex_normals
from vhr.render.raycast import occluder_scene, visible
from vhr.stage.camera import Camera


@dataclass(frozen=True, eq=False)
class TexelGeometry:
    """Per-texel surface samples of a part's UV layout.

    Attributes
    ----------
    points: (res, res, 3) float64 world positions (metres; 0 where not covered).
    normals: (res, res, 3) float64 unit smooth normals (0 where not covered).
    covered: (res, res) bool texels inside some triangle of the layout.
    face: (res, res) int64 covering triangle (-1 outside).
    """

    points: np.ndarray
    normals: np.ndarray
    covered: np.ndarray
    face: np.ndarray

    @property
    def res(self) -> int:
        return self.covered.shape[0]


def texel_geometry(part: RenderPart, res: int) -> TexelGeometry:
    """Rasterize ``part``'s UV layout at ``res`` x ``res``: each texel's 3D point and normal."""
    check(isinstance(part, RenderPart), "texel_geometry()", "part", "a vhr.mesh.RenderPart", type(part).__name__)
    check(part.uvs is not None, "texel_geometry()", "part", "a part with UVs", part.name)
    f = part.faces.astype(np.int64)
    face, bary = rasterize_uv(part.uvs[f].astype(np.float64), res)
    covered = face >= 0
    fi = np.where(covered, face, 0)
    v = part.vertices.astype(np.float64)
    n = vertex_normals(v, f, weld_decimals=7) if part.normals is None else part.normals.astype(np.float64)
    pts = np.einsum("hwk,hwkc->hwc", bary, v[f[fi]])
    nrm = np.einsum("hwk,hwkc->hwc", bary, n[f[fi]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-30)
    pts[~covered] = 0.0
    nrm[~covered] = 0.0
    return TexelGeometry(points=pts, normals=nrm, covered=covered, face=face)


@dataclass(frozen=True, eq=False)
class Extracted:
    """Result of :func:`extract_texture`.

    Attributes
    ----------
    texture: (res, res, C) float32 blended texture (holes filled).
    weight: (res, res) float32 sum of the view weights (0: no camera sees the texel).
    seen: (res, res) bool texels with ``weight > 0`` (inside the layout and seen).
    covered: (res, res) bool texels inside the UV layout.
    best_cos: (res, res) float32 the largest cosine to a camera that sees the texel.
    n_views: (res, res) int number of cameras contributing.
    """

    texture: np.ndarray
    weight: np.ndarray
    seen: np.ndarray
    covered: np.ndarray
    best_cos: np.ndarray
    n_views: np.ndarray


def fill_nearest(img: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Copy into every texel where ``known`` is False the value of the nearest known texel."""
    from scipy.ndimage import distance_transform_edt

    known = np.asarray(known, dtype=bool)
    if known.all() or not known.any():
        return img.copy()
    _, ind = distance_transform_edt(~known, return_indices=True)
    return img[ind[0], ind[1]]


def extract_texture(images: Sequence[np.ndarray], cameras: Sequence[Camera], part: RenderPart, res: int,
                    occluders: Sequence[RenderPart] | None = None, cos_power: float = 4.0,
                    min_cos: float = 0.2, offset: float = 2e-4, fill: str = "nearest",
                    geometry: TexelGeometry | None = None) -> Extracted:
    """Blend multi-view images into ``part``'s UV texture (see the module docstring).

    images: one (H, W, C) linear image per camera (each camera's own size).
    cameras: the calibrated cameras of the images.
    part: the textured mesh (its UVs define the layout).
    res: texture side in texels.
    occluders: every part that can hide the surface (default: just ``part``).
    cos_power: k of the cos^k angle weight; min_cos: views below this cosine are dropped.
    fill: "nearest" fills unseen texels from the nearest seen one; "none" leaves them 0.
    geometry: a precomputed :func:`texel_geometry` of ``part`` at ``res``.
    """
    where = "extract_texture()"
    images = [np.asarray(im, dtype=np.float32) for im in images]
    cameras = list(cameras)
    check(len(images) == len(cameras) and len(images) >= 1, where, "images/cameras",
          "one image per camera, at least one", (len(images), len(cameras)))
    for im, cam in zip(images, cameras):
        check(im.ndim == 3 and im.shape[:2] == (cam.height, cam.width), where, "images",
              f"(H, W, C) images of each camera's size, {cam.name} is {(cam.height, cam.width)}", im.shape)
    check(cos_power >= 0, where, "cos_power", ">= 0", cos_power)
    check(0.0 <= min_cos < 1.0, where, "min_cos", "in [0, 1)", min_cos)
    check(fill in ("nearest", "none"), where, "fill", "'nearest' or 'none'", fill)
    geo = geometry if geometry is not None else texel_geometry(part, res)
    check(geo.res == int(res), where, "geometry", f"a TexelGeometry at res {res}", geo.res)
    C = images[0].shape[2]
    idx = np.flatnonzero(geo.covered.ravel())
    P = geo.points.reshape(-1, 3)[idx]
    N = geo.normals.reshape(-1, 3)[idx]
    acc = np.zeros((len(idx), C))
    wsum = np.zeros(len(idx))
    best = np.zeros(len(idx))
    nv = np.zeros(len(idx), np.int64)
    mi, scene = occluder_scene(list(occluders) if occluders is not None else [part], "extract_texture()")
    for im, cam in zip(images, cameras):
        to_cam = cam.center[None] - P
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-30)
        cos = np.sum(N * to_cam, axis=1)
        cand = np.flatnonzero(cos >= max(min_cos, 1e-6))
        if len(cand) == 0:
            continue
        px = cam.project(P[cand])
        inside = (px[:, 0] >= 0) & (px[:, 0] <= cam.width - 1) & (px[:, 1] >= 0) & (px[:, 1] <= cam.height - 1)
        cand, px = cand[inside], px[inside]
        vis = visible(scene, P[cand], N[cand], cam, offset)
        cand, px = cand[vis], px[vis]
        w = cos[cand] ** cos_power
        acc[cand] += w[:, None] * sample_bilinear(im, px)
        wsum[cand] += w
        best[cand] = np.maximum(best[cand], cos[cand])
        nv[cand] += 1
    del scene
    H = W = int(res)
    tex = np.zeros((H * W, C))
    weight = np.zeros(H * W)
    seen_idx = wsum > 0
    tex[idx[seen_idx]] = acc[seen_idx] / wsum[seen_idx, None]
    weight[idx] = wsum
    seen = (weight > 0).reshape(H, W)
    tex = tex.reshape(H, W, C)
    if fill == "nearest":
        tex = fill_nearest(tex, seen)
    bc = np.zeros(H * W)
    bc[idx] = best
    n_views = np.zeros(H * W, np.int64)
    n_views[idx] = nv
    return Extracted(texture=tex.astype(np.float32), weight=weight.reshape(H, W).astype(np.float32), seen=seen,
                     covered=geo.covered, best_cos=bc.reshape(H, W).astype(np.float32),
                     n_views=n_views.reshape(H, W))
