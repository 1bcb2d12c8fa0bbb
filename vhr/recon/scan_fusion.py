"""The light-stage scan: polarized gradient views fused in the template's face chart.

A Light Stage scan (Ma et al. 2007; multi-view: Ghosh et al. 2011, sec. 4-5) turns the
cross- and parallel-polarized spherical-gradient images of every camera into a diffuse
albedo map, a diffuse and a specular normal map and, from the specular normals, a
displacement map over a base mesh. vhr does it in the template's face chart
(:mod:`vhr.subject.template`, the chart the digital human's ground-truth maps live in):

1. **Base geometry** (:func:`base_geometry`): the face chart rasterized on a base mesh: per
   texel a 3D point, the smooth base normal and the surface tangents dP/d(column),
   dP/d(row) (exact per triangle). A real stage gets this mesh from multi-view stereo; here
   it is the digital human's mesh *without* the fine displacement (its face part from
   :meth:`vhr.subject.Subject.render_parts`: identity, expression and the 30 um low relief,
   no pores, creases or wrinkles), a fair stand-in for a good MVS base (docs/polarization.md).
2. **Per view** (:func:`fuse_views`): each texel is projected into the camera (OpenCV
   pixel centres), tested for visibility (a shadow ray to the camera against every part,
   :func:`vhr.render.raycast.visible`) and the eight images (4 patterns x cross/parallel)
   sampled bilinearly; :func:`vhr.recon.photometric.separate` splits them into diffuse and
   specular, from which the view's albedo, diffuse ratio vector and specular normal follow
   (:mod:`vhr.recon.photometric`, Ma et al. 2007 eq. 4-7), the view vector being the
   texel's direction to the camera centre.
3. **Fusion**: a weighted mean over the views, weight ``cos^k`` of the angle between the
   base normal and the view (views below ``min_cos`` dropped: grazing views mix in the
   silhouette, Ghosh et al. 2011 sec. 5 weight by the same angle), then normalized.
   Diffuse normals fuse the per-view unit ratio vectors (view-independent); specular normals
   fuse the per-view half vectors (each view's own reflection vector).
4. **Displacement** (:func:`scan_displacement`): the specular normals relative to the base
   normals give slopes along the base tangents (:func:`vhr.recon.photometric.slopes_in_frame`),
   integrated by a screened Poisson fit in mm (:func:`vhr.recon.photometric.integrate_height`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check
from vhr.mesh import RenderPart
from vhr.recon.photometric import (
    AXES,
    SKIN_ETA,
    STENCILS,
    albedo_from_full,
    gradient_ratio_vector,
    integrate_height,
    separate,
    slopes_in_frame,
    specular_normals,
)
from vhr.render.texture import TexelGeometry, texel_geometry
from vhr.stage.camera import Camera

POLS = ("cross", "parallel")


@dataclass(frozen=True)
class ScanSettings:
    """How a scan is fused.

    res: side of the face-chart maps (texels). cos_power: k of the ``cos^k`` view weight of
    the diffuse normals (view-independent: many views average their noise);
    spec_cos_power: that of the specular normals and the albedo (the Ghosh 2011 pattern's
    specular leak into the cross image and the rough lobe's bias grow fast away from the
    view direction: near-frontal views only); min_cos: views below this cosine (base
    normal to the camera) are dropped.
    eta: the skin's relative index for the albedo's Fresnel factors (None: no correction).
    cutoff_mm: longest wavelength (mm on the surface) the displacement takes from the
    normals (the screened Poisson fit's screening; longer ones are the base mesh's).
    stencil: what a texel's slope is the slope of in the integration
    (:func:`vhr.recon.photometric.integrate_height`): ``"central"`` (the central difference,
    as normal maps are made from displacement maps) or ``"edge"`` (the step along each edge).
    max_dev_deg: specular normals further than this from the base normal are outliers for
    the displacement (occlusion, grazing views; the skin's detail tilts the normal by a few
    degrees at these scales): their slopes count as 0 with a small weight.
    bias_mm: the slopes' local mean over this size (a Gaussian's full width at half
    maximum, mm) is removed before integrating: the rough lobe's and the polarization
    pattern's smooth bias, which the base mesh's normals already fix.
    disp_min_cos: the displacement trusts a texel fully when its best view's cosine is at
    least ``disp_min_cos + 0.1``, not at all below ``disp_min_cos`` (a linear ramp).
    offset_m: shadow-ray lift along the base normal for visibility.
    led_transmission: the LED polarizers' share of unpolarized light (None: capture.json's).
    """

    res: int = 512
    cos_power: float = 2.0
    spec_cos_power: float = 16.0
    min_cos: float = 0.3
    eta: float | None = SKIN_ETA
    cutoff_mm: float = 1.0
    stencil: str = "central"
    max_dev_deg: float = 8.0
    bias_mm: float = 8.0
    disp_min_cos: float = 0.85
    offset_m: float = 3e-4
    led_transmission: float | None = None

    def __post_init__(self) -> None:
        w = "ScanSettings()"
        check(isinstance(self.res, (int, np.integer)) and 16 <= int(self.res) <= 8192, w, "res", "an int in [16, 8192]",
              self.res)
        check(self.cos_power >= 0, w, "cos_power", ">= 0", self.cos_power)
        check(self.spec_cos_power >= 0, w, "spec_cos_power", ">= 0", self.spec_cos_power)
        check(0.0 <= self.min_cos < 1.0, w, "min_cos", "in [0, 1)", self.min_cos)
        check(self.eta is None or float(self.eta) > 1.0, w, "eta", "None or > 1", self.eta)
        check(float(self.cutoff_mm) > 0, w, "cutoff_mm", "> 0", self.cutoff_mm)
        check(self.stencil in STENCILS, w, "stencil", f"one of {STENCILS}", self.stencil)
        check(0 < float(self.max_dev_deg) <= 90, w, "max_dev_deg", "in (0, 90]", self.max_dev_deg)
        check(float(self.bias_mm) >= 0, w, "bias_mm", ">= 0 (0: keep the slopes' local mean)", self.bias_mm)
        check(0.0 <= float(self.disp_min_cos) < 1.0, w, "disp_min_cos", "in [0, 1)", self.disp_min_cos)
        check(self.led_transmission is None or 0.0 < float(self.led_transmission) <= 1.0, w, "led_transmission",
              "None or in (0, 1]", self.led_transmission)


@dataclass(frozen=True, eq=False)
class BaseGeometry(TexelGeometry):
    """The face chart on the base mesh at ``res``: the texels' points (R, R, 3) m, unit
    smooth base normals (R, R, 3), coverage and triangles of
    :class:`vhr.render.texture.TexelGeometry`, and tangent_u, tangent_v (R, R, 3) mm per
    texel column / row (dP/dc, dP/dr).
    """

    tangent_u: np.ndarray
    tangent_v: np.ndarray

    @property
    def texel_mm(self) -> float:
        """Median texel edge on the surface (mm)."""
        lu = np.linalg.norm(self.tangent_u[self.covered], axis=1)
        lv = np.linalg.norm(self.tangent_v[self.covered], axis=1)
        return float(np.median(np.minimum(lu, lv))) if self.covered.any() else 0.0


def base_parts(subject) -> tuple[list[RenderPart], RenderPart]:
    """(all render parts, the face part) of a digital human's base mesh: its mesh without
    the fine displacement (:meth:`vhr.subject.Subject.render_parts`; the detail there is only
    a normal map). Every part can hide the face; the face part carries the face chart."""
    parts = subject.render_parts()
    return parts, next(p for p in parts if p.name == "face")


def base_geometry(part: RenderPart, res: int) -> BaseGeometry:
    """Rasterize ``part``'s UV layout (the face chart) at ``res``: per texel the point, the
    smooth normal (:func:`vhr.render.texture.texel_geometry`) and the tangents per texel
    column and row in mm (exact per triangle: the triangle's edges over its texel-space
    edges)."""
    geo = texel_geometry(part, int(res))
    f = part.faces.astype(np.int64)
    P = part.vertices.astype(np.float64)[f] * 1000.0                   # (F, 3, 3) mm
    uv = part.uvs.astype(np.float64)[f]
    cr = np.stack([uv[..., 0] * res - 0.5, (1.0 - uv[..., 1]) * res - 0.5], -1)   # (F, 3, 2)
    E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], -1)          # (F, 3, 2)
    D = np.stack([cr[:, 1] - cr[:, 0], cr[:, 2] - cr[:, 0]], -1)      # (F, 2 (c, r), 2 edges)
    det = D[:, 0, 0] * D[:, 1, 1] - D[:, 0, 1] * D[:, 1, 0]
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    inv = np.stack([np.stack([D[:, 1, 1], -D[:, 0, 1]], -1), np.stack([-D[:, 1, 0], D[:, 0, 0]], -1)], -2) / det[:, None, None]
    J = np.einsum("fke,fej->fkj", E, inv)                               # (F, 3, 2): dP/dc, dP/dr
    fi = np.where(geo.covered, geo.face, 0)
    tu = np.where(geo.covered[..., None], J[fi, :, 0], 0.0)
    tv = np.where(geo.covered[..., None], J[fi, :, 1], 0.0)
    return BaseGeometry(points=geo.points, normals=geo.normals, tangent_u=tu, tangent_v=tv, covered=geo.covered,
                        face=geo.face)


@dataclass(frozen=True, eq=False)
class Scan:
    """A fused light-stage scan in the face chart (all maps (R, R[, 3]), row 0 at v = 1).

    diffuse_normals, specular_normals: (R, R, 3) float32 world unit normals (the base normal
    where no view sees the texel); albedo: (R, R) float32 diffuse albedo (luminance);
    specular_full: (R, R) float32 fused specular radiance under the full sphere;
    weight: (R, R) float32 sum of the specular view weights; n_views: (R, R) int views used;
    best_cos: (R, R) float32 the largest view cosine; seen: (R, R) bool weight > 0;
    base_normals: (R, R, 3) float32; displacement_mm: (R, R) float32 (0 where not seen);
    views: the camera names; settings: the :class:`ScanSettings`; led_transmission: used.
    """

    diffuse_normals: np.ndarray
    specular_normals: np.ndarray
    albedo: np.ndarray
    specular_full: np.ndarray
    weight: np.ndarray
    n_views: np.ndarray
    best_cos: np.ndarray
    seen: np.ndarray
    base_normals: np.ndarray
    displacement_mm: np.ndarray
    views: tuple
    settings: ScanSettings
    led_transmission: float

    @property
    def res(self) -> int:
        return self.seen.shape[0]


def check_pairs(pairs: Mapping, cameras: Sequence[Camera], where: str, pols: Sequence[str] = POLS) -> None:
    """InputErrors naming ``where`` unless ``pairs`` holds every pattern of x, y, z, full under
    each analyser of ``pols`` for every camera, each image of its camera's size."""
    for a in AXES:
        for pol in pols:
            if (a, pol) not in pairs:
                raise InputError(f"{where}: the capture lacks the polarized pair ({a}, {pol}) (need x, y, z, full x "
                                 f"{', '.join(pols)})")
    for cam in cameras:
        for a in AXES:
            for pol in pols:
                img = pairs[(a, pol)].get(cam.name)
                if img is None:
                    raise InputError(f"{where}: camera {cam.name!r} has no {a}_{pol} image")
                if np.shape(img)[:2] != (cam.height, cam.width):
                    raise InputError(f"{where}: {a}_{pol}/{cam.name} is {np.shape(img)[:2]}, its camera "
                                     f"{(cam.height, cam.width)}")


