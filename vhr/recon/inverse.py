"""Inverse-rendering refinement of a warped head mesh (issue 6 item 7; the design card's
"do inverse rendering in notebooks: template meshes, displacement maps, albedo ... are
Mitsuba parameters, optimized with Dr.Jit autodiff", /work/shared/DESIGN.md).

It refines the output of the appearance-driven deformation (seed 3.3.4 and 3.4: a
consistent-topology mesh warped onto the frame) against the capture of seed 3.6:
12 monochrome machine-vision views under flat-lit static blue light.

Method
------
- Parameters: the vertex positions through ``mi.ad.LargeSteps`` (Nicolet et al. 2021,
  "Large Steps in Inverse Rendering of Geometry": Adam on the latent
  ``u = (I + lambda L) v``, so every step is a smooth, Laplacian-preconditioned update;
  per-coordinate Adam rather than the paper's ``uniform`` mode, and only the motion along
  the initial normals kept, see :class:`RefineConfig`), a per-vertex albedo, and
  optionally a per-vertex offset along the initial normals (a displacement, with a
  second, weaker LargeSteps parametrization).
- Appearance: unknown to the method. It is a **per-vertex** albedo (a mesh attribute
  read by a ``mesh_attribute`` texture into a ``diffuse`` BSDF), initialized in closed
  form (each vertex's target / shading ratio over the views that see it, weighted by
  ``cos^2``) and optimized jointly. Per-vertex rather than a UV texture because: the
  albedo then moves with the surface it belongs to (what multi-view consistency needs),
  it needs no UVs (``refine`` takes only vertices and faces; UV seams would split
  vertices and LargeSteps would open them up), and at 128-512 px a face pixel covers
  about as much skin as a triangle of the 5.8k-vertex template does, so a texture would
  add unknowns the images cannot pin down. Finer albedo detail (pores) is left as
  residual; ``albedo_subdiv`` renders a midpoint-subdivided copy (same surface) to
  carry a finer per-vertex albedo where that matters.
- Light: known. ``light="envmap"`` (default) turns the pattern into a lat-long map in
  which each LED's power (weight x radiance x disk solid angle) is spread uniformly over
  the map pixels nearest it (its Voronoi cell, cut at 1.5x the LED spacing so LED-free
  parts of the sphere stay dark): the same irradiance as the disk LEDs of
  :mod:`vhr.render.scene` to within the cell's extent, with far less noise and no
  per-emitter cost. ``light="leds"`` uses the disks themselves (slower, noisier).
- Loss: L2 (or L1) between renders and targets, both divided by the mean target; the
  background is black in both (``hide_emitters``), so silhouettes count.
- Integrator: ``direct_projective`` (projective sampling of the primary-visibility
  silhouettes, Zhang et al. 2023; indirect-visibility gradients off, ``sppi = 0``) or
  ``prb``/``direct`` (shading + texture-alignment gradients only, no silhouette term).

What it can and cannot see
--------------------------
Under flat (uniform) light a convex Lambertian surface has the same radiance whatever its
normal, so the signal is mainly (1) multi-view consistency of the albedo (a vertex at the
wrong depth projects onto different skin in different views: the stereo cue of seed
3.4.2), (2) silhouettes, (3) self-occlusion (concavities get less light). It corrects
smooth, normal-direction errors of a few pixels; it cannot see tangential sliding of
vertices on the surface (the albedo slides with them and the image stays the same), so
the correspondence error of a mesh that slid does not improve: that is the job of the
flow-based update (3.4.2) and the Laplacian regularization (3.4.4).

Measured (seed 3 "smile", 12 ``mvs-12`` views at 192 px, ndt-931 flat blue; targets by
:func:`vhr.render.render_patterns` at 32 spp with the full skin material (principled
specular, normal-mapped pores); eyes fixed; 4 views per iteration, 4 spp, llvm_ad_rgb on
2 cores shared with other jobs; "face" = skin vertices in the front 60 % by z; errors in
mm as median / p90 of the distance to the true surface, then of |v_i - v_i_gt|):

- start = ground truth + :func:`smooth_offsets` (RMS 2.5 mm along the normals):
  surface 1.85 / 4.03, correspondence 2.28 / 4.34.
- Adam ``uniform=True``, lr 1e-3, 40 it.: 1.80 / 4.01, 2.14 / 4.28 (242 s).
- per-coordinate Adam, lr 3e-4, 40 it.: 1.24 / 3.19, 1.50 / 3.71 (295 s).
- per-coordinate Adam, lr 6e-4, 40 it. (the defaults): 0.92 / 2.72, 1.14 / 3.75 (418 s);
  by orientation (normal's z): frontal (> 0.7) 2.18 -> 0.77 median, oblique 1.45 -> 0.85,
  turned away (< 0.3) 1.75 -> 1.74 (p90 3.57 -> 5.07). Re-run with the final code:
  0.95 / 2.66, 1.20 / 3.90 (180 s, a less loaded machine); at 256 px: 1.00 / 2.90,
  1.25 / 3.78 (188 s): resolution is not what limits it at 40 iterations.
- lr 6e-4, 80 it.: 0.86 / 3.14, 1.08 / 3.96 (861 s): the median still falls, the p90
  (vertices turned away from the cameras) rises.
- lr 1e-3, 40 it.: 1.00 / 3.11, 1.30 / 4.07 (440 s).
- start = the template (seed 0, neutral) after a similarity fit to the 68 landmarks:
  surface 3.26 / 6.49, correspondence 8.24 / 11.30 -> 2.16 / 4.90, 7.19 / 11.51
  (lr 6e-4, 40 it., 398 s).
- start = ground truth + a tangential slide (RMS 2.5 mm), ``normal_only=False``,
  lr 3e-4, 40 it.: surface 0.21 / 0.71 -> 0.43 / 0.95, correspondence
  2.18 / 3.24 -> 2.10 / 3.50 (424 s).

So it halves smooth normal-direction offsets in 40 iterations and brings a rigidly
aligned template's surface closer, but the correspondence error of a mesh whose
vertices slid along the surface stays (that is the flow's job, seed 3.4.2); left free
to move tangentially, vertices drift under image noise.

Why it does not help after the flow-based warping (the fast frame of ``vhr recon
evaluate --fast``: seed 3 smile, 6 views, 256 px, warped face median 1.209 mm; losses at
128 px, 16 spp, every view, closed-form albedo, along ``X(s) = GT + s (warped - GT)``):

- unmasked, the loss is the silhouettes': 0.092 at s = 0 rising to 0.885 at s = 1; with
  the face's vertices at the ground truth and only the others off it is 0.749 at s = 1,
  with only the face off 0.180. The face then follows the back of the head's and the
  neck's gradients (1.209 -> 2.39 mm in 30 iterations at lr 1.5e-4), hence ``masks``
  (:func:`region_masks` of the estimate's own well-seen face).
- masked to the face, the loss is flat: 0.202, 0.197, 0.197, 0.200, 0.207 for s = 0,
  0.25, 0.5, 0.75, 1 (0.257 at s = 1.5); at 256 px 0.215 ... 0.219; with
  ``albedo_subdiv=2`` 0.197 ... 0.203. Masked refinement keeps the face where it is
  (1.209 -> 1.254 mm) instead of improving it.
- the floor: at the ground truth, the diffuse per-vertex-albedo render differs from the
  capture by 6.5-9.5 % RMS of the face's mean intensity (3-6 % after a 3 px Gaussian
  blur; twice as much in the +-45 degree views as in the near-frontal ones), a
  view-dependent difference (the capture's specular skin) that the model cannot fit and
  that hides a 1 mm misregistration at 1.5 mm per pixel.
- per-coordinate Adam steps about ``lr`` whatever the gradient's size: started at the
  ground truth at 64 px, 20 iterations moved the face 0.99 mm (median) while the loss
  stayed at 0.193 -> 0.195.

The baseline of issue 6's evaluation ("Mitsuba inverse rendering with LargeSteps alone
from the landmark initialization at equal wall time") is :func:`largesteps_baseline`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vhr.errors import InputError, check
from vhr.mesh import surface_distance  # noqa: F401  (re-exported, used by notebook 03)
from vhr.mesh import vertex_normals as _vertex_normals
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern

_INTEGRATORS = ("direct_projective", "prb", "direct", "prb_projective")
_LIGHTS = ("envmap", "leds")
_LOSSES = ("l1", "l2")


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine`.

    iterations: maximum number of Adam steps (each renders ``views_per_iter`` views).
    lr: Adam learning rate on the LargeSteps latent ``u`` (per-coordinate Adam: about the
        per-step motion of ``u``, metres; the vertices move less, smoothed by LargeSteps).
    lambda_: LargeSteps smoothness of ``(I + lambda L)``; larger = smoother steps.
    spp: samples per pixel of each differentiable render.
    time_budget_s: stop after this many wall-clock seconds (None: run all iterations);
        the equal-wall-time baseline of issue 6 is :func:`largesteps_baseline`.
    optimize_albedo: optimize the per-vertex albedo jointly (else keep the closed-form
        estimate from the initial mesh).
    albedo_lr: Adam learning rate of the albedo (relative to its initial mean).
    adam_uniform: Adam's ``uniform`` mode on ``u`` (one step size for all vertices, set
        by the largest second moment: LargeSteps' recommendation). On a head, silhouette
        and eyelid vertices get gradients far larger than the rest and the bulk barely
        moves under it (measured), hence per-coordinate Adam by default.
    albedo_warmup: iterations at the start that update the albedo only.
    albedo_subdiv: midpoint subdivisions of the rendered mesh that carries the albedo
        (0-3). The geometry stays the input mesh's (new vertices are midpoints, so the
        surface is the same); only the albedo gets 4^n times the samples (the template's
        vertices are ~7 mm apart on the face, coarser than a pixel at 512 px). Measured at
        192 px, 12 views: no gain from 1 level (face median 1.26 vs 1.24 mm) at 1.2x
        the time, so off by default; worth trying at 512 px and above.
    displacement: also optimize a per-vertex scalar offset along the initial normals
        through a second LargeSteps parametrization with lambda_ / 10 (finer detail).
    normal_only: keep only the component of the motion along the initial vertex normals
        (``v = v0 + ((v_ls - v0) . n0) n0``): the photometric loss cannot see tangential
        sliding, so without it vertices random-walk along the surface and the
        correspondence gets worse (measured, see the module docstring).
    visibility_weight: scale each vertex's motion by how squarely its best view sees it,
        ``clip((max_k cos_k - 0.2) / 0.4, 0, 1)`` over the unoccluded views (0: not
        seen). Off by default: vertices turned away from the cameras do get worse without
        it (measured at 192 px, 40 it.: frontal 2.18 -> 0.77 mm median, turned more than
        73 degrees from the cameras 1.75 -> 1.74 mm, p90 3.57 -> 5.07), but holding them
        back made the whole face worse (median 0.92 -> 1.23 mm): the silhouette error they
        keep is then fixed by pulling their frontal neighbours.
    views_per_iter: views rendered per iteration, a random subset (None = all); 4 is
        what the measurements below used.
    max_width: cameras wider than this are rendered at this width (intrinsics scaled by
        :meth:`Camera.scaled`, images area-averaged to match); None keeps the input size.
        At 512 px x 12 views an iteration costs several times more than the measured
        192 px ones for little gain on a 5.8k-vertex mesh.
    integrator: one of "direct_projective" (silhouette gradients), "prb_projective",
        "prb", "direct" (interior shading/texture gradients only).
    light: "envmap" (the pattern as a lat-long map of equal power per LED) or "leds"
        (the disk LEDs of :mod:`vhr.render.scene`).
    env_height: rows of the lat-long map when ``light == "envmap"``.
    loss: "l1" or "l2" on images divided by the mean target intensity.
    seed: sampler seed (varied per iteration and view) and view-subset seed.
    """

    iterations: int = 60
    lr: float = 6e-4
    lambda_: float = 20.0
    spp: int = 4
    time_budget_s: float | None = None
    optimize_albedo: bool = True
    albedo_lr: float = 0.02
    adam_uniform: bool = False
    albedo_warmup: int = 5
    albedo_subdiv: int = 0
    displacement: bool = False
    normal_only: bool = True
    visibility_weight: bool = False
    views_per_iter: int | None = 4
    max_width: int | None = 256
    integrator: str = "direct_projective"
    light: str = "envmap"
    env_height: int = 64
    loss: str = "l2"
    seed: int = 0

    def __post_init__(self) -> None:
        w = "RefineConfig()"
        check(isinstance(self.iterations, (int, np.integer)) and self.iterations >= 0, w, "iterations", "an int >= 0",
              self.iterations)
        check(np.isfinite(self.lr) and self.lr > 0, w, "lr", "> 0", self.lr)
        check(np.isfinite(self.lambda_) and self.lambda_ >= 0, w, "lambda_", ">= 0", self.lambda_)
        check(isinstance(self.spp, (int, np.integer)) and self.spp >= 1, w, "spp", "an int >= 1", self.spp)
        check(self.time_budget_s is None or (np.isfinite(self.time_budget_s) and self.time_budget_s > 0), w,
              "time_budget_s", "None or > 0 seconds", self.time_budget_s)
        check(np.isfinite(self.albedo_lr) and self.albedo_lr > 0, w, "albedo_lr", "> 0", self.albedo_lr)
        check(self.albedo_warmup >= 0, w, "albedo_warmup", ">= 0", self.albedo_warmup)
        check(0 <= self.albedo_subdiv <= 3, w, "albedo_subdiv", "in [0, 3]", self.albedo_subdiv)
        check(self.views_per_iter is None or self.views_per_iter >= 1, w, "views_per_iter", "None or >= 1",
              self.views_per_iter)
        check(self.max_width is None or self.max_width >= 8, w, "max_width", "None or >= 8", self.max_width)
        check(self.integrator in _INTEGRATORS, w, "integrator", f"one of {_INTEGRATORS}", self.integrator)
        check(self.light in _LIGHTS, w, "light", f"one of {_LIGHTS}", self.light)
        check(8 <= self.env_height <= 1024, w, "env_height", "in [8, 1024]", self.env_height)
        check(self.loss in _LOSSES, w, "loss", f"one of {_LOSSES}", self.loss)


