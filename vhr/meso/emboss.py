"""Embossing a displacement map onto a base mesh and displacement -> normal maps (seed 4.2, 4.7).

Seed 4.2: "the inferred displacement is applied on the given base mesh to get the final
geometry with fine-scale details"; 4.7 compares normal maps "converted from the output
displacement map".

Conventions: UVs in [0, 1]^2 with the origin at the bottom-left (OBJ), so texel row
``r = (1 - v) H - 0.5``, column ``c = u W - 0.5``; displacement in mm along the unit vertex
normal, mesh positions in metres (``units_per_mm = 1e-3``). Tangent-space normal maps are
OpenGL style (+X = +u, +Y = +v, +Z out of the surface), stored as ``(n + 1) / 2``.

Vertex normals are :func:`vhr.mesh.vertex_normals` (area-weighted, UV-seam copies welded,
zero for a vertex in no face) and the map lookup :func:`vhr.io.images.sample_uv`.

The normal from a height map D (mm) on texels of ``texel_mm``:
``n ~ (-dD/du, -dD/dv, 1)`` with ``dD/du = dD/dcol / texel_mm`` and ``dD/dv = -dD/drow /
texel_mm`` (rows go down, v goes up), derivatives by central differences, one-sided at the
borders (as ``numpy.gradient``). :func:`normal_map`, :func:`normal_map_torch` and
:func:`normal_map_drjit` compute the same thing in numpy, torch and Dr.Jit; the Dr.Jit one
takes a torch tensor through ``@dr.wrap(source='torch', target='drjit')`` so a network's
displacement output can be handed to Dr.Jit with gradients flowing back to torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr import backend
from vhr.errors import check
from vhr.io.images import sample_uv
from vhr.mesh import vertex_normals
from vhr.meso.texture2disp import _torch


def uv_texel_edge(faces: np.ndarray, uvs: np.ndarray, res: int) -> float:
    """Longest triangle edge in UV space, in texels of a ``res`` x ``res`` map."""
    f = np.asarray(faces, dtype=np.int64)
    uv = np.asarray(uvs, dtype=np.float64)
    e = np.concatenate([uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 1]], uv[f[:, 0]] - uv[f[:, 2]]])
    return float(np.linalg.norm(e, axis=1).max() * res) if len(f) else 0.0


def subdivide(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, res: int | None = None,
              levels: int | None = None, max_faces: int = 20_000_000):
    """Uniform midpoint subdivision (trimesh) with UVs interpolated linearly.

    Either ``levels`` times, or (``res`` given) until the longest UV edge is at most one
    texel of a ``res`` x ``res`` map (the dense tessellation of 4.2). Refuses to go beyond
    ``max_faces``. Returns (vertices (V', 3), faces (F', 3), uvs (V', 2), levels used).
    """
    import trimesh.remesh  # lazy, as everywhere in vhr.meso: keeps the package import light

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    uv = np.asarray(uvs, dtype=np.float64)
    check(v.ndim == 2 and v.shape[1] == 3, "subdivide()", "vertices", "(V, 3)", v.shape)
    check(f.ndim == 2 and f.shape[1] == 3, "subdivide()", "faces", "(F, 3)", f.shape)
    check(uv.shape == (len(v), 2), "subdivide()", "uvs", f"({len(v)}, 2)", uv.shape)
    check((res is None) != (levels is None), "subdivide()", "res/levels", "exactly one of them given",
          (res, levels))
    done = 0
    while True:
        if levels is not None and done >= levels:
            break
        if res is not None and uv_texel_edge(f, uv, res) <= 1.0:
            break
        check(len(f) * 4 <= max_faces, "subdivide()", "max_faces",
              f">= {len(f) * 4} for another level (level {done + 1})", max_faces)
        v, f, attr = trimesh.remesh.subdivide(v, f, vertex_attributes={"uv": uv})
        uv = np.asarray(attr["uv"], dtype=np.float64)
        done += 1
    return v, f, uv, done


@dataclass(frozen=True, eq=False)
class EmbossedMesh:
    """A displaced mesh (4.2).

    Attributes
    ----------
    vertices: (V, 3) float64 displaced positions (metres).
    faces: (F, 3) int64 triangles.
    uvs: (V, 2) float64 UVs.
    displacement_mm: (V,) the displacement applied at each vertex.
    levels: subdivision levels used.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    displacement_mm: np.ndarray
    levels: int


def emboss(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, disp_mm: np.ndarray,
           levels: int | None = None, units_per_mm: float = 1e-3, max_faces: int = 20_000_000) -> EmbossedMesh:
    """Displace a mesh along its vertex normals by an (H, W) displacement map in mm (4.2).

    The mesh is subdivided first: ``levels`` times, or by default until every UV edge is at
    most one texel of the map (so every texel is sampled). The map is sampled bilinearly at
    the vertex UVs; normals are those of the subdivided, undisplaced mesh, welded across UV
    seams (no cracks).
    """
    d = np.asarray(disp_mm, dtype=np.float64)
    check(d.ndim == 2, "emboss()", "disp_mm", "an (H, W) map", d.shape)
    check(bool(np.isfinite(d).all()), "emboss()", "disp_mm", "finite", "NaN/Inf")
    res = None if levels is not None else max(d.shape)
    v, f, uv, done = subdivide(vertices, faces, uvs, res=res, levels=levels, max_faces=max_faces)
    n = vertex_normals(v, f, default=(0.0, 0.0, 0.0), weld_decimals=9)  # UV-seam copies welded
    h = sample_uv(d, uv)
    return EmbossedMesh(vertices=v + n * (h * units_per_mm)[:, None], faces=f, uvs=uv,
                        displacement_mm=h, levels=done)


def _grad_np(d: np.ndarray, axis: int) -> np.ndarray:
    n = d.shape[axis]
    if n < 2:
        return np.zeros_like(d)
    return np.gradient(d, axis=axis)


def normal_map(disp_mm: np.ndarray, texel_mm: float, encoded: bool = True) -> np.ndarray:
    """Tangent-space normal map (H, W, 3) of an (H, W) displacement map (mm) on texels of
    ``texel_mm`` (see the module docstring); in [0, 1] when ``encoded``, else unit vectors."""
    d = np.asarray(disp_mm, dtype=np.float64)
    check(d.ndim == 2, "normal_map()", "disp_mm", "an (H, W) map", d.shape)
    check(texel_mm > 0, "normal_map()", "texel_mm", "> 0", texel_mm)
    gx = _grad_np(d, 1) / texel_mm
    gr = _grad_np(d, 0) / texel_mm
    n = np.stack([-gx, gr, np.ones_like(d)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return ((n + 1) * 0.5 if encoded else n).astype(np.float32)


def angular_error_deg(n_a: np.ndarray, n_b: np.ndarray, encoded: bool = True,
                      mask: np.ndarray | None = None) -> np.ndarray:
    """Per-texel angle (degrees) between two (H, W, 3) normal maps (``encoded``: in [0, 1]).

    Returns (H, W) degrees, NaN outside ``mask`` if one is given.
    """
    a = np.asarray(n_a, dtype=np.float64)
    b = np.asarray(n_b, dtype=np.float64)
    check(a.shape == b.shape and a.ndim == 3 and a.shape[2] == 3, "angular_error_deg()", "n_a, n_b",
          "two (H, W, 3) maps of one shape", (a.shape, b.shape))
    if encoded:
        a = a * 2 - 1
        b = b * 2 - 1
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-30)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-30)
    # atan2(|a x b|, a.b) is accurate at small angles, unlike arccos
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))
    if mask is not None:
        ang = np.where(np.asarray(mask, dtype=bool), ang, np.nan)
    return ang


