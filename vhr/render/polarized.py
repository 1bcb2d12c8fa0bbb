"""Polarized spherical-gradient capture in the simulator (Ma et al. 2007; Ghosh et al. 2011).

A light stage separates specular from diffuse reflection with linear polarizers on the
lights and on the cameras: a specular (surface) reflection keeps the polarization the
lights give it, the subsurface-scattered diffuse light leaves depolarized. This module
renders that capture with Mitsuba's polarized variants (``*_mono_polarized`` by default:
monochrome, the luminance of vhr's RGB albedo and lights, as the capture rig's monochrome
cameras see it; ``spectral`` renders ``*_spectral_polarized`` and takes the luminance).

**The arrangement** (:data:`ARRANGEMENTS`):

- ``ghosh2011`` (default, multi-view): every LED's polarizer is aligned with the line of
  longitude (meridian about +Y, the dome's up) through it; every camera's analyser is
  fixed: *parallel* passes the camera's vertical, *cross* its horizontal. The pattern is
  symmetric about the vertical axis, so what it does to the specular reflection is the
  same for every camera at one elevation (Ghosh et al. 2011's view independence for
  cameras around the equator); it is exact (no specular in the cross image) for lights
  on the camera's horizon and on its vertical plane, approximate elsewhere
  (:func:`specular_leak`). ``pair_by="lights"`` makes the pair as Ghosh et al. 2011 do,
  with the cameras' analysers fixed vertical and the LEDs switched from the longitude
  pattern (parallel) to the latitude pattern (cross, polarizers along the parallels):
  two renders per pair; on a mirror the same images as turning the analyser.
- ``ma2007`` (single view): every LED's polarizer is set so that its mirror reflection
  towards one camera is polarized along that camera's vertical (Ma et al. 2007): exact
  for that camera only. Rendering a rig with it re-derives the pattern for each camera,
  which a real stage cannot do for several cameras at once.
- ``circular`` (an alternative, not Ghosh's): right circular polarizers on the LEDs (a
  linear polarizer and a quarter-wave plate) and circular analysers on the cameras:
  cross passes the LEDs' handedness, ``(S0 + S3) / 2``, parallel the other. An ideal
  mirror reverses the handedness at any angle, so its cross image is black for every
  camera; a dielectric beyond Brewster's angle keeps it, so much of skin's grazing
  specular reflection lands in the cross image. Method "emitter" only.

**The camera side is done in post** from one Stokes-vector render (Mitsuba's ``stokes``
integrator; S1 > 0 is polarized along the image's x axis, S2 > 0 along the diagonal
half-way to the image's up): a linear analyser at angle theta from the image x axis
passes ``(S0 + S1 cos 2 theta + S2 sin 2 theta) / 2`` (:func:`analyse`). One render
gives both images of a pair, and parallel + cross = S0 exactly.

**The LED side**, two methods that agree (tests/test_polarized.py):

- ``emitter`` (default): the ``vhr_polarized_sphere`` plugin (``plugins/polarized_sphere.py``),
  the continuous limit of the dome's LEDs behind their polarizers, for patterns linear in
  the LED direction (the gradients x, y, z and full): smooth, sampled over the sphere,
  Mitsuba's ``direct`` integrator;
- ``sheets``: the dome's LED disks with a Mitsuba ``polarizer`` rectangle in front of each
  LED that is on, rendered by ``volpath`` (which passes shadow rays through the sheets):
  any pattern, slower and noisier.

**Materials** (:func:`polarized_bsdf`): skin is Mitsuba's ``pplastic`` (a depolarizing
diffuse base under a polarizing GGX dielectric interface; alpha = roughness^2, the
interface's index from the skin's F0 = 0.08 x specular, a specular map as the
``specular_reflectance`` scale), eyes and teeth the same with a smoother lobe, "diffuse"
stays ``diffuse`` (depolarizing), "mirror" is an ideal conductor (a perfect electric
conductor, real index 1e4: it keeps the polarization of every mirror reflection; Mitsuba's
``conductor`` ``none`` has s/p phase shifts that make linear light elliptical).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhr import backend
from vhr.errors import InputError, check
from vhr.mesh import Material, RenderPart, specular_blend
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import GRADIENT_AXES, Pattern

ARRANGEMENTS = ("ghosh2011", "ma2007", "circular")
LINEAR = ("ghosh2011", "ma2007")
METHODS = ("emitter", "sheets")
PAIR_BY = ("analyser", "lights")
SPECTRA = ("mono", "spectral")
SAMPLERS = ("independent", "multijitter", "ldsampler", "stratified", "orthogonal")
#: Mitsuba's luminance weights (``mi.luminance``): how mono variants read RGB inputs.
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])
#: Index of refraction of the ideal conductor used for "mirror" materials.
PEC_ETA = 1.0e4
_VARIANT_HINT = ("the polarized Mitsuba variants ship in the mitsuba wheel (pip install mitsuba==3.9.1 "
                 "has llvm_ad_mono_polarized and llvm_ad_spectral_polarized)")


@dataclass(frozen=True)
class PolarizedSettings:
    """How a polarized capture is rendered.

    arrangement: "ghosh2011" (LED polarizers along lines of longitude, fixed vertical /
        horizontal analysers; multi-view) or "ma2007" (per-camera exact; single view).
    method: "emitter" (continuous polarized sphere plugin; gradient and full patterns) or
        "sheets" (LED disks behind Mitsuba ``polarizer`` rectangles, ``volpath``).
    spectrum: "mono" (``*_mono_polarized``) or "spectral" (``*_spectral_polarized``,
        luminance of the result).
    pair_by: "analyser" (one Stokes render, the analyser turned from vertical to
        horizontal) or "lights" (ghosh2011 only: fixed vertical analysers, the LEDs switched
        from longitude to latitude polarizers; two renders).
    spp, seed: samples per pixel, sampler seed. rfilter: the film's reconstruction filter.
    sampler: Mitsuba sampler ("independent"; "multijitter", "ldsampler", "stratified" or
        "orthogonal" stratify the samples: for the smooth gradient patterns a scan's ratio
        normals get less noise at equal spp, e.g. 6.4 instead of 10.4 degrees median on a
        Lambertian sphere at 16 spp with "multijitter", which wants a square spp).
    transmittance: the LED polarizers' transmission of the light they pass, in (0, 1];
        the polarizer passes ``transmittance / 2`` of unpolarized light.
    """

    arrangement: str = "ghosh2011"
    method: str = "emitter"
    pair_by: str = "analyser"
    spectrum: str = "mono"
    spp: int = 16
    seed: int = 0
    rfilter: str = "box"
    transmittance: float = 1.0
    sampler: str = "independent"

    def __post_init__(self) -> None:
        where = "PolarizedSettings()"
        check(self.arrangement in ARRANGEMENTS, where, "arrangement", f"one of {ARRANGEMENTS}", self.arrangement)
        check(self.method in METHODS, where, "method", f"one of {METHODS}", self.method)
        check(self.pair_by in PAIR_BY, where, "pair_by", f"one of {PAIR_BY}", self.pair_by)
        check(self.pair_by == "analyser" or self.arrangement == "ghosh2011", where, "pair_by",
              f"'analyser' for arrangement {self.arrangement!r} (only ghosh2011 has an orthogonal LED pattern)",
              self.pair_by)
        check(self.arrangement != "circular" or self.method == "emitter", where, "method",
              "'emitter' for arrangement 'circular'", self.method)
        check(self.spectrum in SPECTRA, where, "spectrum", f"one of {SPECTRA}", self.spectrum)
        check(int(self.spp) >= 1, where, "spp", ">= 1", self.spp)
        check(0.0 < float(self.transmittance) <= 1.0, where, "transmittance", "in (0, 1]", self.transmittance)
        check(self.sampler in SAMPLERS, where, "sampler", f"one of {SAMPLERS}", self.sampler)

    @property
    def led_transmission(self) -> float:
        """Fraction of an LED's unpolarized light its polarizer passes."""
        return 0.5 * float(self.transmittance)