@dataclass(frozen=True, eq=False)
class RefineResult:
    """What :func:`refine` returns.

    vertices: (V, 3) float64 metres, the refined mesh (fixed vertices unchanged).
    losses: (N,) float64 photometric loss of each iteration (before its step).
    seconds: wall-clock time of :func:`refine` (scene setup and albedo init included).
    iterations: N, the number of steps taken.
    albedo: (V,) for monochrome images or (V, 3), float64 albedo at the input vertices (in the
        images' units: it absorbs the camera's gain).
    displacement_m: (V,) float64 offsets along the initial normals, included in
        ``vertices`` (zeros unless ``config.displacement``).
    stopped: "iterations" or "time_budget".
    elapsed: (N,) float64 seconds since the start at the end of each iteration.
    config: the :class:`RefineConfig` used.
    """

    vertices: np.ndarray
    losses: np.ndarray
    seconds: float
    iterations: int
    albedo: np.ndarray
    displacement_m: np.ndarray
    stopped: str
    elapsed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    config: RefineConfig = field(default_factory=RefineConfig)


# ---------------------------------------------------------------------------- validation
def _check_inputs(vertices, faces, cameras, images, dome, pattern, fixed, where: str):
    v = np.asarray(vertices, dtype=np.float64)
    check(v.ndim == 2 and v.shape[1] == 3 and len(v) >= 3, where, "vertices", "a (V, 3) array with V >= 3",
          v.shape)
    check(bool(np.isfinite(v).all()), where, "vertices", "finite", "NaN/Inf")
    f = np.asarray(faces)
    check(f.ndim == 2 and f.shape[1] == 3 and len(f) >= 1, where, "faces", "an (F, 3) integer array", f.shape)
    check(np.issubdtype(f.dtype, np.integer), where, "faces", "an integer array", str(f.dtype))
    check(f.min() >= 0 and f.max() < len(v), where, "faces", f"vertex ids in [0, {len(v) - 1}]",
          (int(f.min()), int(f.max())))
    cameras = list(cameras)
    check(len(cameras) >= 1 and all(isinstance(c, Camera) for c in cameras), where, "cameras",
          "a non-empty list of vhr.stage.camera.Camera", [type(c).__name__ for c in cameras][:3])
    images = list(images)
    check(len(images) == len(cameras), where, "images", f"one image per camera ({len(cameras)})", len(images))
    imgs = [np.asarray(im, dtype=np.float32) for im in images]
    nd = {im.ndim for im in imgs}
    check(nd <= {2, 3} and len(nd) == 1, where, "images", "all (H, W) or all (H, W, 3) arrays",
          sorted({im.shape for im in imgs}))
    for k, (im, c) in enumerate(zip(imgs, cameras)):
        check(im.shape[:2] == (c.height, c.width) and (im.ndim == 2 or im.shape[2] == 3), where, f"images[{k}]",
              f"of camera {c.name!r}'s size ({c.height}, {c.width}[, 3])", im.shape)
        check(bool(np.isfinite(im).all()), where, f"images[{k}]", "finite", "NaN/Inf")
    check(sum(float(im.sum()) for im in imgs) > 0, where, "images", "not all black", 0.0)
    check(isinstance(dome, Dome), where, "dome", "a vhr.stage.dome.Dome", type(dome).__name__)
    check(isinstance(pattern, Pattern), where, "pattern", "a vhr.stage.patterns.Pattern", type(pattern).__name__)
    check(pattern.n_leds == dome.n_leds, where, "pattern", f"a pattern of the dome's {dome.n_leds} LEDs",
          pattern.n_leds)
    check(pattern.weights.max() > 0, where, "pattern", "a pattern with some LED on", "all off")
    if fixed is not None:
        fx = np.asarray(fixed)
        check(fx.shape == (len(v),) and fx.dtype == bool, where, "fixed", f"a ({len(v)},) bool array",
              (fx.shape, str(fx.dtype)))
        fixed = fx
    return v, f.astype(np.int64), cameras, imgs, fixed


