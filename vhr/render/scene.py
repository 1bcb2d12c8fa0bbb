"""Assemble Mitsuba scenes from (subject parts, dome + LED weights or HDRI, camera).

The LEDs are ``disk`` shapes with ``area`` emitters, facing the centre, radius
``dome.led_radius``; an LED's radiance is ``dome.led_radiance`` times its pattern weight.
Only LEDs that are on are instantiated (every live emitter costs time: mitsuba3 #1883).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vhr import backend
from vhr.errors import InputError, check
from vhr.mesh import Material, RenderPart, specular_blend
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome

_SERIAL_LOAD_LEDS = 64  # scenes with at least this many LEDs are loaded serially


def _texture(arr: np.ndarray, raw: bool = True) -> dict:
    """A ``bitmap`` texture of an (H, W[, C]) array whose row 0 is at v = 1 (the OBJ
    convention of :class:`~vhr.mesh.Material`); Mitsuba's bitmap puts row 0 at v = 0, so
    the rows are flipped here, once, for every texture vhr hands to Mitsuba."""
    import mitsuba as mi

    a = np.array(np.asarray(arr, dtype=np.float32)[::-1], order="C")  # a writable copy (nanobind)
    return {"type": "bitmap", "bitmap": mi.Bitmap(a), "raw": raw, "filter_type": "bilinear", "wrap_mode": "clamp"}


def material_to_bsdf(mat: Material) -> dict:
    """Mitsuba BSDF dict of a :class:`~vhr.mesh.Material`.

    "skin": ``principled`` (Lambertian-like diffuse base with the albedo texture plus a
    GGX specular lobe of the given roughness and specular level); subsurface scattering
    is left out because the one-pass OLAT integrator and the seed's inverse problems
    work on direct illumination. "glossy": principled with a smoother lobe (eyes,
    teeth). "diffuse": ``diffuse``. "mirror": a perfect ``conductor`` (light probes).
    A normal map wraps the BSDF in ``normalmap``.
    """
    import mitsuba as mi

    alb = np.asarray(mat.albedo)
    base = _texture(alb) if alb.ndim == 3 else {"type": "rgb", "value": [float(x) for x in alb]}
    if mat.kind == "mirror":
        bsdf: dict = {"type": "conductor", "material": "none"}
    elif mat.kind == "diffuse":
        bsdf = {"type": "diffuse", "reflectance": base}
    else:
        rough = mat.roughness
        r = _texture(np.asarray(rough, dtype=np.float32)[..., None] if np.ndim(rough) == 2 else rough) \
            if np.ndim(rough) >= 2 else float(rough if mat.kind == "skin" else min(float(rough), 0.15))
        blend = specular_blend(mat.specular)
        if blend is None:
            bsdf = {"type": "principled", "base_color": base, "roughness": r,
                    "specular": float(np.mean(mat.specular)), "metallic": 0.0}
        else:
            lo, hi, wgt = blend
            bsdf = {"type": "blendbsdf", "weight": _texture(wgt),
                    "lobe_lo": {"type": "principled", "base_color": base, "roughness": r, "specular": lo, "metallic": 0.0},
                    "lobe_hi": {"type": "principled", "base_color": base, "roughness": r, "specular": hi, "metallic": 0.0}}
    if mat.normal_map is not None:
        bsdf = {"type": "normalmap", "normalmap": _texture(mat.normal_map), "bsdf": bsdf}
    return mi.load_dict(bsdf)


def part_to_mesh(part: RenderPart):
    """An ``mi.Mesh`` with the part's arrays and BSDF."""
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = material_to_bsdf(part.material)
    has_uv = part.uvs is not None
    has_n = part.normals is not None
    mesh = mi.Mesh(part.name, len(part.vertices), len(part.faces), props, has_n, has_uv)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(part.vertices.ravel())
    params["faces"] = mi.UInt(part.faces.astype(np.uint32).ravel())
    if has_uv:
        params["vertex_texcoords"] = mi.Float(part.uvs.ravel())
    if has_n:
        params["vertex_normals"] = mi.Float(part.normals.ravel())
    params.update()
    return mesh