@dataclass(frozen=True, eq=False)
class PolarizedImages:
    """One camera's polarized pair under one pattern.

    stokes: (H, W, 4) float32 linear Stokes vector (S0, S1, S2, S3) in the camera's frame
        (S1 > 0: polarized along the image x axis); with ``pair_by="lights"`` the
        longitude pattern's, and stokes_cross (H, W, 4) the latitude pattern's (else None).
    parallel, cross: (H, W) float32, the analyser passing the camera's vertical and its
        horizontal (:func:`analyse` at 90 and 0 degrees; parallel + cross = S0), or with
        ``pair_by="lights"`` the vertical analyser under the longitude and the latitude pattern.
    pattern: the pattern's name; settings: how it was rendered; seconds: render time.
    """

    stokes: np.ndarray
    parallel: np.ndarray
    cross: np.ndarray
    pattern: str
    settings: PolarizedSettings = field(default_factory=PolarizedSettings)
    seconds: float = 0.0
    stokes_cross: np.ndarray | None = None

    @property
    def total(self) -> np.ndarray:
        """(H, W) parallel + cross (= S0)."""
        return self.parallel + self.cross


# -- the camera side ----------------------------------------------------------------------------
def analyse(stokes: np.ndarray, theta_deg: float) -> np.ndarray:
    """(...) intensity behind an ideal linear analyser at ``theta_deg`` from the image x axis
    (towards the image's up), from a (..., 4) Stokes image: (S0 + S1 cos 2t + S2 sin 2t) / 2."""
    s = np.asarray(stokes)
    check(s.ndim >= 1 and s.shape[-1] == 4, "analyse()", "stokes", "a (..., 4) Stokes array", s.shape)
    t = np.radians(float(theta_deg))
    return 0.5 * (s[..., 0] + s[..., 1] * np.cos(2 * t) + s[..., 2] * np.sin(2 * t))