# ---------------------------------------------------------------------------- light
def pattern_envmap(dome: Dome, pattern: Pattern, height: int = 64) -> np.ndarray:
    """(height, 2 height, 3) float32 lat-long map (vhr's convention, see
    :mod:`vhr.render.envmap`) carrying the pattern's LED power.

    Each map pixel goes to its nearest active LED if that LED is within 1.5x the median
    nearest-LED spacing (else it stays dark); an LED's power ``w x led_radiance x
    led_solid_angle`` is spread evenly over the solid angle of its pixels, so the map
    delivers each LED's power from (about) its direction.
    """
    from scipy.spatial import cKDTree

    from vhr.render.envmap import latlong_directions

    pattern.check_dome(dome)
    act = dome.active_leds if len(dome.active_leds) else np.arange(dome.n_leds)
    ld = dome.led_directions[act]
    d, sa = latlong_directions(int(height))
    d = d.reshape(-1, 3)
    sa = sa.reshape(-1)
    tree = cKDTree(ld)
    spacing = float(np.median(tree.query(ld, k=2)[0][:, 1])) if len(ld) > 1 else 2.0
    dist, near = tree.query(d, k=1)
    ok = dist <= 1.5 * spacing + 2.0 * np.pi / height
    area = np.bincount(near[ok], weights=sa[ok], minlength=len(act))
    power = pattern.weights[act] * dome.led_radiance * dome.led_solid_angle  # (L, 3)
    rad = np.where(area[:, None] > 0, power / np.maximum(area[:, None], 1e-30), 0.0)
    out = np.zeros((len(d), 3))
    out[ok] = rad[near[ok]]
    return out.reshape(int(height), 2 * int(height), 3).astype(np.float32)


