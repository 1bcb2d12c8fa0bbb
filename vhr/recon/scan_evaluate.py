"""``vhr recon scan-evaluate``: a simulated light-stage scan scored against the digital human.

1. **Capture** (:func:`render_capture`): the digital human (default: ``default``, seed 0,
   neutral, 1K maps) under the capture sphere's four gradient patterns, cross- and
   parallel-polarized (:func:`vhr.render.polarized.write_polarized_captures`, arrangement
   ``ghosh2011``, or ``ma2007`` with ``--polarization ma2007``), seen by the ``mvs-12`` rig
   cropped to the face (:func:`vhr.recon.captures.crop_rig`).
   The folder is cached in the work folder and reused when its settings match.
2. **Scan** (:func:`vhr.recon.scan_fusion.fuse_views`) over the base mesh: the subject's
   mesh without the fine displacement (the stand-in for the stage's multi-view stereo
   base, docs/polarization.md).
3. **Truth** (:func:`truth_maps`) at the scan's resolution R in the face chart: the skin's
   displacement map area-averaged to R; the exact shading normals the renderer uses (the
   normal map of that displacement, :func:`vhr.subject.skin.normal_map`, in the base
   mesh's shading frame: s = dP/du projected on the tangent plane, t = n x s, as Mitsuba's
   ``normalmap`` BSDF does); the albedo's luminance area-averaged to R (also the
   cavity-shaded albedo the normal-mapped render multiplies in, reported beside it).
4. **Scores** on the visible face: face-chart texels seen by a camera at a view cosine of
   at least 0.5 and at least 2 texels inside the chart. The chart is split in two by u:
   the validation half (u < 0.5) chooses the displacement's integration stencil
   (:data:`vhr.recon.photometric.STENCILS`), its cut-off wavelength, its outlier
   threshold (:class:`~vhr.recon.scan_fusion.ScanSettings` ``max_dev_deg``) and its
   constant offset (normals give a height field up to a constant: where the mean skin
   surface lies is the base mesh's business, and the stand-in base is the surface *without*
   the displacement, whose grooves and pores all point inwards), the test half (u >= 0.5)
   is scored once. Median angular error (degrees) of the specular and diffuse normals and
   of the base mesh's normals alone; the albedo's median relative error; the displacement's
   mean absolute error (mm) beside the zero map's, the constant map's (its constant chosen
   on the validation half too), the scan's without the offset, and the ceiling
   (``disp_l1_exact_normals_mm``): the exact shading normals through the same integration,
   weights and masks, their stencil, cut-off (:data:`CEILING_CUTOFFS_MM`) and offset chosen on the
   validation half the same way: what the integration reaches when the normals are exact.

The last line is ``normal_err_deg=<x> albedo_rel_err=<y> disp_l1_mm=<z> disp_l1_zero_mm=<w>``
(test half; x: the specular normals). The run writes ``results.json`` and its section of
docs/results.md (``scan``, ``scan-fast``; :func:`vhr.io.results.write_results`).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from vhr.errors import check
from vhr.recon.photometric import STENCILS
from vhr.recon.scan_fusion import (
    BaseGeometry,
    Scan,
    ScanSettings,
    base_geometry,
    base_parts,
    displacement_slopes,
    fuse_views,
    read_capture_pairs,
    scan_displacement,
    write_scan,
)

log = logging.getLogger(__name__)

FULL = dict(width=2048, views=None, spp=16, res=1024)
FAST = dict(width=512, views=(1, 2, 3, 4, 8, 9), spp=36, res=256)
CUTOFFS_MM = (0.5, 1.0, 2.0, 4.0)
MAX_DEV_DEG = (4.0, 8.0, 16.0)
#: the ceiling's cut-offs (the exact normals through the same integration: no bias to screen
#: off, so longer wavelengths are offered too) and no outlier threshold
CEILING_CUTOFFS_MM = CUTOFFS_MM + (16.0, 64.0)
MIN_SCORE_COS = 0.5
#: the capture's Mitsuba sampler: stratified samples give the smooth gradient patterns'
#: ratio images about a third less noise than independent ones at equal spp
SAMPLER = "multijitter"


def _area(img: np.ndarray, res: int) -> np.ndarray:
    import cv2

    a = np.asarray(img, dtype=np.float32)
    if a.shape[0] == res:
        return a.copy()
    return cv2.resize(a, (res, res), interpolation=cv2.INTER_AREA)


def shading_frame(base: BaseGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, t, n), each (R, R, 3): Mitsuba's shading frame on the base mesh (s = dP/du made
    orthogonal to the smooth normal n, t = n x s), the frame of the tangent-space normal map."""
    n = base.normals
    tu = base.tangent_u
    s = tu - np.sum(tu * n, -1, keepdims=True) * n
    s /= np.maximum(np.linalg.norm(s, axis=-1, keepdims=True), 1e-12)
    return s, np.cross(n, s), n