def fuse_views(pairs: Mapping, cameras: Sequence[Camera], base: BaseGeometry, occluders: Sequence[RenderPart],
               settings: ScanSettings | None = None, led_transmission: float = 0.5) -> Scan:
    """Fuse the views' separated gradients into the face chart (module docstring, steps 2-4).

    pairs: {(axis, "cross"|"parallel"): {camera name: (H, W) image}} as
    :func:`vhr.render.polarized.read_polarized_pairs` returns; cameras: the calibrated rig;
    base: :func:`base_geometry` of the base mesh's face part at ``settings.res``; occluders:
    every base part that can hide the face (visibility).
    """
    from vhr.io.images import sample_bilinear
    from vhr.render.raycast import occluder_scene, visible

    where = "fuse_views()"
    s = settings or ScanSettings()
    cams = list(cameras)
    check(len(cams) >= 1, where, "cameras", "at least one camera", len(cams))
    check(base.res == int(s.res), where, "base", f"a BaseGeometry at res {s.res}", base.res)
    check_pairs(pairs, cams, where)
    idx = np.flatnonzero(base.covered.ravel())
    P = base.points.reshape(-1, 3)[idx]
    N = base.normals.reshape(-1, 3)[idx]
    n = len(idx)
    acc_d = np.zeros((n, 3))
    acc_s = np.zeros((n, 3))
    acc_a = np.zeros(n)
    acc_sf = np.zeros(n)
    wsum = np.zeros(n)
    wsum_s = np.zeros(n)
    wsum_a = np.zeros(n)
    best = np.zeros(n)
    nv = np.zeros(n, np.int64)
    mi, scene = occluder_scene(list(occluders), where)
    for cam in cams:
        to_cam = cam.center[None] - P
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-30)
        cos = np.sum(N * to_cam, axis=1)
        cand = np.flatnonzero(cos >= max(s.min_cos, 1e-6))
        if len(cand) == 0:
            continue
        px = cam.project(P[cand])
        inside = (px[:, 0] >= 0) & (px[:, 0] <= cam.width - 1) & (px[:, 1] >= 0) & (px[:, 1] <= cam.height - 1)
        cand, px = cand[inside], px[inside]
        vis = visible(scene, P[cand], N[cand], cam, s.offset_m)
        cand, px = cand[vis], px[vis]
        if len(cand) == 0:
            continue
        stack = np.stack([np.asarray(pairs[(a, pol)][cam.name], np.float32) for pol in POLS for a in AXES], -1)
        smp = sample_bilinear(stack, px).T                                   # (8, n): cross x 4, parallel x 4
        dif, spec = separate(smp[:4], smp[4:], led_transmission)
        c = cos[cand]
        w = c ** s.cos_power
        wa = c ** s.spec_cos_power
        rd = gradient_ratio_vector(dif)
        rd /= np.maximum(np.linalg.norm(rd, axis=1, keepdims=True), 1e-12)
        ok_d = dif[3] > 1e-9
        acc_d[cand] += (w * ok_d)[:, None] * rd
        acc_a[cand] += wa * albedo_from_full(dif[3], c, s.eta)
        ns = specular_normals(spec, to_cam[cand])
        ws = wa * (spec[3] > 1e-9)
        acc_s[cand] += ws[:, None] * ns
        acc_sf[cand] += wa * spec[3]
        wsum[cand] += w
        wsum_a[cand] += wa
        wsum_s[cand] += ws
        best[cand] = np.maximum(best[cand], c)
        nv[cand] += 1
    del scene
    R = base.res

    def grid(vals, fill=0.0, ch=None):
        shape = (R * R,) if ch is None else (R * R, ch)
        g = np.full(shape, fill, np.float64)
        g[idx] = vals
        return g.reshape((R, R) if ch is None else (R, R, ch))

    seen_i = wsum > 0
    nd = np.where(seen_i[:, None], acc_d, N)
    nd /= np.maximum(np.linalg.norm(nd, axis=1, keepdims=True), 1e-12)
    nd = np.where((np.linalg.norm(acc_d, axis=1) > 0)[:, None], nd, N)
    nsp = np.where((wsum_s > 0)[:, None], acc_s, N)
    nsp /= np.maximum(np.linalg.norm(nsp, axis=1, keepdims=True), 1e-12)
    alb = np.where(seen_i, acc_a / np.maximum(wsum_a, 1e-300), 0.0)
    sf = np.where(seen_i, acc_sf / np.maximum(wsum_a, 1e-300), 0.0)
    base_n = base.normals.astype(np.float32)
    dn = grid(nd, ch=3)
    sn = grid(nsp, ch=3)
    cov = base.covered
    dn[~cov] = base_n[~cov]
    sn[~cov] = base_n[~cov]
    seen = grid(seen_i.astype(np.float64)) > 0
    partial = Scan(diffuse_normals=dn.astype(np.float32), specular_normals=sn.astype(np.float32),
                   albedo=grid(alb).astype(np.float32), specular_full=grid(sf).astype(np.float32),
                   weight=grid(wsum_s).astype(np.float32), n_views=grid(nv.astype(np.float64)).astype(np.int64),
                   best_cos=grid(best).astype(np.float32), seen=seen, base_normals=base_n,
                   displacement_mm=np.zeros((R, R), np.float32), views=tuple(c.name for c in cams), settings=s,
                   led_transmission=float(led_transmission))
    disp = scan_displacement(partial, base, s.cutoff_mm)
    from dataclasses import replace

    return replace(partial, displacement_mm=disp.astype(np.float32))