# ---------------------------------------------------------------------------- geometry helpers
def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals (zero for isolated vertices)."""
    return _vertex_normals(v, f, default=(0.0, 0.0, 0.0))


def geometry_errors_mm(vertices: np.ndarray, gt_vertices: np.ndarray, gt_faces: np.ndarray,
                       mask: np.ndarray | None = None) -> dict[str, float]:
    """Errors of a mesh in template order against the ground truth, in millimetres.

    Returns {"median_mm", "p90_mm"} of the distance of each vertex to the ground-truth
    surface (``gt_faces``), and {"corr_median_mm", "corr_p90_mm"} of |v_i - v_i_gt|
    (correspondence), over the vertices in ``mask`` ((V,) bool, default all).
    """
    v = np.asarray(vertices, dtype=np.float64)
    g = np.asarray(gt_vertices, dtype=np.float64)
    check(v.shape == g.shape, "geometry_errors_mm()", "vertices", f"of the ground truth's shape {g.shape}", v.shape)
    m = np.ones(len(v), bool) if mask is None else np.asarray(mask, bool)
    d = surface_distance(v[m], g, gt_faces) * 1e3
    c = np.linalg.norm(v[m] - g[m], axis=1) * 1e3
    return {"median_mm": float(np.median(d)), "p90_mm": float(np.percentile(d, 90)),
            "corr_median_mm": float(np.median(c)), "corr_p90_mm": float(np.percentile(c, 90))}


def smooth_offsets(vertices: np.ndarray, faces: np.ndarray, amplitude_m: float = 2.5e-3, seed: int = 0,
                   wavelength_m: float = 0.08, tangential: float = 0.0) -> np.ndarray:
    """(V, 3) a smooth low-frequency perturbation for experiments: a sum of random
    sinusoids of about ``wavelength_m`` along the vertex normals, RMS ``amplitude_m``;
    ``tangential`` > 0 adds a tangential (sliding) field of that RMS in metres."""
    v = np.asarray(vertices, dtype=np.float64)
    rng = np.random.default_rng(seed)
    n = vertex_normals(v, np.asarray(faces, np.int64))

    def field_(k: int = 6) -> np.ndarray:
        s = np.zeros(len(v))
        for _ in range(k):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            s += np.sin(2 * np.pi * (v @ d) / wavelength_m * rng.uniform(0.7, 1.3) + rng.uniform(0, 2 * np.pi))
        return s / np.sqrt(np.mean(s * s) + 1e-30)

    off = n * (amplitude_m * field_())[:, None]
    if tangential > 0:
        t = np.stack([field_(), field_(), field_()], axis=1)
        t -= n * np.einsum("ij,ij->i", t, n)[:, None]
        t *= tangential / np.sqrt(np.mean(np.sum(t * t, axis=1)) + 1e-30)
        off = off + t
    return off


# ---------------------------------------------------------------------------- the scene
def _light_dict(dome: Dome, pattern: Pattern, config: RefineConfig, mono_w: np.ndarray | None) -> dict:
    """Emitters of the known light; for monochrome images the LEDs are made grey with the
    intensity ``weights @ mono_w`` (the albedo absorbs the sensor's gain)."""
    w = np.asarray(pattern.weights, dtype=np.float64)
    if mono_w is not None:
        w = np.repeat((w @ mono_w)[:, None], 3, axis=1)
    pat = Pattern(np.clip(w, 0.0, 1.0), pattern.name)
    if config.light == "envmap":
        from vhr.render.envmap import mitsuba_envmap

        return {"light": mitsuba_envmap(pattern_envmap(dome, pat, config.env_height))}
    from vhr.render.scene import led_shape

    return {f"led_{i:04d}": led_shape(dome, int(i), pat.weights[i] * dome.led_radiance)
            for i in np.flatnonzero(pat.weights.max(axis=1) > 0)}


def _integrator_dict(config: RefineConfig) -> dict:
    d: dict = {"type": config.integrator, "hide_emitters": True}
    if config.integrator.endswith("projective"):
        d["sppi"] = 0  # no indirect-visibility (shadow edge) gradients: flat light, soft shadows
    if config.integrator.startswith("prb"):
        d["max_depth"] = 2
    return d


def _downscale(cameras: list[Camera], imgs: list[np.ndarray], max_width: int):
    """Cameras no wider than ``max_width`` (:meth:`Camera.scaled`) and their images
    area-averaged to the new size (cv2 INTER_AREA)."""
    import cv2

    out_c, out_i = [], []
    for c, im in zip(cameras, imgs):
        if c.width <= max_width:
            out_c.append(c)
            out_i.append(im)
            continue
        cs = c.scaled(max_width)
        out_c.append(cs)
        out_i.append(cv2.resize(im, (cs.width, cs.height), interpolation=cv2.INTER_AREA).astype(np.float32))
    return out_c, out_i


def midpoint_subdivision(faces: np.ndarray, n_vertices: int, levels: int):
    """Midpoint (1-to-4) subdivision ``levels`` times, as linear maps of the input vertices.

    Returns ``(faces_s (F 4^levels, 3), idx (V_s, M), w (V_s, M))`` with ``M <= 2^levels``:
    subdivided vertex j is ``sum_m w[j, m] v[idx[j, m]]``; the first ``n_vertices`` are
    the input vertices themselves.
    """
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    A = sp.identity(int(n_vertices), format="csr")
    nv = int(n_vertices)
    for _ in range(int(levels)):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv_ = np.unique(e, axis=0, return_inverse=True)
        mid = nv + inv_.reshape(3, -1).T  # (F, 3): ab, bc, ca
        rows = np.r_[np.arange(nv), nv + np.repeat(np.arange(len(ue)), 2)]
        cols = np.r_[np.arange(nv), ue.ravel()]
        vals = np.r_[np.ones(nv), np.full(2 * len(ue), 0.5)]
        S = sp.csr_matrix((vals, (rows, cols)), shape=(nv + len(ue), nv))
        A = (S @ A).tocsr()
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        f = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]])
        nv += len(ue)
    M = max(1, int(np.diff(A.indptr).max()))  # at most 2^levels (3 for two levels)
    idx = np.zeros((nv, M), dtype=np.int64)
    w = np.zeros((nv, M))
    for m in range(M):
        has = np.diff(A.indptr) > m
        pos = A.indptr[:-1][has] + m
        idx[has, m] = A.indices[pos]
        w[has, m] = A.data[pos]
    return f, idx, w