def truth_maps(subject, base: BaseGeometry) -> dict:
    """The digital human's exact maps at the base's resolution (module docstring, step 3):
    {"displacement_mm": (R, R), "normals": (R, R, 3) world, "albedo": (R, R) luminance,
    "albedo_shaded": (R, R)}."""
    from vhr.render.polarized import LUMINANCE
    from vhr.subject.skin import normal_map

    R = base.res
    sk = subject.skin
    check(sk.res >= R, "truth_maps()", "base", f"a resolution <= the skin's {sk.res}", R)
    disp = _area(sk.displacement_mm, R)
    m = normal_map(disp, "face").astype(np.float64) * 2.0 - 1.0
    m /= np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
    s, t, n = shading_frame(base)
    nw = m[..., :1] * s + m[..., 1:2] * t + m[..., 2:3] * n
    nw /= np.maximum(np.linalg.norm(nw, axis=-1, keepdims=True), 1e-12)
    alb = _area(np.asarray(sk.albedo, np.float32) @ LUMINANCE.astype(np.float32), R)
    shaded = _area(np.asarray(sk.shaded_albedo, np.float32) @ LUMINANCE.astype(np.float32), R)
    return {"displacement_mm": disp.astype(np.float64), "normals": nw, "albedo": alb.astype(np.float64),
            "albedo_shaded": shaded.astype(np.float64)}


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...) degrees between (..., 3) unit vectors."""
    c = np.clip(np.sum(a * b, axis=-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-30),
                -1.0, 1.0)
    return np.degrees(np.arccos(c))


def score_masks(scan: Scan, base: BaseGeometry) -> dict:
    """{"face", "validation", "test", "test-frontal"}: (R, R) bool masks of the visible face,
    its halves and the test half's texels with a view within 18 degrees (cos >= 0.95)."""
    from scipy.ndimage import binary_erosion

    R = scan.res
    inner = binary_erosion(base.covered, iterations=2)
    face = scan.seen & inner & (scan.best_cos >= MIN_SCORE_COS)
    u = (np.arange(R) + 0.5) / R
    left = np.broadcast_to(u[None, :] < 0.5, (R, R))
    return {"face": face, "validation": face & left, "test": face & ~left,
            "test-frontal": face & ~left & (scan.best_cos >= 0.95)}


def scores(scan: Scan, truth: dict, mask: np.ndarray, disp: np.ndarray) -> dict:
    """The scores on ``mask`` of a scan with the displacement ``disp``."""
    if not mask.any():
        return {k: float("nan") for k in ("normal_err_deg", "diffuse_err_deg", "base_err_deg", "albedo_rel_err",
                                          "albedo_shaded_rel_err", "albedo_scale", "disp_l1_mm", "disp_l1_zero_mm",
                                          "texels")}
    tn = truth["normals"][mask]
    ta = truth["albedo"][mask]
    ea = scan.albedo[mask].astype(np.float64)
    td = truth["displacement_mm"][mask]
    return {
        "normal_err_deg": float(np.median(angle_deg(scan.specular_normals[mask].astype(np.float64), tn))),
        "diffuse_err_deg": float(np.median(angle_deg(scan.diffuse_normals[mask].astype(np.float64), tn))),
        "base_err_deg": float(np.median(angle_deg(scan.base_normals[mask].astype(np.float64), tn))),
        "albedo_rel_err": float(np.median(np.abs(ea - ta) / np.maximum(ta, 1e-6))),
        "albedo_shaded_rel_err": float(np.median(np.abs(ea - truth["albedo_shaded"][mask])
                                                 / np.maximum(truth["albedo_shaded"][mask], 1e-6))),
        "albedo_scale": float(np.median(ea / np.maximum(ta, 1e-6))),
        "disp_l1_mm": float(np.mean(np.abs(disp[mask] - td))),
        "disp_l1_zero_mm": float(np.mean(np.abs(td))),
        "texels": int(mask.sum()),
    }


