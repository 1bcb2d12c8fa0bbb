"""``vhr validate polarization``: the polarized capture against the unpolarized renderer.

Checks (:func:`validate_polarization`), every camera of the rig, the full-on pattern:

- **sum rule**: parallel + cross = the unpolarized render x the LED polarizers'
  transmission (1/2 for ideal polarizers), on a sphere whose BSDF is a blend of a
  depolarizing Lambertian base and a GGX ideal conductor (a diffuse + specular BSDF whose
  reflectance does not depend on the incident polarization, so the rule is exact and
  anything beyond the Monte Carlo noise is a renderer error). The noise floor is the same
  measure between two unpolarized renders of different seeds. The same ratio on a
  skin-like ``pplastic`` sphere is reported beside it: a dielectric reflects s-polarized
  light more than p-polarized light (Fresnel), so there the polarized stage's total
  differs from the unpolarized one by a physical amount, not noise.
- **cross-polarized specular**: the cross image over the parallel image of a perfectly
  specular sphere (an ideal conductor), per camera, for the arrangement under test
  (``ghosh2011`` by default), for Ma et al. 2007's per-camera pattern (the renderer's
  exact case) and for circular polarizers; also the fraction over the sphere's centre
  (normals within 30 degrees of the view), where a face's skin mostly is, and the skin
  sphere's cross/parallel.
- **sheets vs emitter**: the emitter plugin's images against the LED disks behind Mitsuba
  ``polarizer`` sheets (one camera, the full and x-gradient patterns).
- **cost**: polarized (Stokes) render time over the unpolarized one, same scene, same spp,
  warm kernels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vhr.errors import check
from vhr.mesh import Material, RenderPart
from vhr.render import polarized as P
from vhr.stage.camera import Camera


@dataclass(frozen=True)
class PolarizationValidation:
    """Numbers of :func:`validate_polarization`.

    pol_sum_rel_err: |sum(parallel + cross) - T sum(unpolarized)| / (T sum(unpolarized)) over
        all cameras' pixels, diffuse + ideal-conductor sphere. sum_noise: the same measure
        between two unpolarized seeds. skin_sum_ratio: sum(parallel + cross) / (T sum(unpolarized))
        of the pplastic sphere.
    cross_specular_frac: the largest cross / parallel over the rig's cameras, mirror sphere,
        ``arrangement``. cross_frac: (K,) per camera; cross_frac_centre: (K,) over the normals
        within 30 degrees of the view; ma2007_frac: (K,) with Ma 2007's per-camera pattern.
    sheets_rel_diff: {pattern: |S0 sheets - S0 emitter| / S0 emitter (image sums)}.
    slowdown: polarized over unpolarized render seconds (same scene, same spp).
    rows: the printed table, (check, value, detail) tuples.
    """

    pol_sum_rel_err: float
    sum_noise: float
    skin_sum_ratio: float
    cross_specular_frac: float
    cross_frac: np.ndarray
    cross_frac_centre: np.ndarray
    ma2007_frac: np.ndarray
    sheets_rel_diff: dict
    slowdown: float
    arrangement: str
    cameras: list
    res: int
    spp: int
    seconds: float
    rows: list = field(default_factory=list)

    def table(self) -> str:
        w = max(len(r[0]) for r in self.rows)
        v = max(len(r[1]) for r in self.rows)
        return "\n".join(f"{c:<{w}}  {val:<{v}}  {d}" for c, val, d in self.rows)

    def last_line(self) -> str:
        return f"pol_sum_rel_err={self.pol_sum_rel_err:.4g} cross_specular_frac={self.cross_specular_frac:.4g}"


def _sphere(name: str, kind: str, radius: float = 0.1) -> list[RenderPart]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    return [RenderPart(name, m.vertices, m.faces, normals=m.vertex_normals, material=Material(kind=kind))]


#: The sum rule's sphere: 0.6 Lambertian (depolarizing) + 0.4 GGX ideal conductor (alpha 0.15).
SUM_RULE_BSDF = {"type": "blendbsdf", "weight": 0.4,
                 "bsdf_0": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}},
                 "bsdf_1": {"type": "roughconductor", "eta": P.PEC_ETA, "k": 0.0, "alpha": 0.15}}


def _centre_mask(cam: Camera, radius: float, frac: float = 0.5) -> np.ndarray:
    """(H, W) pixels within ``frac`` of the projected radius of a sphere at the origin
    (0.5: normals within 30 degrees of the view)."""
    c = cam.project(np.zeros((1, 3)))[0]
    r_px = cam.K[0, 0] * radius / float(np.linalg.norm(cam.center))
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    return (xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= (frac * r_px) ** 2


def validate_polarization(res: int = 64, spp: int = 16, rig: str = "mvs-12", stage: str = "capture-sphere",
                          arrangement: str = "ghosh2011", seed: int = 0, timing_parts=None,
                          views=None, show_progress: bool = True) -> PolarizationValidation:
    """Run the checks of the module docstring at ``res`` pixels wide and ``spp`` samples.

    views: indices of the rig's cameras to use (default all); timing_parts: render parts
    for the cost measurement (default the skin sphere).
    """
    from vhr.progress import progress
    from vhr.stage.patterns import gradient
    from vhr.stage.presets import load_rig, load_stage

    check(int(res) >= 8, "validate_polarization()", "res", ">= 8 pixels", res)
    check(int(spp) >= 1, "validate_polarization()", "spp", ">= 1", spp)
    check(arrangement in P.ARRANGEMENTS, "validate_polarization()", "arrangement", f"one of {P.ARRANGEMENTS}", arrangement)
    t0 = time.perf_counter()
    dome = load_stage(stage)
    cams = load_rig(rig, width=int(res))
    if views is not None:
        ids = [int(i) for i in views]
        check(len(ids) >= 1 and all(0 <= i < len(cams) for i in ids), "validate_polarization()", "views",
              f"indices in [0, {len(cams) - 1}]", ids)
        cams = [cams[i] for i in ids]
    full = gradient(dome, "full")
    s = P.PolarizedSettings(arrangement=arrangement, spp=int(spp), seed=int(seed))
    T = s.led_transmission
    rows: list = []

    # (a) the sum rule, every camera
    sumball = _sphere("ball", "diffuse")
    bs = {"ball": SUM_RULE_BSDF}
    pol_sum = unp_sum = unp2_sum = 0.0
    for k, cam in enumerate(progress(cams, desc="sum rule", disable=not show_progress)):
        sk = P.PolarizedSettings(arrangement=arrangement, spp=int(spp), seed=int(seed) + 17 * k)
        im = P.render_polarized(sumball, dome, full, cam, sk, bsdfs=bs)
        un, _ = P.render_unpolarized(sumball, dome, full, cam, sk, bsdfs=bs)
        un2, _ = P.render_unpolarized(sumball, dome, full, cam, P.PolarizedSettings(spp=int(spp), seed=int(seed) + 17 * k + 1),
                                      bsdfs=bs)
        pol_sum += float(im.total.sum())
        unp_sum += float(un.sum())
        unp2_sum += float(un2.sum())
    err = abs(pol_sum - T * unp_sum) / max(T * unp_sum, 1e-30)
    noise = abs(unp2_sum - unp_sum) / max(unp_sum, 1e-30)
    rows.append(("sum rule (diffuse + ideal conductor)", f"{err:.4g}",
                 f"|sum(par + cross) - {T:g} sum(unpolarized)| / ({T:g} sum(unpolarized)), {len(cams)} cameras; "
                 f"noise floor (two unpolarized seeds) {noise:.4g}"))
    skin = _sphere("skin", "skin")
    cam0 = cams[min(2, len(cams) - 1)]
    im = P.render_polarized(skin, dome, full, cam0, s)
    un, _ = P.render_unpolarized(skin, dome, full, cam0, s)
    skin_ratio = float(im.total.sum() / max(T * un.sum(), 1e-30))
    rows.append(("sum ratio, pplastic skin sphere", f"{skin_ratio:.4f}",
                 f"sum(par + cross) / ({T:g} sum(unpolarized)), {cam0.name}: Fresnel reflects s more than p (physical)"))

    # (b) the mirror sphere's cross-polarized image, every camera
    mirror = _sphere("mirror", "mirror")
    fr, frc, ma, ci = [], [], [], []
    for cam in progress(cams, desc="mirror sphere", disable=not show_progress):
        im = P.render_polarized(mirror, dome, full, cam, s)
        m = _centre_mask(cam, 0.1)
        fr.append(float(im.cross.sum() / max(im.parallel.sum(), 1e-30)))
        frc.append(float(im.cross[m].sum() / max(im.parallel[m].sum(), 1e-30)))
        sm = P.PolarizedSettings(arrangement="ma2007", spp=int(spp), seed=int(seed))
        im2 = P.render_polarized(mirror, dome, full, cam, sm)
        ma.append(float(im2.cross.sum() / max(im2.parallel.sum(), 1e-30)))
        im3 = P.render_polarized(mirror, dome, full, cam, P.PolarizedSettings(arrangement="circular", spp=int(spp)))
        ci.append(float(im3.cross.sum() / max(im3.parallel.sum(), 1e-30)))
    fr, frc, ma, ci = np.array(fr), np.array(frc), np.array(ma), np.array(ci)
    for k, cam in enumerate(cams):
        v, _ = P.camera_view_up(cam)
        el = np.degrees(np.arcsin(np.clip(v[1], -1, 1)))
        az = np.degrees(np.arctan2(v[0], v[2]))
        rows.append((f"mirror cross/parallel {cam.name}", f"{fr[k]:.4f}",
                     f"az {az:+.0f} el {el:+.0f}: {arrangement}; centre (normals < 30 deg) {frc[k]:.4f}; "
                     f"ma2007 for this camera {ma[k]:.2e}; circular {ci[k]:.2e}"))
    rows.append((f"mirror cross/parallel, worst ({arrangement})", f"{fr.max():.4f}",
                 f"goal 0.01; centre worst {frc.max():.4f}; ma2007 per camera worst {ma.max():.2e}; "
                 f"circular worst {ci.max():.2e}"))
    imc = P.render_polarized(skin, dome, full, cam0, P.PolarizedSettings(arrangement="circular", spp=int(spp)))
    iml = P.render_polarized(skin, dome, full, cam0, P.PolarizedSettings(arrangement="ghosh2011", spp=int(spp)))
    rows.append(("skin sphere cross/parallel", f"{iml.cross.sum() / iml.parallel.sum():.4f}",
                 f"{cam0.name}, ghosh2011 (1 = no separation); circular "
                 f"{imc.cross.sum() / imc.parallel.sum():.4f} (a dielectric beyond Brewster's angle keeps the handedness)"))
    if arrangement == "ghosh2011":  # Ghosh 2011's own pairing: fixed analysers, the LEDs switch
        sl = P.PolarizedSettings(arrangement=arrangement, pair_by="lights", spp=int(spp), seed=int(seed))
        im = P.render_polarized(mirror, dome, full, cam0, sl)
        im2 = P.render_polarized(skin, dome, full, cam0, sl)
        im3 = P.render_polarized(skin, dome, full, cam0, s)
        rows.append(("mirror cross/parallel, LEDs switched", f"{im.cross.sum() / im.parallel.sum():.4f}",
                     f"{cam0.name}: vertical analyser, longitude (parallel) vs latitude (cross) LED polarizers; "
                     f"skin sphere cross/parallel {im2.cross.sum() / im2.parallel.sum():.4f} (analyser turned: "
                     f"{im3.cross.sum() / im3.parallel.sum():.4f})"))

    # (c) the emitter plugin vs polarizer sheets in front of the LED disks
    sheets = {}
    lin = arrangement if arrangement in P.LINEAR else "ghosh2011"  # sheets are linear polarizers
    for axis in ("full", "x"):
        pat = gradient(dome, axis)
        se = P.PolarizedSettings(arrangement=lin, spp=int(spp) * 4, seed=int(seed))
        ss = P.PolarizedSettings(arrangement=lin, method="sheets", spp=int(spp) * 4, seed=int(seed))
        a = P.render_polarized(skin, dome, pat, cam0, se)
        b = P.render_polarized(skin, dome, pat, cam0, ss)
        d = abs(float(b.total.sum()) - float(a.total.sum())) / max(float(a.total.sum()), 1e-30)
        dc = abs(float(b.cross.sum()) - float(a.cross.sum())) / max(float(a.cross.sum()), 1e-30)
        sheets[axis] = d
        rows.append((f"sheets vs emitter, gradient-{axis}", f"{d:.4f}",
                     f"|S0 sheets - S0 emitter| / S0 emitter (sums), cross {dc:.4f}; {lin}, {cam0.name}, pplastic sphere, "
                     f"{4 * int(spp)} spp; emitter {a.seconds:.2f} s, sheets {b.seconds:.2f} s"))

    # (d) cost, warm kernels, same scene and spp
    tp = timing_parts if timing_parts is not None else skin
    ct = cam0.scaled(max(int(res), 256))  # big enough that the render, not the call, is timed
    P.render_polarized(tp, dome, full, ct, s)
    P.render_unpolarized(tp, dome, full, ct, s)
    tpol, tun = [], []
    for _ in range(5):  # interleaved, the fastest of each: other jobs share the machine
        tpol.append(P.render_polarized(tp, dome, full, ct, s).seconds)
        tun.append(P.render_unpolarized(tp, dome, full, ct, s)[1])
    slow = min(tpol) / max(min(tun), 1e-9)
    rows.append(("slowdown polarized / unpolarized", f"{slow:.2f}",
                 f"{min(tpol):.3f} s vs {min(tun):.3f} s ({P.polarized_variant_name()} + stokes vs llvm_ad_rgb, same "
                 f"BSDFs and lights), {ct.width}x{ct.height}, {spp} spp, fastest of 5"))
    return PolarizationValidation(err, noise, skin_ratio, float(fr.max()), fr, frc, ma, sheets, slow, arrangement,
                                  [c.name for c in cams], int(res), int(spp), time.perf_counter() - t0, rows)