def build_refine_scene(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], dome: Dome,
                       pattern: Pattern, config: RefineConfig, albedo: np.ndarray, mono: bool):
    """A Mitsuba scene with the mesh (key ``mesh``; per-vertex attribute
    ``vertex_albedo`` (V, 3) in a ``diffuse`` BSDF), one sensor per camera and the known
    light; returns ``(scene, params)`` with ``params`` = ``mi.traverse(scene)``."""
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse",
                                  "reflectance": {"type": "mesh_attribute", "name": "vertex_albedo"}})
    mesh = mi.Mesh("mesh", len(vertices), len(faces), props, True, False)
    mesh.add_attribute("vertex_albedo", 3, mi.Float(np.asarray(albedo, np.float32).ravel()))
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(np.asarray(vertices, np.float32).ravel())
    p["faces"] = mi.UInt(np.asarray(faces, np.uint32).ravel())
    p.update()
    mono_w = _mono_weights(pattern) if mono else None
    d: dict = {"type": "scene", "mesh": mesh, "integrator": _integrator_dict(config)}
    d.update(_light_dict(dome, pattern, config, mono_w))
    for k, c in enumerate(cameras):
        sensor = c.to_mitsuba(spp=config.spp, rfilter="box", seed=config.seed)
        # projective sampling of silhouettes: let the film sample its border too, so
        # geometry moving across the image edge gets its gradient (Mitsuba's advice)
        sensor["film"]["sample_border"] = True
        d[f"sensor_{k:02d}"] = sensor
    scene = mi.load_dict(d)
    return scene, mi.traverse(scene)


def _mono_weights(pattern: Pattern) -> np.ndarray:
    """(3,) channel weights that turn the pattern into a grey light for monochrome
    images: the LED colour's own channel mix (blue light: the blue channel)."""
    c = np.asarray(pattern.weights, dtype=np.float64).max(axis=0)
    return c / max(c.sum(), 1e-30)


def _visible(scene, cam: Camera, v: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices seen by ``cam`` (in the image, facing it, no occluder): (mask (V,),
    pixel (V, 2), weight (V,) = cos^2)."""
    import mitsuba as mi

    px = cam.project(v)
    z = cam.depth(v)
    inside = (px[:, 0] > -0.5) & (px[:, 0] < cam.width - 0.5) & (px[:, 1] > -0.5) & (px[:, 1] < cam.height - 0.5) \
        & (z > 0)
    to_c = cam.center - v
    dist = np.linalg.norm(to_c, axis=1)
    dirs = to_c / np.maximum(dist[:, None], 1e-12)
    cos = np.einsum("ij,ij->i", dirs, n)
    o = v + dirs * 1e-4
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, j].astype(np.float32)) for j in range(3)]),
                   mi.Vector3f(*[mi.Float(dirs[:, j].astype(np.float32)) for j in range(3)]))
    ray.maxt = mi.Float((dist - 2e-4).astype(np.float32))
    occluded = np.asarray(scene.ray_test(ray), dtype=bool)
    vis = inside & (cos > 0.1) & ~occluded
    return vis, px, np.where(vis, cos**2, 0.0)


def _bilinear(img: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an (H, W[, C]) image at OpenCV pixel coordinates (N, 2)."""
    h, w = img.shape[:2]
    x = np.clip(px[:, 0], 0, w - 1)
    y = np.clip(px[:, 1], 0, h - 1)
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2 if w > 1 else 0)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2 if h > 1 else 0)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)
    fy = (y - y0)
    if img.ndim == 3:
        fx = fx[:, None]
        fy = fy[:, None]
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy) + img[y1, x0] * (1 - fx) * fy
            + img[y1, x1] * fx * fy)