def _choose_displacement(scan: Scan, base, truth: dict, vm: np.ndarray, cutoffs, taus, stencils=STENCILS):
    """The scan's displacement for each stencil, cut-off (mm) and outlier threshold (deg),
    each with its offset (the median residual on the validation mask ``vm``): (every
    (validation L1, stencil, cut-off, threshold, offset), (the best's stencil, cut-off,
    threshold, offset, (R, R) map))."""
    td = truth["displacement_mm"]
    val, best = [], None
    for tau in taus:
        slopes = displacement_slopes(scan, base, tau)      # the same for every stencil and cut-off
        for st in stencils:
            for c in cutoffs:
                d = scan_displacement(scan, base, c, tau, st, slopes)
                off = float(np.median((td - d)[vm])) if vm.any() else 0.0
                val.append((scores(scan, truth, vm, d + off)["disp_l1_mm"], st, c, tau, off))
                if best is None or val[-1] < best[0]:
                    best = (val[-1], d)
    (_, st, c, tau, off), d = best
    return val, (st, c, tau, off, d)


def render_capture(folder: Path, subject, spec: str, *, width: int, views: Sequence[int] | None, spp: int,
                   seed: int = 0, arrangement: str = "ghosh2011", show_progress: bool = True
                   ) -> tuple[Path, float, bool]:
    """(folder, seconds, reused): the polarized gradient capture of ``subject`` (module
    docstring, step 1) under the LED polarizer ``arrangement``, reused when
    ``folder/capture.json`` records the same settings."""
    from vhr.recon.captures import DEFAULT_STAGE, select_cameras
    from vhr.render.crop import crop_rig, face_points
    from vhr.render.polarized import PolarizedSettings, write_polarized_captures
    from vhr.stage.presets import load_rig, load_stage

    key = {"spec": spec, "width": int(width), "views": None if views is None else [int(v) for v in views],
           "spp": int(spp), "seed": int(seed), "texture_res": int(subject.skin.res), "rig": "mvs-12",
           "crop": "face", "stage": DEFAULT_STAGE, "arrangement": arrangement, "sampler": SAMPLER}
    man = folder / "capture.json"
    if man.is_file():
        try:
            if json.loads(man.read_text()).get("subject", {}).get("scan_eval_key") == key:
                return folder, 0.0, True
        except (OSError, ValueError) as exc:    # a damaged manifest: the capture is rendered again
            log.warning("%s: capture.json unreadable (%s); rendering the capture again", folder, exc)
    t0 = time.perf_counter()
    cams = select_cameras(load_rig("mvs-12", width=int(width)), views)
    cams = crop_rig(cams, "face", face_points(subject))
    dome = load_stage(DEFAULT_STAGE)
    settings = PolarizedSettings(spp=int(spp), seed=int(seed), sampler=SAMPLER, arrangement=arrangement)
    write_polarized_captures(folder, subject.render_parts(), dome, cams, settings,
                             subject_info={"spec": spec, "scan_eval_key": key}, show_progress=show_progress)
    return folder, time.perf_counter() - t0, False


