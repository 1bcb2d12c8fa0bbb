"""Mesh and material types shared by every stage of the pipeline.

A :class:`RenderPart` is what the renderer consumes: triangle arrays with per-vertex UVs
(vertices split at UV seams) and a :class:`Material`. The subject (``vhr.subject``) keeps
its template topology separately and hands the renderer parts; user meshes load through
:func:`vhr.io.mesh.load_render_part`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vhr.errors import check


@dataclass(frozen=True, eq=False)
class Material:
    """Surface reflectance for Mitsuba (see :func:`vhr.render.scene.material_to_bsdf`).

    Attributes
    ----------
    kind: "skin" (diffuse base + GGX specular lobe, Mitsuba ``principled``), "diffuse",
        "mirror" (perfect conductor, for light probes) or "glossy" (eyes, teeth: smoother lobe).
    albedo: an RGB triple, or an (H, W, 3) linear float32 texture in [0, 1], UV origin at
        the bottom-left as in OBJ files.
    roughness: GGX roughness, a float or an (H, W) float32 texture in [0, 1].
    specular: Mitsuba principled ``specular`` (0.5 is F0 = 0.04; skin's F0 of 0.028 is 0.35),
        a float or an (H, W) float32 map (rendered as a blend of the map's two extreme
        levels weighted by the map: :func:`specular_blend`).
    normal_map: optional (H, W, 3) tangent-space normal map in [0, 1] (bump detail).
    """

    kind: str = "skin"
    albedo: tuple[float, float, float] | np.ndarray = (0.6, 0.45, 0.38)
    roughness: float | np.ndarray = 0.45
    specular: float | np.ndarray = 0.35
    normal_map: np.ndarray | None = None

    def __post_init__(self) -> None:
        check(self.kind in ("skin", "diffuse", "mirror", "glossy"), "Material()", "kind",
              "one of 'skin', 'diffuse', 'mirror', 'glossy'", self.kind)
        a = np.asarray(self.albedo, dtype=np.float32)
        check(a.shape == (3,) or (a.ndim == 3 and a.shape[2] == 3), "Material()", "albedo",
              "an RGB triple or an (H, W, 3) texture", a.shape)
        check(bool(np.isfinite(a).all()), "Material()", "albedo", "finite", "NaN/Inf")
        object.__setattr__(self, "albedo", a)

    @property
    def textured(self) -> bool:
        return np.asarray(self.albedo).ndim == 3


def specular_blend(specular) -> tuple[float, float, np.ndarray] | None:
    """A specular map as (low level, high level, (H, W, 1) float32 weight in [0, 1]) so that
    ``low + weight (high - low)`` is the map; None for a constant level. Mitsuba's
    ``principled`` takes ``specular`` as one float, so a map is rendered as a ``blendbsdf``
    of two principled lobes at the two levels: exact for the specular lobe (its Fresnel F0 is
    linear in ``specular``), and the diffuse lobe's Fresnel weighting is blended alike."""
    s = np.asarray(specular, dtype=np.float32)
    if s.ndim < 2:
        return None
    lo, hi = float(s.min()), float(s.max())
    if hi - lo < 1e-4:
        return None
    return lo, hi, ((s - lo) / (hi - lo))[..., None].astype(np.float32)


@dataclass(frozen=True, eq=False)
class RenderPart:
    """One renderable triangle mesh.

    Attributes
    ----------
    name: unique within a scene (``head``, ``eye-l``, ...).
    vertices: (V, 3) float32 positions in metres.
    faces: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
    uvs: (V, 2) float32 texture coordinates, or None (then the albedo must be a constant).
    normals: (V, 3) float32 shading normals, or None for Mitsuba's smooth normals.
    material: the part's :class:`Material`.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None = None
    normals: np.ndarray | None = None
    material: Material = field(default_factory=Material)

    def __post_init__(self) -> None:
        where = f"RenderPart({self.name!r})"
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        check(v.ndim == 2 and v.shape[1] == 3 and len(v) >= 3, where, "vertices", "a (V, 3) array, V >= 3", v.shape)
        check(f.ndim == 2 and f.shape[1] == 3 and len(f) >= 1, where, "faces", "an (F, 3) triangle array", f.shape)
        check(bool(np.isfinite(v).all()), where, "vertices", "finite", "NaN/Inf")
        check(int(f.min()) >= 0 and int(f.max()) < len(v), where, "faces", f"indices in [0, {len(v) - 1}]", (int(f.min()), int(f.max())))
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.uvs is not None:
            uv = np.ascontiguousarray(self.uvs, dtype=np.float32)
            check(uv.shape == (len(v), 2), where, "uvs", f"a ({len(v)}, 2) array (one UV per vertex)", uv.shape)
            object.__setattr__(self, "uvs", uv)
        elif self.material.textured:
            raise ValueError(f"{where}: 'uvs' must be given for a textured material, got None")
        if self.normals is not None:
            n = np.ascontiguousarray(self.normals, dtype=np.float32)
            check(n.shape == v.shape, where, "normals", f"a ({len(v)}, 3) array", n.shape)
            object.__setattr__(self, "normals", n)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> "RenderPart":
        """A copy moved rigidly: x' = R x + t."""
        r = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        n = None if self.normals is None else (self.normals @ r.T).astype(np.float32)
        return RenderPart(self.name, (self.vertices @ r.T + t).astype(np.float32), self.faces, self.uvs, n, self.material)


def covered_pixels(p: np.ndarray, ids: np.ndarray, lo: np.ndarray, hi: np.ndarray, width: int, height: int, *,
                   eps: float, budget: int, skip_degenerate: bool):
    """Pixel centres (integer coordinates) covered by 2D triangles, vectorized.

    p: (F, 3, 2) triangle corners in pixel units; ids (n,) the triangles to sweep with
    their integer bounding boxes lo, hi (n, 2) (x, y). Triangles are processed in groups
    of similar bounding-box size, ``budget`` candidate pixels per group. Yields
    ``(fid (m,), X, Y, l0, l1, l2, ok)``, each (m, b*b) but fid: the triangles of a group,
    the candidate pixels, their barycentric coordinates and whether the pixel lies in
    the triangle (all >= eps) and in the image. Degenerate triangles (|2 area| < 1e-12)
    are left out with ``skip_degenerate``; otherwise their area is clamped to 1e-14.
    Shared by :func:`rasterize_uv` and the z-buffer of :mod:`vhr.recon.correspond`.
    """
    size = np.maximum(hi - lo + 1, 1).max(1)
    bucket = 2 ** np.ceil(np.log2(size)).astype(np.int64)
    for b in np.unique(bucket):
        sel = np.flatnonzero(bucket == b)
        for chunk in np.array_split(sel, max(1, int(len(sel) * b * b // budget) + 1)):
            if len(chunk) == 0:
                continue
            fid = ids[chunk]
            oy, ox = np.meshgrid(np.arange(b), np.arange(b), indexing="ij")
            X = lo[chunk, 0, None] + ox.ravel()[None]
            Y = lo[chunk, 1, None] + oy.ravel()[None]
            a, bb, c = p[fid, 0], p[fid, 1], p[fid, 2]
            v0, v1 = bb - a, c - a
            den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
            if skip_degenerate:
                good = np.abs(den) > 1e-12
                den = np.where(good, den, 1.0)
            else:
                den = np.where(np.abs(den) < 1e-14, 1e-14, den)
            dx, dy = X - a[:, 0, None], Y - a[:, 1, None]
            l1 = (dx * v1[:, 1, None] - v1[:, 0, None] * dy) / den[:, None]
            l2 = (v0[:, 0, None] * dy - dx * v0[:, 1, None]) / den[:, None]
            l0 = 1.0 - l1 - l2
            ok = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & (X >= 0) & (Y >= 0) & (X < width) & (Y < height)
            if skip_degenerate:
                ok &= good[:, None]
            yield fid, X, Y, l0, l1, l2, ok


def rasterize_uv(uv_tri: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Rasterize triangles given by their UVs (F, 3, 2) (origin bottom-left) at texel centres.

    Returns (face (res, res) int64, -1 where no triangle covers the texel; bary (res, res, 3)).
    Texel (row r, col c) has its centre at u = (c + 0.5) / res, v = 1 - (r + 0.5) / res.
    Triangles are processed in groups of similar bounding-box size (:func:`covered_pixels`).
    """
    uv_tri = np.asarray(uv_tri, dtype=np.float64)
    check(uv_tri.ndim == 3 and uv_tri.shape[1:] == (3, 2), "rasterize_uv()", "uv_tri", "(F, 3, 2)", uv_tri.shape)
    check(int(res) >= 1, "rasterize_uv()", "res", ">= 1", res)
    res = int(res)
    p = np.empty_like(uv_tri)
    p[..., 0] = uv_tri[..., 0] * res - 0.5
    p[..., 1] = (1.0 - uv_tri[..., 1]) * res - 0.5
    face = np.full((res, res), -1, np.int64)
    bary = np.zeros((res, res, 3))
    if len(p) == 0:
        return face, bary
    lo = np.floor(p.min(1)).astype(np.int64)
    hi = np.ceil(p.max(1)).astype(np.int64)
    for fid, X, Y, l0, l1, l2, ok in covered_pixels(p, np.arange(len(p)), lo, hi, res, res, eps=-1e-7,
                                                    budget=4_000_000, skip_degenerate=False):
        fi = np.broadcast_to(fid[:, None], X.shape)[ok]
        face[Y[ok], X[ok]] = fi
        bary[Y[ok], X[ok]] = np.stack([l0[ok], l1[ok], l2[ok]], -1)
    return face, bary


def face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) unnormalized triangle normals (counter-clockwise; length = twice the area)."""
    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def vertex_normals(v: np.ndarray, f: np.ndarray, default=(0.0, 0.0, 1.0),
                   weld_decimals: int | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh (v (V, 3), f (F, 3));
    vertices in no face (or whose normals cancel) get ``default``. With ``weld_decimals``,
    vertices at the same position rounded to that many decimals (the copies of a vertex on
    both sides of a UV seam) are welded first, so they share one normal (no shading cracks).

    Written out rather than taken from ``trimesh.Trimesh.vertex_normals``, which weights by
    angle, not area, and needs a Trimesh built (and processed) per call.
    """
    v = np.asarray(v, np.float64)
    f = np.asarray(f, np.int64)
    if weld_decimals is None:
        inv = np.arange(len(v))
    else:
        _, inv = np.unique(np.round(v, weld_decimals), axis=0, return_inverse=True)
        inv = inv.reshape(-1)
    n = face_normals(v, f)
    vn = np.zeros((int(inv.max(initial=-1)) + 1, 3))
    for k in range(3):
        np.add.at(vn, inv[f[:, k]], n)
    vn = vn[inv]
    nn = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.where(nn > 1e-20, vn / np.maximum(nn, 1e-20), np.asarray(default, np.float64))


def point_triangle_distance(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(...,) exact distance from points P (..., 3) to triangles (A, B, C) (..., 3 each;
    broadcast), to :func:`point_triangle_closest`."""
    return np.linalg.norm(P - point_triangle_closest(P, A, B, C), axis=-1)


def point_triangle_closest(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(..., 3) the closest point to P (..., 3) of each triangle (A, B, C) (..., 3 each;
    broadcast), by Ericson, Real-Time Collision Detection 5.1.5."""
    ab, ac, ap = B - A, C - A, P - A
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = P - B
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = P - C
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    den = np.where(np.abs(va + vb + vc) > 1e-30, va + vb + vc, 1e-30)
    v = vb / den
    w = vc / den
    Q = A + ab * v[..., None] + ac * w[..., None]                          # interior
    # edge and vertex regions, in reverse priority so the earlier ones win
    t = np.clip((d4 - d3) / np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) + (d5 - d6), 1e-30), 0, 1)
    Q = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[..., None], B + (C - B) * t[..., None], Q)
    t = np.clip(d2 / np.where(d2 - d6 != 0, d2 - d6, 1e-30), 0, 1)
    Q = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[..., None], A + ac * t[..., None], Q)
    t = np.clip(d1 / np.where(d1 - d3 != 0, d1 - d3, 1e-30), 0, 1)
    Q = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[..., None], A + ab * t[..., None], Q)
    Q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], C, Q)
    Q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], B, Q)
    Q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], A, Q)
    return Q


def _candidate_triangles(points, vertices, faces, k: int):
    """(P (N, 3), V, F, the ``k`` triangles with the nearest centroids to each point (N, k)),
    found by scipy's cKDTree."""
    from scipy.spatial import cKDTree

    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    P = np.asarray(points, np.float64).reshape(-1, 3)
    k = int(min(k, len(F)))
    _, nn = cKDTree(V[F].mean(1)).query(P, k=k)
    return P, V, F, np.asarray(nn).reshape(len(P), k)


def surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> np.ndarray:
    """(N,) distance from points (N, 3) to a triangle surface (vertices, faces): exact
    against the ``k`` triangles with the nearest centroids (exact on a regular mesh, an
    upper bound otherwise)."""
    P, V, F, nn = _candidate_triangles(points, vertices, faces, k)
    return point_triangle_distance(P[:, None, :], V[F[nn, 0]], V[F[nn, 1]], V[F[nn, 2]]).min(1)


def closest_surface_points(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                           k: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest points of a triangle surface (vertices, faces) to ``points`` (N, 3), among
    the ``k`` triangles with the nearest centroids, as in :func:`surface_distance`:
    ``(closest (N, 3), triangle index (N,), barycentric coordinates (N, 3))``. (trimesh's
    ``closest_point`` needs rtree, which vhr does not install.)"""
    import trimesh

    P, V, F, nn = _candidate_triangles(points, vertices, faces, k)
    Q = point_triangle_closest(P[:, None, :], V[F[nn, 0]], V[F[nn, 1]], V[F[nn, 2]])      # (N, k, 3)
    best = np.argmin(np.linalg.norm(P[:, None, :] - Q, axis=-1), axis=1)
    rows = np.arange(len(P))
    tri, Qb = nn[rows, best], Q[rows, best]
    bary = trimesh.triangles.points_to_barycentric(V[F[tri]], Qb)
    return Qb, tri, bary