def _neighbours(n: int):
    """Index arrays (minus, plus) and the texel distance between them for numpy.gradient's scheme."""
    i = np.arange(n)
    lo = np.maximum(i - 1, 0)
    hi = np.minimum(i + 1, n - 1)
    return lo, hi, np.maximum(hi - lo, 1).astype(np.float64)


def normal_map_torch(disp, texel_mm: float):
    """Torch version of :func:`normal_map` (unit vectors, not encoded): (H, W) -> (H, W, 3)."""
    torch = _torch()
    check(disp.ndim == 2, "normal_map_torch()", "disp", "an (H, W) tensor", tuple(disp.shape))
    H, W = disp.shape
    lo_c, hi_c, dc = _neighbours(W)
    lo_r, hi_r, dr_ = _neighbours(H)
    t = lambda a, dt=torch.long: torch.as_tensor(a, dtype=dt, device=disp.device)  # noqa: E731
    gx = (disp[:, t(hi_c)] - disp[:, t(lo_c)]) / (t(dc, disp.dtype)[None, :] * texel_mm)
    gr = (disp[t(hi_r), :] - disp[t(lo_r), :]) / (t(dr_, disp.dtype)[:, None] * texel_mm)
    n = torch.stack([-gx, gr, torch.ones_like(disp)], dim=-1)
    return n / torch.linalg.norm(n, dim=-1, keepdim=True)


def normal_map_drjit(disp, texel_mm: float):
    """:func:`normal_map_torch` computed by Dr.Jit: a torch (H, W) tensor goes in through
    ``dr.wrap(source='torch', target='drjit')``; gradients flow back to torch.

    Calls :func:`vhr.backend.init` (the Mitsuba variant picks the Dr.Jit backend).
    """
    backend.init()
    import drjit as dr  # lazy: after backend.init() has picked the Mitsuba variant

    _torch()
    check(disp.ndim == 2, "normal_map_drjit()", "disp", "an (H, W) tensor", tuple(disp.shape))
    H, W = (int(s) for s in disp.shape)
    lo_c, hi_c, dc = _neighbours(W)
    lo_r, hi_r, dr_ = _neighbours(H)
    r, c = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    idx = {
        "xp": (r * W + hi_c[c]).ravel(), "xm": (r * W + lo_c[c]).ravel(),
        "yp": (hi_r[r] * W + c).ravel(), "ym": (lo_r[r] * W + c).ravel(),
    }
    inv_dx = (1.0 / (dc[c] * texel_mm)).ravel()
    inv_dy = (1.0 / (dr_[r] * texel_mm)).ravel()

    @dr.wrap(source="torch", target="drjit")
    def _normals(d):
        Float = type(d.array)
        m = dr.backend_v(d.array)
        UInt = dr.llvm.ad.UInt32 if m == dr.JitBackend.LLVM else dr.cuda.ad.UInt32
        a = d.array
        g = lambda k: dr.gather(Float, a, UInt(idx[k].astype(np.uint32)))  # noqa: E731
        gx = (g("xp") - g("xm")) * Float(inv_dx)
        gy = (g("yp") - g("ym")) * Float(inv_dy)
        inv = dr.rsqrt(gx * gx + gy * gy + 1)
        out = dr.zeros(Float, 3 * H * W)
        base = dr.arange(UInt, H * W) * 3
        dr.scatter(out, -gx * inv, base)
        dr.scatter(out, gy * inv, base + 1)
        dr.scatter(out, inv, base + 2)
        Tensor = type(d)
        return Tensor(out, (H, W, 3))

    return _normals(disp)