def estimate_albedo(scene, params, cameras: Sequence[Camera], targets: Sequence[np.ndarray], v: np.ndarray,
                    f: np.ndarray, spp: int = 16, seed: int = 0) -> np.ndarray:
    """(V, C) closed-form per-vertex albedo: renders with albedo 1 give the shading S_k;
    albedo_i = sum_k w_ik T_k(p_ik) / sum_k w_ik S_k(p_ik) over the views that see vertex
    i (w = cos^2 of the viewing angle); vertices seen nowhere get the median."""
    import mitsuba as mi

    n = vertex_normals(v, f)
    C = targets[0].shape[2]
    num = np.zeros((len(v), C))
    den = np.zeros((len(v), C))
    wsum = np.zeros(len(v))
    for k, cam in enumerate(cameras):
        shade = np.asarray(mi.render(scene, params, sensor=k, spp=spp, seed=seed + 104729 * k))[..., :C]
        vis, px, w = _visible(scene, cam, v, n)
        num += w[:, None] * _bilinear(targets[k], px)
        den += w[:, None] * _bilinear(shade, px)
        wsum += w
    lit = den.max(axis=0) > 0  # channels the light reaches (blue light: only blue)
    if not lit.any():
        lit[:] = True
    seen = (den[:, lit].min(axis=1) > 1e-6) & (wsum > 0.25)  # seen squarely enough by a view
    alb = np.zeros((len(v), C))
    alb[seen] = num[seen] / np.maximum(den[seen], 1e-6)
    alb[:, ~lit] = 0.0
    med = np.median(alb[seen], axis=0) if seen.any() else np.full(C, 0.5)
    alb[~seen] = med
    return np.clip(alb, 0.0, 4.0 * med)  # grazing / silhouette samples give outliers


class MeshParametrization:
    """Vertex positions from the optimized latents (Dr.Jit-differentiable).

    ``v(u, d) = select(fixed, v0, v0 + P(LS^-1(u) - v0) + n0 * LS_d^-1(d)_x)`` where
    ``LS`` is ``mi.ad.LargeSteps`` with ``lambda_`` (u = (I + lambda L) v, Nicolet et
    al. 2021), ``P`` keeps the component along the initial unit normals ``n0`` when
    ``normal_only`` (else identity), and the optional displacement uses a second
    LargeSteps with ``lambda_ / 10`` whose first coordinate per vertex is the scalar
    offset along ``n0``; an optional per-vertex ``weight`` (V,) in [0, 1] scales the
    motion. All arrays flat (3V,) ``mi.Float``; vertices (V, 3) metres.
    """

    def __init__(self, v0: np.ndarray, faces: np.ndarray, lambda_: float, normal_only: bool = True,
                 displacement: bool = False, fixed: np.ndarray | None = None,
                 weight: np.ndarray | None = None) -> None:
        import mitsuba as mi

        self.V = len(v0)
        self.normal_only = bool(normal_only)
        v0f = mi.Float(np.asarray(v0, np.float32).ravel())
        fu = mi.UInt(np.asarray(faces, np.uint32).ravel())
        self.ls = mi.ad.LargeSteps(v0f, fu, float(lambda_))
        if self.ls.n_verts != self.V:
            raise InputError(f"refine(): 'vertices' must not hold duplicate positions (LargeSteps welds them), "
                             f"got {self.V - self.ls.n_verts} duplicates")
        self.ls_d = mi.ad.LargeSteps(v0f, fu, float(lambda_) / 10.0) if displacement else None
        self.v0 = v0f
        self.n0 = mi.Float(vertex_normals(np.asarray(v0, np.float64), np.asarray(faces, np.int64))
                           .astype(np.float32).ravel())
        self.fixed = None if fixed is None or not np.any(fixed) else np.asarray(fixed, bool)
        self.keep = None if self.fixed is None else mi.Bool(np.repeat(self.fixed, 3))
        self.weight = None if weight is None else mi.Float(np.repeat(np.clip(np.asarray(weight, np.float64), 0, 1),
                                                                   3).astype(np.float32))
        self.idx3 = mi.UInt(np.repeat(np.arange(self.V, dtype=np.uint32), 3))
        self.idxV = mi.UInt(np.arange(self.V, dtype=np.uint32) * 3)

    def initial(self) -> dict:
        """{"u": LS(v0), "d": LS_d(0) or None}: latents that reproduce v0."""
        import mitsuba as mi

        d = None
        if self.ls_d is not None:
            d = self.ls_d.to_differential(mi.Float(np.zeros(3 * self.V, np.float32)))
        return {"u": self.ls.to_differential(self.v0), "d": d}

    def _along_n0(self, s):
        import drjit as dr
        import mitsuba as mi

        return dr.gather(mi.Float, s, self.idx3) * self.n0

    def positions(self, u, d=None):
        """(3V,) ``mi.Float`` vertex positions of the latents ``u`` (and ``d``)."""
        import drjit as dr
        import mitsuba as mi

        v = self.ls.from_differential(u)
        if self.normal_only:
            w = (v - self.v0) * self.n0
            dn = dr.gather(mi.Float, w, self.idxV) + dr.gather(mi.Float, w, self.idxV + 1) \
                + dr.gather(mi.Float, w, self.idxV + 2)
            v = self.v0 + self._along_n0(dn)
        if self.ls_d is not None and d is not None:
            dv = self.ls_d.from_differential(d)
            v = v + self._along_n0(dr.gather(mi.Float, dv, self.idxV))
        if self.weight is not None:
            v = self.v0 + self.weight * (v - self.v0)
        if self.keep is not None:
            v = dr.select(self.keep, self.v0, v)
        return v

    def displacement(self, d) -> np.ndarray:
        """(V,) float64 metres: the displacement latent's offsets along n0 (0 where fixed)."""
        if self.ls_d is None or d is None:
            return np.zeros(self.V)
        out = np.asarray(self.ls_d.from_differential(d), dtype=np.float64).reshape(self.V, 3)[:, 0].copy()
        if self.fixed is not None:
            out[self.fixed] = 0.0
        return out