def screen_for_cutoff(texel_mm: float, cutoff_mm: float) -> float:
    """The screened Poisson weight (per texel^2) whose cut-off wavelength is ``cutoff_mm``:
    ``(2 pi texel_mm / cutoff_mm)^2`` (the fit passes wavelengths shorter than that)."""
    return float((2.0 * np.pi * float(texel_mm) / float(cutoff_mm)) ** 2)


def scan_slopes(scan: Scan, base: BaseGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(gx, gy) (R, R) mm per texel column / row of the scan's specular normals over the base."""
    return slopes_in_frame(scan.specular_normals, base.normals, base.tangent_u, base.tangent_v)


def displacement_slopes(scan: Scan, base: BaseGeometry, max_dev_deg: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(gx, gy, seen, weight), each (R, R): what :func:`scan_displacement` integrates. Robust
    weights (:class:`ScanSettings`): texels whose best view is grazing (``disp_min_cos``) or
    whose normal is more than ``max_dev_deg`` (default: the scan's) from the base normal get
    slope 0 at a weight of 1 %; the slopes' local mean over ``bias_mm`` is removed first."""
    from scipy.ndimage import gaussian_filter

    s = scan.settings
    tau = float(s.max_dev_deg if max_dev_deg is None else max_dev_deg)
    gx, gy = scan_slopes(scan, base)
    seen = scan.seen & base.covered
    cos_dev = np.sum(scan.specular_normals.astype(np.float64) * base.normals, -1)
    w = np.clip((scan.best_cos - s.disp_min_cos) / 0.1, 0.0, 1.0)
    good = seen & (cos_dev >= np.cos(np.radians(tau))) & (w > 0)
    gx, gy = np.where(good, gx, 0.0), np.where(good, gy, 0.0)
    if s.bias_mm > 0 and good.any():
        sig = float(s.bias_mm) / max(base.texel_mm, 1e-9) / 2.355
        norm = np.maximum(gaussian_filter(good.astype(np.float64), sig), 1e-6)
        gx = np.where(good, gx - gaussian_filter(gx, sig) / norm, 0.0)
        gy = np.where(good, gy - gaussian_filter(gy, sig) / norm, 0.0)
    return gx, gy, seen, np.where(good, np.maximum(w, 0.01), 0.01)


def scan_displacement(scan: Scan, base: BaseGeometry, cutoff_mm: float | None = None,
                      max_dev_deg: float | None = None, stencil: str | None = None,
                      slopes: tuple | None = None) -> np.ndarray:
    """(R, R) mm: the displacement integrated from the scan's specular normals relative to the
    base (:func:`vhr.recon.photometric.integrate_height`, screened at ``cutoff_mm``), over the
    seen texels, 0 elsewhere, with the robust weights of :func:`displacement_slopes`.
    ``cutoff_mm``, ``max_dev_deg``, ``stencil``: override the scan's settings; ``slopes``:
    :func:`displacement_slopes` of this scan at ``max_dev_deg``, when already computed."""
    s = scan.settings
    cutoff = float(s.cutoff_mm if cutoff_mm is None else cutoff_mm)
    gx, gy, seen, wt = displacement_slopes(scan, base, max_dev_deg) if slopes is None else slopes
    return integrate_height(gx, gy, seen, wt, screen=screen_for_cutoff(base.texel_mm, cutoff),
                            stencil=s.stencil if stencil is None else stencil)


# -- the scan folder ---------------------------------------------------------------------------------
def write_scan(folder: str | os.PathLike, scan: Scan, info: Mapping | None = None) -> Path:
    """Write ``folder/``: normals_specular.exr, normals_diffuse.exr (world unit normals, RGB =
    XYZ), albedo.exr, displacement_mm.exr (face chart, row 0 at v = 1), scan.npz (every map,
    the masks) and scan.json (settings, views, units); every file atomically."""
    from vhr.io.atomic import atomic_path
    from vhr.io.images import write_exr

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    write_exr(d / "normals_specular.exr", scan.specular_normals)
    write_exr(d / "normals_diffuse.exr", scan.diffuse_normals)
    write_exr(d / "albedo.exr", scan.albedo)
    write_exr(d / "displacement_mm.exr", scan.displacement_mm)
    arrays = {k: getattr(scan, k) for k in ("diffuse_normals", "specular_normals", "albedo", "specular_full", "weight",
                                            "n_views", "best_cos", "seen", "base_normals", "displacement_mm")}
    with atomic_path(d / "scan.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    meta = {"format": "vhr-scan", "version": 1, "chart": "face", "res": scan.res, "views": list(scan.views),
            "settings": asdict(scan.settings), "led_transmission": scan.led_transmission,
            "units": {"normals": "world, unit", "displacement": "mm along the base normal", "albedo": "luminance"},
            **dict(info or {})}
    with atomic_path(d / "scan.json") as tmp:
        tmp.write_text(json.dumps(meta, indent=1))
    return d


def read_capture_pairs(folder: str | os.PathLike, where: str = "vhr recon scan",
                       flag: str = "--captures") -> tuple[dict, list[Camera], dict]:
    """(pairs, cameras, capture.json) of a polarized capture folder, with one-line
    InputErrors (naming ``where`` and ``flag``) for a folder without the polarized pairs,
    pattern counts that disagree between the cameras or the pairs, and a rig that does not
    match the images."""
    from vhr.recon.captures import _calibration_path
    from vhr.render.polarized import read_polarized_pairs
    from vhr.stage.calibration import read_rig

    d = Path(folder)
    if not (d / "capture.json").is_file():
        raise InputError(f"{where}: '{flag}' must be a capture folder with capture.json, got {str(d)!r}")
    info = json.loads((d / "capture.json").read_text())
    pol = info.get("polarization")
    if not isinstance(pol, dict):
        raise InputError(f"{where}: {str(d)!r} has no polarized pairs (capture.json lacks 'polarization'; write one "
                         "with vhr.render.polarized.write_polarized_captures)")
    axes = list(pol.get("axes", []))
    missing = [a for a in AXES if a not in axes]
    if missing:
        raise InputError(f"{where}: the capture has the patterns {axes}, the scan needs {list(AXES)} "
                         f"(missing {missing})")
    gd = d / "gradients"
    counts = {}
    for a in AXES:
        for p in POLS:
            sub = gd / f"{a}_{p}"
            counts[f"{a}_{p}"] = len(list(sub.glob("*.exr"))) if sub.is_dir() else 0
    if len(set(counts.values())) != 1:
        raise InputError(f"{where}: mismatched pattern counts in {str(gd)!r}: " +
                         ", ".join(f"{k}={v}" for k, v in counts.items()) + " (every pattern needs one image a camera)")
    pairs = read_polarized_pairs(d, AXES)
    cams = read_rig(_calibration_path(d))
    names = [c.name for c in cams]
    if sorted(names) != sorted(info.get("views", [])):
        raise InputError(f"{where}: the calibration's cameras {names} are not capture.json's views {info.get('views')}")
    check_pairs(pairs, cams, where)
    return pairs, cams, info
