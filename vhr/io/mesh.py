"""User meshes (OBJ/PLY with UVs) as renderable parts."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vhr.errors import InputError
from vhr.io.images import srgb_decode
from vhr.mesh import Material, RenderPart

UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}   # a mesh file's length unit -> metres


def units_scale(units: str | None, where: str = "subject", param: str = "--units") -> float:
    """Metres per unit of a mesh file: ``mm`` 0.001, ``cm`` 0.01, ``m`` (or None) 1."""
    if units is None:
        return 1.0
    if units not in UNITS:
        raise InputError(f"{where}: '{param}' must be one of {', '.join(UNITS)}, got {units!r}")
    return UNITS[units]


def load_render_part(path: str | os.PathLike, albedo: str | os.PathLike | None = None, name: str = "subject",
                     scale: float = 1.0, kind: str = "skin") -> RenderPart:
    """Load an OBJ/PLY with per-vertex (or per-corner) UVs and an albedo texture.

    albedo: an image path (sRGB PNG/JPEG, linear EXR); default: the mesh's own material
    image if it has one. The mesh must have UVs. ``scale`` converts its units to metres.
    """
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise InputError(f"subject: 'path' must be an existing OBJ/PLY file, got {str(p)!r}")
    if p.suffix.lower() not in (".obj", ".ply"):
        raise InputError(f"subject: 'path' must be an .obj or .ply file, got {str(p)!r}")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files
        raise InputError(f"subject: could not read mesh {str(p)!r}: {exc}") from exc
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError(f"subject: mesh {str(p)!r} has no UV coordinates; a textured subject needs UVs "
                         "(export the OBJ with 'vt' lines, or give --subject default)")
    if albedo is not None:
        from vhr.io.images import read_image

        tex = read_image(albedo, linear=True)
    else:
        img = getattr(getattr(mesh.visual, "material", None), "image", None)
        if img is None:
            raise InputError(f"subject: mesh {str(p)!r} has no texture image; give one with --albedo")
        tex = srgb_decode(np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0).astype(np.float32)
    return RenderPart(name, np.asarray(mesh.vertices) * scale, np.asarray(mesh.faces), np.asarray(uv),
                      None, Material(kind=kind, albedo=tex))
