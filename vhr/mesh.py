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
    specular: Mitsuba principled ``specular`` (0.5 is F0 = 0.04; skin's F0 of 0.028 is 0.35).
    normal_map: optional (H, W, 3) tangent-space normal map in [0, 1] (bump detail).
    """

    kind: str = "skin"
    albedo: tuple[float, float, float] | np.ndarray = (0.6, 0.45, 0.38)
    roughness: float | np.ndarray = 0.45
    specular: float = 0.35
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
