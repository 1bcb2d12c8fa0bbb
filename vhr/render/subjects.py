"""Resolve the ``--subject`` argument of the CLI into render parts.

``default``: the digital human (``vhr.subject.default_subject()``); ``seed:N`` or
``seed:N:expression``: ``vhr.subject.make(N, expression)``; ``sphere``: a 10 cm
sphere (quick checks); a path: a user OBJ/PLY with UVs and ``--albedo``, in ``--units``
(mm|cm|m) and moved into vhr's frame by ``--align`` (``auto`` or ``landmarks:FILE``;
:mod:`vhr.render.scan`).
"""

from __future__ import annotations

from vhr.errors import InputError
from vhr.mesh import Material, RenderPart


def sphere_parts(radius: float = 0.1) -> list[RenderPart]:
    """A head-sized skin-coloured sphere with a smaller one beside it (casts a shadow)."""
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    b = trimesh.creation.icosphere(subdivisions=3, radius=radius * 0.35)
    b.apply_translation([radius * 1.1, radius * 0.5, radius * 0.6])
    return [RenderPart("sphere", a.vertices, a.faces, material=Material(kind="skin", albedo=(0.62, 0.45, 0.38))),
            RenderPart("ball", b.vertices, b.faces, material=Material(kind="diffuse", albedo=(0.7, 0.7, 0.7)))]


def is_mesh_spec(spec: str) -> bool:
    """Whether a ``--subject`` spec names a mesh file (not default, sphere or seed:...)."""
    spec = str(spec)
    return not (spec in ("default", "sphere") or spec.startswith("seed:"))


def check_scan_flags(spec: str, albedo=None, units=None, align=None) -> None:
    """``--albedo``, ``--units`` and ``--align`` apply to a mesh subject only (an InputError
    naming the flag otherwise)."""
    if is_mesh_spec(spec):
        return
    for flag, val in (("--units", units), ("--align", None if align == "none" else align), ("--albedo", albedo)):
        if val is not None:
            raise InputError(f"subject: '{flag}' applies to a mesh subject (an OBJ/PLY path), not to --subject {spec}")


def resolve_subject(spec: str = "default", albedo: str | None = None, texture_res: int = 512,
                    units: str | None = None, align: str | None = None):
    """(parts, info dict for manifests) of a subject spec; ``units`` and ``align`` apply to
    mesh files only (:func:`vhr.render.scan.load_scan`)."""
    spec = str(spec)
    check_scan_flags(spec, albedo, units, align)
    if spec == "sphere":
        return sphere_parts(), {"kind": "sphere"}
    if spec == "default" or spec.startswith("seed:"):
        import vhr.subject as subject  # builds the MakeHuman template on first use

        if spec == "default":
            subj = subject.make(0, "neutral", texture_res=texture_res)
            return subj.render_parts(), {"kind": "digital-human", "seed": 0, "expression": "neutral"}
        bits = spec.split(":")
        if len(bits) not in (2, 3) or not bits[1].lstrip("-").isdigit():
            raise InputError(f"subject: 'subject' must be default, sphere, seed:<int>[:<expression>] or a mesh path, got {spec!r}")
        expr = bits[2] if len(bits) == 3 else "neutral"
        subj = subject.make(int(bits[1]), expr, texture_res=texture_res)
        return subj.render_parts(), {"kind": "digital-human", "seed": int(bits[1]), "expression": expr}
    from vhr.render.scan import load_scan

    return load_scan(spec, albedo, units=units, align=align)