# ---------------------------------------------------------------------------- refinement
def region_masks(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], region: np.ndarray,
                 erode_px_512: float = 4.0) -> list[np.ndarray]:
    """Per-view (H, W) float32 loss masks of a mesh region, away from every silhouette.

    A pixel is 1 where the z-buffer's front surface (:func:`vhr.recon.correspond.rasterize`
    of ``vertices``) is a triangle whose three vertices are all in ``region`` ((V,) bool),
    eroded by ``erode_px_512`` pixels (at 512 px, scaled with the width) from both the
    region's border and the mesh's silhouette; else 0. Used as :func:`refine`'s ``masks``:
    measured on the fast frame (seed 3 smile, 6 views, 256 px, loss at 128 px), the
    unmasked loss is dominated by the silhouettes of the back of the head and the neck
    (0.75 of the warped mesh's 0.89 comes from its non-face vertices, 0.09 from the face's),
    so the face follows their gradients rather than its own."""
    import cv2

    from vhr.recon.correspond import rasterize

    reg = np.asarray(region, bool)
    f = np.asarray(faces)
    tri_in = reg[f].all(1)
    out = []
    for cam in cameras:
        r = rasterize(cam, vertices, f)
        cover = r.mask
        m = cover & tri_in[np.maximum(r.face, 0)]
        k = max(int(round(erode_px_512 * cam.width / 512.0)), 0)
        if k > 0:
            ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
            m = cv2.erode(m.astype(np.uint8), ker).astype(bool)
            m &= cv2.erode(cover.astype(np.uint8), ker).astype(bool)
        out.append(m.astype(np.float32))
    return out