def led_shape(dome: Dome, i: int, rgb) -> dict:
    """The disk emitter dict of LED ``i`` with linear radiance ``rgb``."""
    import mitsuba as mi

    p = dome.led_positions[i]
    up = [0.0, 1.0, 0.0] if abs(dome.led_directions[i][1]) < 0.99 else [1.0, 0.0, 0.0]
    to_world = mi.ScalarTransform4f().look_at(origin=p.tolist(), target=[0.0, 0.0, 0.0], up=up) @ \
        mi.ScalarTransform4f().scale([dome.led_radius, dome.led_radius, 1.0])
    # emitter sampling proportional to the LED's power: under a pattern, bright LEDs get
    # the shadow rays (mitsuba3 PR #721); all LEDs share one disk size, so radiance it is
    weight = float(np.mean(rgb))
    return {"type": "disk", "to_world": to_world,
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [float(x) for x in rgb]},
                        "sampling_weight": max(weight, 1e-12)}}


def check_parts(parts: Sequence[RenderPart], where: str) -> list[RenderPart]:
    parts = list(parts)
    if not parts or not all(isinstance(p, RenderPart) for p in parts):
        raise InputError(f"{where}: 'parts' must be a non-empty list of vhr.mesh.RenderPart")
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: 'parts' names must be unique, got {names}")
    return parts


def build_scene(parts: Sequence[RenderPart], camera: Camera, *, dome: Dome | None = None,
                led_weights: np.ndarray | None = None, envmap: dict | None = None,
                integrator: dict | None = None, spp: int = 16, seed: int = 0,
                rfilter: str = "gaussian", pixel_format: str = "rgb", extra: dict | None = None,
                sampler: str = "independent"):
    """Load a Mitsuba scene; return ``(scene, led_of_emitter)``.

    led_weights: (N, 3) per-LED radiance multipliers (0 = off, LED not instantiated).
    led_of_emitter: (E,) the LED index of each of ``scene.emitters()`` (-1 for others).
    sampler: Mitsuba sampler plugin ("independent", "stratified", "multijitter", "ldsampler", ...).
    """
    mi = backend.init()
    where = "build_scene()"
    check(int(spp) >= 1, where, "spp", ">= 1", spp)
    parts = check_parts(parts, where)
    d: dict = {"type": "scene"}
    for p in parts:
        d[f"part_{p.name}"] = part_to_mesh(p)
    leds = np.zeros(0, dtype=np.int64)
    if dome is not None and led_weights is not None:
        w = np.asarray(led_weights, dtype=np.float64)
        check(w.shape == (dome.n_leds, 3), where, "led_weights", f"shape ({dome.n_leds}, 3)", w.shape)
        leds = np.flatnonzero(w.max(axis=1) > 0)
        for i in leds:
            d[f"led_{i:04d}"] = led_shape(dome, int(i), w[i] * dome.led_radiance)
    if envmap is not None:
        d["envmap"] = envmap
    d["integrator"] = integrator or {"type": "direct", "hide_emitters": True}
    d["sensor"] = camera.to_mitsuba(spp=spp, rfilter=rfilter, pixel_format=pixel_format, seed=seed, sampler=sampler)
    if extra:
        d.update(extra)
    # Mitsuba's parallel loader spends more on scheduling than on one small disk, so a
    # dome's hundreds of LEDs load faster serially (the parts' meshes and BSDFs are objects
    # already; benchmarks/olat_render.py prints the build time)
    scene = mi.load_dict(d, parallel=len(leds) < _SERIAL_LOAD_LEDS)
    led_of_emitter = np.full(len(scene.emitters()), -1, dtype=np.int64)
    if len(leds):
        ks, centres = [], []
        for k, em in enumerate(scene.emitters()):
            shape = em.get_shape()
            if shape is not None:
                ks.append(k)
                centres.append(np.array(shape.bbox().center(), dtype=np.float64).reshape(3))
        if ks:  # nearest LED of each disk's centre, all at once
            pos = dome.led_positions[leds]
            c = np.asarray(centres)
            d2 = (c * c).sum(1)[:, None] - 2.0 * c @ pos.T + (pos * pos).sum(1)[None, :]
            led_of_emitter[ks] = leds[np.argmin(d2, axis=1)]
    return scene, led_of_emitter