def run(out: str = "scan-eval", *, fast: bool = False, subject_spec: str = "default", width: int | None = None,
        views: Sequence[int] | None = None, spp: int | None = None, res: int | None = None,
        polarization: str = "ghosh2011", show_progress: bool = True, printer=print) -> dict:
    """Capture, scan and score (module docstring); returns the summary dict. ``polarization``:
    the LED polarizer arrangement, "ghosh2011" (multi-view) or "ma2007" (exact per camera,
    :data:`vhr.render.polarized.ARRANGEMENTS`); the capture is kept per arrangement."""
    from vhr.io.results import markdown_table, write_results
    from vhr.subject import from_spec

    t_run = time.perf_counter()
    cfg = dict(FAST if fast else FULL)
    for k, v in (("width", width), ("views", views), ("spp", spp), ("res", res)):
        if v is not None:
            cfg[k] = tuple(v) if k == "views" else int(v)
    R = int(cfg["res"])
    from vhr.render.polarized import LINEAR

    check(polarization in LINEAR, "vhr recon scan-evaluate", "--polarization", f"one of {LINEAR}", polarization)
    tag = "" if polarization == "ghosh2011" else f"-{polarization}"     # the default's folders keep their names
    check(R >= 16 and (R & (R - 1)) == 0, "vhr recon scan-evaluate", "--res", "a power of two >= 16", R)
    out_p = Path(out)
    out_p.mkdir(parents=True, exist_ok=True)
    subject = from_spec(subject_spec)
    check(subject.skin.res >= R, "vhr recon scan-evaluate", "--res", f"<= the subject's face map {subject.skin.res}", R)
    cap, t_cap, reused = render_capture(out_p / f"captures{tag}", subject, subject_spec, width=cfg["width"], views=cfg["views"],
                                        spp=cfg["spp"], arrangement=polarization, show_progress=show_progress)
    printer(f"capture: {cap} ({'reused' if reused else f'{t_cap:.0f} s'})")
    t0 = time.perf_counter()
    pairs, cams, info = read_capture_pairs(cap)
    parts, face = base_parts(subject)
    base = base_geometry(face, R)
    settings = ScanSettings(res=R)
    led_t = float(info["polarization"].get("led_transmission", 0.5))
    scan = fuse_views(pairs, cams, base, parts, settings, led_t)
    truth = truth_maps(subject, base)
    masks = score_masks(scan, base)
    # the choices, on the validation half: the displacement's cut-off wavelength and its
    # offset (normals fix a height field up to a constant; the base mesh, not the normals,
    # says where the skin's mean surface is)
    vm = masks["validation"]
    td = truth["displacement_mm"]
    val, (best_st, best_c, best_tau, offset, d_best) = _choose_displacement(scan, base, truth, vm, CUTOFFS_MM,
                                                                           MAX_DEV_DEG)
    const = float(np.median(td[vm])) if vm.any() else 0.0        # the constant map's baseline, same advantage
    disp = np.where(scan.seen, d_best + offset, 0.0)
    exact = replace(scan, specular_normals=truth["normals"].astype(np.float32))
    val_x, (ceil_st, ceil_c, _, ceil_off, d_x) = _choose_displacement(exact, base, truth, vm, CEILING_CUTOFFS_MM,
                                                                      (90.0,))
    disp_x = np.where(scan.seen, d_x + ceil_off, 0.0)
    scan = replace(scan, settings=replace(settings, cutoff_mm=best_c, max_dev_deg=best_tau, stencil=best_st),
                   displacement_mm=disp.astype(np.float32))
    t_scan = time.perf_counter() - t0
    write_scan(out_p / f"scan{tag}", scan,
               {"captures": str(cap), "base_mesh": f"{subject_spec} without the fine displacement"})
    rows = []
    for name in ("test", "test-frontal", "validation", "face"):
        mk = masks[name]
        sc = scores(scan, truth, mk, disp)
        sc["disp_l1_no_offset_mm"] = float(np.mean(np.abs(disp - offset - td)[mk])) if mk.any() else float("nan")
        sc["disp_l1_const_mm"] = float(np.mean(np.abs(const - td)[mk])) if mk.any() else float("nan")
        sc["disp_l1_exact_normals_mm"] = float(np.mean(np.abs(disp_x - td)[mk])) if mk.any() else float("nan")
        rows.append({"region": name, **{k: (round(v, 5) if isinstance(v, float) else v) for k, v in sc.items()}})
    cut_rows = [{"stencil": st, "cutoff_mm": c, "max_dev_deg": tau, "validation_disp_l1_mm": round(v, 5),
                 "offset_mm": round(o, 5)} for v, st, c, tau, o in sorted(val, key=lambda x: x[1:4])]
    test = scores(scan, truth, masks["test"], disp)
    summary = {"normal_err_deg": round(test["normal_err_deg"], 3), "albedo_rel_err": round(test["albedo_rel_err"], 4),
               "disp_l1_mm": round(test["disp_l1_mm"], 5), "disp_l1_zero_mm": round(test["disp_l1_zero_mm"], 5)}
    table = markdown_table(rows)
    printer(table)
    printer(markdown_table(cut_rows))
    printer(f"chosen stencil {best_st}, cut-off {best_c:g} mm, outlier threshold {best_tau:g} deg, offset "
            f"{offset:+.4f} mm (constant map {const:+.4f} mm; ceiling: exact normals, stencil {ceil_st}, cut-off "
            f"{ceil_c:g} mm of {list(CEILING_CUTOFFS_MM)}, offset {ceil_off:+.4f} mm); scan {t_scan:.1f} s, capture {t_cap:.0f} s; texel "
            f"{base.texel_mm:.3f} mm; views {len(cams)} ({cams[0].width}x{cams[0].height} px)")
    name = "scan-fast" if fast else "scan"
    command = "vhr recon scan-evaluate" + (" --fast" if fast else "")
    for k, v in (("width", width), ("views", views), ("spp", spp), ("res", res)):
        if v is not None:
            name += f"-{k}{'-'.join(map(str, v)) if k == 'views' else v}"
            command += f" --{k} {','.join(map(str, v)) if k == 'views' else v}"
    if subject_spec != "default":
        command += f" --subject {subject_spec}"
    if tag:
        name += f"-polarization{tag}"
        command += f" --polarization {polarization}"
    write_results(name, out_p, command=command,
                  split="face-chart texels seen at cos >= 0.5: validation u < 0.5 chose the displacement's "
                        f"integration stencil ({best_st} of {list(STENCILS)}), its cut-off "
                        f"({best_c:g} mm of {list(CUTOFFS_MM)}), the outlier threshold ({best_tau:g} deg of "
                        f"{list(MAX_DEV_DEG)}) and the offset ({offset:+.4f} mm; the constant map's "
                        f"{const:+.4f} mm), and the ceiling's stencil and cut-off (exact normals: {ceil_st}, {ceil_c:g} mm of "
                        f"{list(CEILING_CUTOFFS_MM)}) and offset; test u >= 0.5 scored",
                  table=rows, summary=summary,
                  config=dict(subject=subject_spec, rig="mvs-12 face crop", width=cfg["width"],
                              views="all" if cfg["views"] is None else list(cfg["views"]), spp=cfg["spp"], res=R,
                              arrangement=polarization, base_mesh="subject mesh without the fine displacement",
                              texel_mm=round(base.texel_mm, 4)),
                  seconds=time.perf_counter() - t_run,
                  notes="Angles in degrees against the exact shading normals (the normal map of the skin's displacement "
                        "area-averaged to the scan's resolution, in the base mesh's frame); base_err_deg: the base "
                        "mesh's normals alone. Albedo: luminance, Fresnel-corrected (eta 1.4); albedo_shaded: against "
                        "the cavity-darkened albedo the render uses. Displacement: mm, mean absolute error with the "
                        "validation's offset (no_offset: without it); zero: the zero map's; const: the constant map "
                        "with its own validation offset; exact_normals: the ceiling, the exact shading normals through "
                        "the same integration (weights, masks), its stencil, cut-off and offset chosen on validation."
                        "\n\nValidation sweep of the displacement's settings:\n\n"
                        + markdown_table(cut_rows),
                  extra=dict(validation_sweep=cut_rows,
                             ceiling_sweep=[{"stencil": st, "cutoff_mm": c, "validation_disp_l1_mm": round(v, 5),
                                             "offset_mm": round(o, 5)}
                                            for v, st, c, _, o in sorted(val_x, key=lambda x: x[1:3])]))
    printer(" ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    return summary