def refine(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], images: Sequence[np.ndarray],
           dome: Dome, pattern: Pattern, config: RefineConfig = RefineConfig(), fixed: np.ndarray | None = None,
           progress: bool = True, masks: Sequence[np.ndarray] | None = None) -> RefineResult:
    """Refine ``vertices`` so that Mitsuba renders of the mesh match ``images``.

    vertices: (V, 3) float64 metres, the initial mesh (e.g. the warped template, seed
        3.4); faces: (F, 3) int vertex ids; cameras: K calibrated cameras (OpenCV
        convention, :meth:`Camera.to_mitsuba`); images: K linear float32 images, all
        (H_k, W_k) (monochrome: one scalar albedo per vertex) or all (H_k, W_k, 3), each
        of its camera's size; dome + pattern: the known light (e.g.
        ``load_stage("ndt-931")`` and ``patterns.flat(dome, "blue")``, seed 3.6); fixed:
        optional (V,) bool, vertices held where they are (e.g. eyes, the neck cut); masks:
        optional per-view (H_k, W_k) weights in [0, 1] of the loss's pixels (e.g.
        :func:`region_masks` of the well-seen face), None: every pixel.

    Each iteration renders the (chosen) views of the current mesh with the current
    albedo, takes the photometric loss, backpropagates through Mitsuba and LargeSteps and
    steps Adam; it stops after ``config.iterations`` steps or ``config.time_budget_s``
    seconds. Raises :class:`vhr.errors.InputError` on bad input (one line naming the
    parameter).
    """
    import drjit as dr

    from vhr import backend
    from vhr.progress import progress as _progress

    t0 = time.perf_counter()
    where = "refine()"
    check(isinstance(config, RefineConfig), where, "config", "a RefineConfig", type(config).__name__)
    v0, f, cameras, imgs, fixed = _check_inputs(vertices, faces, cameras, images, dome, pattern, fixed, where)
    if masks is not None:
        masks = [np.asarray(m, np.float32) for m in masks]
        check(len(masks) == len(cameras), where, "masks", f"one mask per camera ({len(cameras)})", len(masks))
        for k, (m, c) in enumerate(zip(masks, cameras)):
            check(m.shape == (c.height, c.width) and np.isfinite(m).all() and m.min() >= 0, where,
                  f"masks[{k}]", f"a finite, non-negative ({c.height}, {c.width}) array", m.shape)
        check(sum(float(m.sum()) for m in masks) > 0, where, "masks", "some non-zero pixels", 0.0)
    mi = backend.init()
    if config.max_width is not None:
        full = cameras
        cameras, imgs = _downscale(cameras, imgs, int(config.max_width))
        if masks is not None:
            masks = _downscale(full, masks, int(config.max_width))[1]
    mono = imgs[0].ndim == 2
    C = 1 if mono else 3
    targets = [im[..., None] if mono else im for im in imgs]
    scale = float(np.mean([t.mean() for t in targets]))
    K = len(cameras)
    V = len(v0)

    f_s, sub_idx, sub_w = midpoint_subdivision(f, V, config.albedo_subdiv)
    v0_s = np.einsum("jm,jmk->jk", sub_w, v0[sub_idx])
    Vs = len(v0_s)
    scene, params = build_refine_scene(v0_s, f_s, cameras, dome, pattern, config, np.ones((Vs, 3)), mono)
    alb0 = estimate_albedo(scene, params, cameras, targets, v0_s, f_s, spp=max(4, config.spp), seed=config.seed + 17)
    alb_scale = float(max(np.median(alb0[alb0 > 0]) if (alb0 > 0).any() else 1.0, 1e-6))
    tgt = [mi.TensorXf(np.ascontiguousarray(t / scale)) for t in targets]
    wts = None
    if masks is not None:   # per view: mean over the masked pixels (weights sum to H W)
        wts = [mi.TensorXf(np.ascontiguousarray((m * (m.size / max(float(m.sum()), 1e-12)))[..., None]
                                                .astype(np.float32))) for m in masks]

    # LargeSteps on the positions; Adam(uniform) on the latent u
    weight = None
    if config.visibility_weight:
        n_in = vertex_normals(v0, f)
        best = np.zeros(V)
        for cam in cameras:
            vis, _, w2 = _visible(scene, cam, v0, n_in)
            best = np.maximum(best, np.sqrt(w2))  # cos of the viewing angle where visible
        weight = np.clip((best - 0.2) / 0.4, 0.0, 1.0)
    par = MeshParametrization(v0, f, config.lambda_, normal_only=config.normal_only,
                              displacement=config.displacement, fixed=fixed, weight=weight)
    init = par.initial()
    opt = mi.ad.Adam(lr=float(config.lr), uniform=bool(config.adam_uniform))
    opt["u"] = init["u"]
    opt_a = mi.ad.Adam(lr=float(config.albedo_lr))
    opt_a["a"] = mi.Float((alb0 / alb_scale).astype(np.float32).ravel())
    opt_d = None
    if config.displacement:
        opt_d = mi.ad.Adam(lr=float(config.lr))
        opt_d["d"] = init["d"]
    idx3 = mi.UInt(np.repeat(np.arange(Vs, dtype=np.uint32), 3))
    sub_terms = [(mi.UInt((3 * np.repeat(sub_idx[:, m], 3) + np.tile([0, 1, 2], Vs)).astype(np.uint32)),
                  mi.Float(np.repeat(sub_w[:, m], 3).astype(np.float32))) for m in range(sub_idx.shape[1])]

    def positions():
        return par.positions(opt["u"], opt_d["d"] if opt_d is not None else None)

    def render_positions():
        v = positions()
        if config.albedo_subdiv == 0:
            return v
        out = dr.gather(mi.Float, v, sub_terms[0][0]) * sub_terms[0][1]
        for ii, ww in sub_terms[1:]:
            out += dr.gather(mi.Float, v, ii) * ww
        return out

    def albedo3():
        a = dr.maximum(opt_a["a"], 0.0) * alb_scale
        if mono:
            return dr.gather(mi.Float, a, idx3)
        return a

    rng = np.random.default_rng(config.seed)
    losses: list[float] = []
    elapsed: list[float] = []
    stopped = "iterations"
    it_range = range(int(config.iterations))
    bar = _progress(it_range, desc="inverse render", total=int(config.iterations), disable=not progress)
    n_views = K if config.views_per_iter is None else min(K, int(config.views_per_iter))
    for it in bar:
        if config.time_budget_s is not None and time.perf_counter() - t0 >= config.time_budget_s:
            stopped = "time_budget"
            break
        geom_step = it >= config.albedo_warmup or not config.optimize_albedo
        params["mesh.vertex_positions"] = render_positions() if geom_step else dr.detach(render_positions())
        params["mesh.vertex_albedo"] = albedo3() if config.optimize_albedo else dr.detach(albedo3())
        params.update()
        views = np.arange(K) if n_views == K else np.sort(rng.choice(K, n_views, replace=False))
        loss = mi.Float(0.0)
        for k in views:
            img = mi.render(scene, params, sensor=int(k), spp=config.spp,
                            seed=config.seed + 7919 * it + 104729 * int(k))
            diff = img[..., :C] / scale - tgt[k]
            err = dr.abs(diff) if config.loss == "l1" else dr.square(diff)
            if wts is not None:
                err = err * wts[k]
            loss += dr.mean(err, axis=None) / len(views)
        dr.backward(loss)
        losses.append(float(np.asarray(loss).ravel()[0]))
        elapsed.append(time.perf_counter() - t0)
        if geom_step:
            opt.step()
            if opt_d is not None:
                opt_d.step()
        if config.optimize_albedo:
            opt_a.step()
    v_out = positions()
    v_final = np.asarray(dr.detach(v_out), dtype=np.float64).reshape(V, 3)
    if fixed is not None:
        v_final[fixed] = v0[fixed]
    disp = np.zeros(V)
    if opt_d is not None:
        disp = par.displacement(opt_d["d"])
    a = np.asarray(dr.detach(dr.maximum(opt_a["a"], 0.0)), dtype=np.float64) * alb_scale
    a = a.reshape(Vs)[:V] if mono else a.reshape(Vs, 3)[:V]
    del scene, params
    return RefineResult(vertices=v_final, losses=np.asarray(losses, dtype=np.float64),
                        seconds=float(time.perf_counter() - t0), iterations=len(losses), albedo=a,
                        displacement_m=disp, stopped=stopped,
                        elapsed=np.asarray(elapsed, dtype=np.float64), config=config)


def largesteps_baseline(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera],
                        images: Sequence[np.ndarray], dome: Dome, pattern: Pattern, seconds: float,
                        config: RefineConfig = RefineConfig(), fixed: np.ndarray | None = None,
                        progress: bool = True, masks: Sequence[np.ndarray] | None = None) -> RefineResult:
    """Issue 6's baseline: Mitsuba inverse rendering with LargeSteps alone, from the
    landmark initialization, for ``seconds`` of wall time (the pipeline's time per frame).

    It is :func:`refine` with ``time_budget_s = seconds`` and iterations unbounded in
    practice (100000), i.e. the same optimizer, loss and light, started from the
    landmark-fitted template instead of the flow-warped mesh; compare its
    :func:`geometry_errors_mm` with the pipeline's at equal wall time.
    """
    check(np.isfinite(seconds) and seconds > 0, "largesteps_baseline()", "seconds", "> 0", seconds)
    from dataclasses import replace

    cfg = replace(config, time_budget_s=float(seconds), iterations=100000)
    return refine(vertices, faces, cameras, images, dome, pattern, cfg, fixed=fixed, progress=progress, masks=masks)