#: The analyser angles (degrees from the image x axis) of the pairs: parallel passes the
#: camera's vertical (the LED light's polarization after a mirror reflection towards an
#: equatorial camera), cross its horizontal.
PARALLEL_DEG = 90.0
CROSS_DEG = 0.0


# -- the LED side --------------------------------------------------------------------------------
def camera_view_up(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(3,) unit direction from the origin (the subject) to the camera and (3,) the camera's
    up vector in the world (minus the OpenCV y axis), made orthogonal to it."""
    v = camera.center / max(float(np.linalg.norm(camera.center)), 1e-12)
    up = -np.asarray(camera.R[1], dtype=np.float64)
    up = up - (up @ v) * v
    return v, up / max(float(np.linalg.norm(up)), 1e-12)


def led_polarizer_axes(directions: np.ndarray, arrangement: str = "ghosh2011", camera: Camera | None = None,
                       latitude: bool = False) -> np.ndarray:
    """(N, 3) unit transmission axes of the polarizers in front of lights at the (N, 3) unit
    ``directions`` (from the subject), each orthogonal to its direction.

    ghosh2011: the meridian (line of longitude about +Y) through the light (with
    ``latitude``: the parallel, +Y x direction, Ghosh 2011's second pattern); ma2007: the
    mirror image of ``camera``'s up vector in the half vector between light and camera
    (Ma et al. 2007), so a mirror reflection towards that camera is vertically polarized.
    At the poles (and opposite the ma2007 camera) the axis is undefined; any is returned.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    check(arrangement in LINEAR, "led_polarizer_axes()", "arrangement", f"one of {LINEAR} (linear polarizers)", arrangement)
    if arrangement == "ma2007":
        check(camera is not None, "led_polarizer_axes()", "camera", "a Camera for arrangement 'ma2007'", None)
        v, u = camera_view_up(camera)
        h = d + v
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        a = u[None] - 2.0 * (h @ u)[:, None] * h
    elif latitude:
        a = np.cross([0.0, 1.0, 0.0], d)
    else:
        a = np.array([0.0, 1.0, 0.0])[None] - d[:, 1:2] * d
    n = np.linalg.norm(a, axis=1, keepdims=True)
    alt = np.cross(d, [1.0, 0.0, 0.0])
    alt /= np.maximum(np.linalg.norm(alt, axis=1, keepdims=True), 1e-12)
    return np.where(n > 1e-6, a / np.maximum(n, 1e-12), alt)


def specular_leak(directions: np.ndarray, camera: Camera, arrangement: str = "ghosh2011",
                  reference: Camera | None = None, latitude: bool = False) -> np.ndarray:
    """(N,) fraction of each light's mirror reflection towards ``camera`` that the camera's
    cross image gets (the horizontal analyser; with ``latitude`` the vertical analyser under
    the latitude pattern), for lights at the (N, 3) unit ``directions``.

    Geometric optics of an ideal mirror (the reflected field is the incident one mirrored
    in the half vector; the ideal conductor's s and p waves differ in phase by pi), the
    camera far away (its view direction the same for every point). ``reference``: the
    camera that ma2007's pattern is built for (default ``camera``); ``latitude``: ghosh2011's
    latitude pattern, whose leak into the *vertical* analyser is the same number (mirror
    reflection keeps the two patterns' polarizations orthogonal). 0 where the arrangement
    cancels the specular reflection exactly.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    v, up = camera_view_up(camera)
    a = led_polarizer_axes(d, arrangement, reference or camera, latitude)
    h = d + v
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    e = a - 2.0 * (a * h).sum(1, keepdims=True) * h
    x = np.cross(v, up)
    ex, ey = e @ x, e @ up
    return (ey if latitude else ex) ** 2 / np.maximum(ex**2 + ey**2, 1e-30)


def pattern_linear_fit(dome: Dome, pattern: Pattern, tol: float = 1e-6) -> tuple[float, np.ndarray]:
    """(c0, (3,) c) with the pattern's luminance weights = c0 + c . d over the dome's LEDs
    (the gradients: c0 = 0.5, c = 0.5 e_axis; full: c0 = 1, c = 0); an InputError for a
    pattern that is not linear in the LED direction (OLAT, interview: use method 'sheets')."""
    pattern.check_dome(dome)
    y = pattern.weights @ LUMINANCE
    A = np.c_[np.ones(dome.n_leds), dome.led_directions]
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    if np.abs(A @ coef - y).max() > tol * max(1.0, float(np.abs(y).max())):
        raise InputError(f"render_polarized(): pattern {pattern.name!r} is not linear in the LED direction (the "
                         f"gradients {list(GRADIENT_AXES)} are); method 'emitter' needs one, use method 'sheets'")
    return float(coef[0]), coef[1:]


def continuum_scale(dome: Dome) -> float:
    """Radiance of the continuous sphere equivalent to the dome fully on (same irradiance
    at the centre): n_leds x LED solid angle x LED radiance / 4 pi (1 for vhr's domes)."""
    return float(dome.n_leds * dome.led_solid_angle * dome.led_radiance / (4.0 * np.pi))


# -- variants -------------------------------------------------------------------------------------
def polarized_variant_name(spectrum: str = "mono") -> str:
    """``cuda_ad_<spectrum>_polarized`` when vhr renders on CUDA, else ``llvm_ad_..._polarized``."""
    check(spectrum in SPECTRA, "polarized_variant_name()", "spectrum", f"one of {SPECTRA}", spectrum)
    base = backend.pick_variant()
    return f"{'cuda' if base.startswith('cuda') else 'llvm'}_ad_{spectrum}_polarized"


def use_variant(variant: str):
    """:func:`vhr.backend.use_variant` with the hint naming the polarized variants' wheel."""
    return backend.use_variant(variant, hint=_VARIANT_HINT)


# -- scene assembly -------------------------------------------------------------------------------
def polarized_bsdf(mat: Material) -> dict:
    """A Mitsuba BSDF dict of a :class:`~vhr.mesh.Material` for polarized rendering (see the
    module docstring); also valid in the unpolarized variants (the same reflectance)."""
    from vhr.render.scene import _texture

    alb = np.asarray(mat.albedo)
    base = _texture(alb) if alb.ndim == 3 else {"type": "rgb", "value": [float(x) for x in alb]}
    if mat.kind == "mirror":
        bsdf: dict = {"type": "conductor", "eta": PEC_ETA, "k": 0.0}
    elif mat.kind == "diffuse":
        bsdf = {"type": "diffuse", "reflectance": base}
    else:
        rough = np.asarray(mat.roughness, dtype=np.float32)
        if mat.kind == "glossy":
            rough = np.minimum(rough, 0.15)
        alpha = _texture(np.maximum(rough**2, 1e-3)[..., None]) if rough.ndim == 2 else float(max(float(rough) ** 2, 1e-3))
        spec = np.asarray(mat.specular, dtype=np.float32)
        f0 = float(np.clip(0.08 * float(np.mean(spec)), 1e-4, 0.5))
        ior = (1.0 + np.sqrt(f0)) / (1.0 - np.sqrt(f0))
        bsdf = {"type": "pplastic", "diffuse_reflectance": base, "alpha": alpha, "int_ior": float(ior),
                "ext_ior": 1.0}
        if specular_blend(mat.specular) is not None:
            bsdf["specular_reflectance"] = _texture((spec / max(float(np.mean(spec)), 1e-6))[..., None])
    if mat.normal_map is not None:
        bsdf = {"type": "normalmap", "normalmap": _texture(mat.normal_map), "bsdf": bsdf}
    return bsdf


def _mesh(part: RenderPart, bsdf: dict | None = None):
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf or polarized_bsdf(part.material))
    mesh = mi.Mesh(part.name, len(part.vertices), len(part.faces), props, part.normals is not None, part.uvs is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(part.vertices.ravel())
    params["faces"] = mi.UInt(part.faces.astype(np.uint32).ravel())
    if part.uvs is not None:
        params["vertex_texcoords"] = mi.Float(part.uvs.ravel())
    if part.normals is not None:
        params["vertex_normals"] = mi.Float(part.normals.ravel())
    params.update()
    return mesh


def _sheet_frame(p: np.ndarray, n: np.ndarray, a: np.ndarray, half: float) -> list:
    """4x4 to_world of a square of half-size ``half`` at ``p`` with normal ``n`` and local x = ``a``."""
    b = np.cross(n, a)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = a * half, b * half, n, p
    return M.tolist()


def light_dicts(dome: Dome, pattern: Pattern, camera: Camera, settings: PolarizedSettings, polarized: bool = True,
                latitude: bool = False) -> dict:
    """The scene entries of the lights: one ``vhr_polarized_sphere`` (method "emitter") or
    the LED disks that are on, each behind a ``polarizer`` rectangle (method "sheets";
    without the sheets when ``polarized`` is False); ``latitude``: ghosh2011's latitude
    pattern instead of its longitude one."""
    import mitsuba as mi

    if settings.method == "emitter":
        c0, c = pattern_linear_fit(dome, pattern)
        d: dict = {"type": "vhr_polarized_sphere", "c0": c0, "c": mi.ScalarVector3f(*[float(x) for x in c]),
                   "scale": continuum_scale(dome), "transmittance": float(settings.transmittance)}
        if not polarized:
            d["arrangement"] = "none"
        elif settings.arrangement == "circular":
            d["arrangement"] = "circular"
        elif settings.arrangement == "ma2007":
            v, u = camera_view_up(camera)
            d.update(arrangement="view", view=mi.ScalarVector3f(*v.tolist()), up=mi.ScalarVector3f(*u.tolist()))
        else:
            d["arrangement"] = "latitude" if latitude else "longitude"
        return {"light": d}
    pattern.check_dome(dome)
    y = pattern.weights @ LUMINANCE if settings.spectrum == "mono" else None
    on = np.flatnonzero(pattern.weights.max(axis=1) > 0)
    axes = led_polarizer_axes(dome.led_directions[on], settings.arrangement, camera, latitude)
    out: dict = {}
    r = dome.led_radius
    for k, i in enumerate(on):
        w, p = dome.led_directions[i], dome.led_positions[i]
        n = -w
        if y is not None:
            rad = {"type": "spectrum", "value": float(y[i] * dome.led_radiance)} if mi.is_monochromatic else \
                {"type": "rgb", "value": [float(x) * dome.led_radiance for x in pattern.weights[i]]}
        else:
            rad = {"type": "rgb", "value": [float(x) * dome.led_radiance for x in pattern.weights[i]]}
        out[f"led_{i:04d}"] = {"type": "disk", "to_world": mi.ScalarTransform4f(_sheet_frame(p, n, axes[k], r)),
                               "emitter": {"type": "area", "radiance": rad,
                                           "sampling_weight": max(float(pattern.weights[i].mean()), 1e-12)}}
        if polarized:
            out[f"pol_{i:04d}"] = {"type": "rectangle",
                                   "to_world": mi.ScalarTransform4f(_sheet_frame(p + 0.002 * n, n, axes[k], 1.3 * r)),
                                   "bsdf": {"type": "polarizer", "transmittance": float(settings.transmittance)}}
    return out


def _scene(parts: Sequence[RenderPart], camera: Camera, lights: dict, integrator: dict, settings: PolarizedSettings,
           bsdfs: dict | None = None):
    import mitsuba as mi

    from vhr.render.scene import check_parts

    parts = check_parts(parts, "render_polarized()")
    d: dict = {"type": "scene"}
    for p in parts:
        d[f"part_{p.name}"] = _mesh(p, (bsdfs or {}).get(p.name))
    d.update(lights)
    d["integrator"] = integrator
    fmt = "luminance" if mi.is_monochromatic else "rgb"
    d["sensor"] = camera.to_mitsuba(spp=settings.spp, rfilter=settings.rfilter, pixel_format=fmt, seed=settings.seed,
                                    sampler=settings.sampler)
    return mi.load_dict(d)


def _inner_integrator(settings: PolarizedSettings) -> dict:
    # sheets: volpath passes shadow rays through the polarizer sheets (null BSDFs); depth 3
    # = direct light through one sheet (a null interface counts as a vertex)
    if settings.method == "sheets":
        return {"type": "volpath", "max_depth": 3, "hide_emitters": True}
    return {"type": "direct", "hide_emitters": True}


def _stokes_from_render(img: np.ndarray, mono: bool = True) -> np.ndarray:
    """(H, W, 4) Stokes luminance from the ``stokes`` integrator's AOVs (S0..S3 x RGB; a mono
    variant writes one value thrice)."""
    s = img[..., img.shape[-1] - 12:].reshape(*img.shape[:2], 4, 3)
    return np.ascontiguousarray(s[..., 0] if mono else s @ LUMINANCE, dtype=np.float32)


def render_polarized(parts: Sequence[RenderPart], dome: Dome, pattern: Pattern, camera: Camera,
                     settings: PolarizedSettings | None = None, bsdfs: dict | None = None) -> PolarizedImages:
    """The cross- and parallel-polarized images of one camera under one pattern.

    parts: the subject's render parts (``Subject.render_parts()``); dome + pattern: the
    lights (any pattern with method "sheets"; the gradients x, y, z and full with
    "emitter"); the LED polarizers follow ``settings.arrangement`` and the analysers are
    applied in post to one Stokes render (module docstring). bsdfs: optional {part name:
    Mitsuba BSDF dict} replacing :func:`polarized_bsdf` of those parts' materials.
    """
    import time

    s = settings or PolarizedSettings()
    check(isinstance(pattern, Pattern), "render_polarized()", "pattern", "a vhr.stage.patterns.Pattern", type(pattern).__name__)
    out, secs = [], 0.0
    with use_variant(polarized_variant_name(s.spectrum)) as mi:
        for lat in ((False, True) if s.pair_by == "lights" else (False,)):
            lights = light_dicts(dome, pattern, camera, s, latitude=lat)
            scene = _scene(parts, camera, lights, {"type": "stokes", "integrator": _inner_integrator(s)}, s, bsdfs)
            t0 = time.perf_counter()
            img = np.asarray(mi.render(scene, seed=s.seed, spp=s.spp))
            secs += time.perf_counter() - t0
            out.append(_stokes_from_render(img, bool(mi.is_monochromatic)))
            del scene
    st = out[0]
    if s.pair_by == "lights":  # fixed vertical analysers, the LEDs switch (Ghosh et al. 2011)
        return PolarizedImages(st, analyse(st, PARALLEL_DEG).astype(np.float32),
                               analyse(out[1], PARALLEL_DEG).astype(np.float32), pattern.name, s, secs, out[1])
    if s.arrangement == "circular":  # cross passes the LEDs' (right) handedness
        return PolarizedImages(st, (0.5 * (st[..., 0] - st[..., 3])).astype(np.float32),
                               (0.5 * (st[..., 0] + st[..., 3])).astype(np.float32), pattern.name, s, secs)
    return PolarizedImages(st, analyse(st, PARALLEL_DEG).astype(np.float32), analyse(st, CROSS_DEG).astype(np.float32),
                           pattern.name, s, secs)


def render_unpolarized(parts: Sequence[RenderPart], dome: Dome, pattern: Pattern, camera: Camera,
                       settings: PolarizedSettings | None = None, bsdfs: dict | None = None) -> tuple[np.ndarray, float]:
    """((H, W) float32 luminance, seconds): the same scene without polarizers, rendered by
    vhr's unpolarized RGB variant (``llvm_ad_rgb`` or ``cuda_ad_rgb``) with the same BSDFs
    and lights (the sum rule's reference: parallel + cross = this x the LED polarizers'
    transmission, for materials whose reflectance does not depend on the incident
    polarization: depolarizing diffuse, ideal conductors)."""
    import time

    s = settings or PolarizedSettings()
    base = backend.pick_variant()
    rgb = base if not base.endswith("polarized") else base.replace("mono_polarized", "rgb")
    with use_variant(rgb) as mi:
        lights = light_dicts(dome, pattern, camera, s, polarized=False)
        inner = {"type": "direct", "hide_emitters": True}
        scene = _scene(parts, camera, lights, inner, s, bsdfs)
        t0 = time.perf_counter()
        img = np.asarray(mi.render(scene, seed=s.seed, spp=s.spp))
        secs = time.perf_counter() - t0
        del scene
    return (img[..., :3] @ LUMINANCE).astype(np.float32), secs


# -- the capture folder ---------------------------------------------------------------------------
POLARIZATIONS = ("cross", "parallel")


def write_polarized_captures(folder: str | os.PathLike, parts: Sequence[RenderPart], dome: Dome,
                             cameras: Sequence[Camera], settings: PolarizedSettings | None = None, *,
                             axes: Sequence[str] = GRADIENT_AXES, subject_info: dict | None = None,
                             calibration: str = "calibration.yaml", show_progress: bool = True) -> Path:
    """Write the gradient capture: every camera x pattern (x, y, z, full) x {cross, parallel}.

    Layout (the flat-lit capture folder's, :mod:`vhr.recon.captures`, plus the pairs)::

        DIR/calibration.yaml                    the rig (vhr.stage.calibration)
        DIR/images/<camera>.exr                 parallel + cross under the full pattern
                                                (monochrome linear; a flat-lit-like view)
        DIR/gradients/<axis>_<cross|parallel>/<camera>.exr
        DIR/capture.json                        format vhr-captures, polarization section

    Every file is written atomically.
    """
    from vhr.io.atomic import atomic_path
    from vhr.io.images import write_exr
    from vhr.progress import progress
    from vhr.stage.calibration import write_rig
    from vhr.stage.patterns import gradient

    s = settings or PolarizedSettings()
    cams = list(cameras)
    check(len(cams) >= 1, "write_polarized_captures()", "cameras", "a non-empty list", len(cams))
    for a in axes:
        check(a in GRADIENT_AXES, "write_polarized_captures()", "axes", f"names in {list(GRADIENT_AXES)}", a)
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    files = []
    jobs = [(c, a) for c in cams for a in axes]
    for cam, a in progress(jobs, desc="polarized capture", disable=not show_progress):
        im = render_polarized(parts, dome, gradient(dome, a), cam, s)
        for pol, img in (("cross", im.cross), ("parallel", im.parallel)):
            rel = f"gradients/{a}_{pol}/{cam.name}.exr"
            write_exr(d / rel, img)
            files.append(rel)
        if a == "full":
            write_exr(d / "images" / f"{cam.name}.exr", im.total)
    write_rig(d / calibration, cams)
    manifest = {"format": "vhr-captures", "version": 1, "subject": subject_info or {}, "stage": dome.name,
                "views": [c.name for c in cams], "pattern": "gradient-full (images/: parallel + cross)",
                "channel": "luminance", "spp": int(s.spp), "seed": int(s.seed), "sampler": s.sampler, "units": "m",
                "polarization": {"arrangement": s.arrangement, "method": s.method, "spectrum": s.spectrum,
                                 "pair_by": s.pair_by,
                                 "led_polarizers": {"ghosh2011": "lines of longitude about +Y",
                                                    "ma2007": "Ma 2007 per camera",
                                                    "circular": "right circular"}[s.arrangement],
                                 "analysers_deg_from_image_x": {"parallel": PARALLEL_DEG, "cross": CROSS_DEG}
                                 if s.pair_by == "analyser" else {"parallel": PARALLEL_DEG, "cross": PARALLEL_DEG},
                                 "cross_led_polarizers": "lines of latitude" if s.pair_by == "lights" else "same",
                                 "led_transmission": s.led_transmission, "axes": list(axes),
                                 "pairs": list(POLARIZATIONS)},
                "files": files}
    with atomic_path(d / "capture.json") as tmp:
        tmp.write_text(json.dumps(manifest, indent=1))
    return d


def read_polarized_pairs(folder: str | os.PathLike, axes: Sequence[str] = GRADIENT_AXES) -> dict:
    """{(axis, "cross"|"parallel"): {camera name: (H, W) float32}} of a folder written by
    :func:`write_polarized_captures`; an InputError naming the first missing image."""
    from vhr.io.images import read_exr

    d = Path(folder)
    man = d / "capture.json"
    if not man.is_file():
        raise InputError(f"read_polarized_pairs(): 'folder' must hold capture.json, got {str(d)!r}")
    info = json.loads(man.read_text())
    if "polarization" not in info:
        raise InputError(f"read_polarized_pairs(): {str(d)!r} has no polarized pairs (capture.json lacks 'polarization')")
    out: dict = {}
    for a in axes:
        for pol in POLARIZATIONS:
            imgs = {}
            for cam in info["views"]:
                p = d / "gradients" / f"{a}_{pol}" / f"{cam}.exr"
                if not p.is_file():
                    raise InputError(f"read_polarized_pairs(): {str(p)!r} is missing (pattern {a}, {pol})")
                img = np.asarray(read_exr(p), dtype=np.float32)
                imgs[cam] = img[..., 0] if img.ndim == 3 else img
            out[(a, pol)] = imgs
    return out
