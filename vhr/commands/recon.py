"""``vhr recon``: capture, frame, evaluate (seed ch. 3, phases 1-2).

* ``vhr recon capture --subject seed:3:smile --out DIR [--template] [--crop face]``: simulate
  a capture folder (the ``mvs-12`` rig, flat blue light, monochrome EXR, OpenCV calibration;
  with ``--template`` also template.npz, for the reference subject; with ``--crop`` only a
  window of each sensor, e.g. the face, at the full ``--width`` sampling).
* ``vhr recon frame --captures DIR --template DIR --out DIR``: landmarks, rigid
  registration, Laplacian deformation and 5 warping iterations; writes mesh.obj (template
  topology), result.npz (every stage) and report.json.
* ``vhr recon evaluate [--fast]``: simulated captures of target identities x expressions,
  reconstructed and scored against exact geometry; writes results.json, its section of
  docs/results.md and report.html; the last line is
  ``median_err_mm=<x> p90_err_mm=<y> corr_err_mm=<z> landmark_only_mm=<w> seconds=<s>``.
* ``vhr recon scan --captures DIR --out DIR``: the light-stage scan of a polarized
  spherical-gradient capture (Ma et al. 2007, Ghosh et al. 2011): diffuse albedo, diffuse and
  specular normal maps and a displacement map in the face chart (:mod:`vhr.recon.scan_fusion`).
* ``vhr recon scan-evaluate [--fast]``: render the digital human's polarized capture, scan it
  and score it against its exact normals, albedo and displacement; the last line is
  ``normal_err_deg=<x> albedo_rel_err=<y> disp_l1_mm=<z> disp_l1_zero_mm=<w>``.
"""

from __future__ import annotations

import argparse

from vhr.commands.common import (
    add_group,
    add_leaf,
    add_subject_flags,
    int_list,
    positive_int,
    progress_enabled,
    subject_parts,
)
from vhr.errors import InputError


def _warping_flags(p) -> None:
    """The pipeline settings ``frame`` and ``evaluate`` share."""
    p.add_argument("--iterations", type=int, default=5, help="warping iterations (0: landmarks only)")
    p.add_argument("--polish", type=int, default=4,
                   help="stereo-only iterations after them, each on recomputed flows (0: the seed's schedule only)")
    p.add_argument("--dense-grid", type=int, default=0,
                   help="side of the seed's dense UV-grid mesh (3.4.3; 512 in the seed; 0: off, the default, "
                        "see docs/recon.md)")


def _crop_arg(s: str):
    """``--crop``: "face" or "x0,y0,w,h" (integers, x0, y0 >= 0, w, h >= 1)."""
    if s == "face":
        return s
    try:
        v = tuple(int(x) for x in s.split(","))
    except ValueError:
        v = ()
    if len(v) != 4 or min(v[:2]) < 0 or min(v[2:]) < 1:
        raise argparse.ArgumentTypeError(f"--crop must be 'face' or x0,y0,w,h integers (x0, y0 >= 0; w, h >= 1), "
                                         f"got {s!r}")
    return v


def register(subparsers, groups) -> None:
    sub = add_group(subparsers, groups, "recon", "multi-view reconstruction in the template topology (seed ch. 3)", __doc__)

    c = add_leaf(sub, "capture", "simulate a capture folder of a digital human or a scan", cmd_capture)
    add_subject_flags(c, default="seed:3:smile",
                      help="seed:<int>[:<expression>], default, or a scan (mesh.obj/.ply with UVs; no "
                           "ground_truth.npz, no --template)")
    c.add_argument("--out", required=True, help="capture folder to write")
    c.add_argument("--width", type=positive_int("--width"), default=512,
                   help="full sensor width (px); with --crop the images are windows of that sensor")
    c.add_argument("--crop", type=_crop_arg, default=None, metavar="face|x0,y0,w,h",
                   help="render only a window of each camera's sensor at the --width sampling (Mitsuba's film crop "
                        "window): 'face' (each camera's view of the face, one size for all) or x0,y0,w,h pixels of "
                        "every sensor, e.g. --width 4096 --crop face resolves pores without whole 4K frames; the "
                        "calibration holds the cropped cameras (docs/crop.md)")
    c.add_argument("--views", type=int_list("--views"), default=None, help="camera indices of mvs-12 (default all)")
    c.add_argument("--spp", type=positive_int("--spp"), default=64)
    c.add_argument("--light", choices=("pattern", "uniform"), default="pattern",
                   help="the capture sphere's flat blue LEDs, or their uniform-environment limit (less noise)")
    c.add_argument("--calibration", default="calibration.yaml",
                   choices=("calibration.yaml", "calibration.json", "colmap"))
    c.add_argument("--template", action="store_true", help="also write template.npz (a reference subject)")

    g = add_leaf(sub, "capture-gradients", "simulate a polarized spherical-gradient capture of a digital human "
                 "(x, y, z, full; cross and parallel)", cmd_capture_gradients)
    g.add_argument("--subject", default="seed:3:smile", help="seed:<int>[:<expression>] or default")
    g.add_argument("--out", required=True, help="capture folder to write (vhr.render.polarized.write_polarized_captures)")
    g.add_argument("--width", type=positive_int("--width"), default=512, help="sensor width (px)")
    g.add_argument("--views", type=int_list("--views"), default=None, help="camera indices of mvs-12 (default all)")
    g.add_argument("--spp", type=positive_int("--spp"), default=16,
                   help="samples per pixel (multijitter sampler: a square such as 16, 36, 64)")
    g.add_argument("--seed", type=int, default=0, help="sampler seed")
    g.add_argument("--polarization", choices=("ghosh2011", "ma2007"), default="ghosh2011",
                   help="LED polarizers: ghosh2011 (multi-view) or ma2007 (exact per camera)")

    r = add_leaf(sub, "refine", "refine a reconstructed frame against its polarized gradient capture", cmd_refine)
    r.add_argument("--frame", required=True, help="output folder of vhr recon frame (result.npz)")
    r.add_argument("--gradients", required=True, help="polarized gradient capture of the same frame "
                   "(vhr recon capture-gradients; its calibration holds the cameras)")
    r.add_argument("--out", required=True, help="output folder (mesh.obj, refine.json)")
    r.add_argument("--method", choices=("normals", "render"), default="normals",
                   help="normals: fit the mesh to the capture's photometric normals (linear least squares, "
                        "seconds); render: differentiable rendering against the cross-polarized images for "
                        "--budget seconds")
    r.add_argument("--budget", type=float, default=90.0, help="seconds of refinement (--method render)")
    r.add_argument("--unmasked", action="store_true",
                   help="every lit pixel counts (default: only the mesh's well-seen face, away from silhouettes)")

    f = add_leaf(sub, "frame", "reconstruct one captured frame", cmd_frame)
    f.add_argument("--captures", required=True, help="capture folder (images/ + calibration)")
    f.add_argument("--template", required=True, help="template folder (captures + template.npz)")
    f.add_argument("--out", required=True, help="output folder")
    _warping_flags(f)
    f.add_argument("--landmarks", choices=("auto", "dlib", "file"), default="auto",
                   help="dlib, the capture's landmarks.json, or dlib with landmarks.json as fallback")
    f.add_argument("--flow", choices=("dis", "deepflow"), default=None, help="optical flow method")

    e = add_leaf(sub, "evaluate", "simulate, reconstruct and score against exact geometry", cmd_evaluate)
    e.add_argument("--fast", action="store_true", help="one subject, 6 views, 256 px (minutes)")
    e.add_argument("--out", default="recon-eval", help="work folder (captures are cached there)")
    e.add_argument("--seeds", type=int_list("--seeds"), default=None, help="target identity seeds (>= 1)")
    e.add_argument("--expressions", default=None, help="comma-separated expression presets")
    e.add_argument("--width", type=positive_int("--width"), default=None)
    e.add_argument("--views", type=int_list("--views"), default=None)
    e.add_argument("--spp", type=positive_int("--spp"), default=None)
    e.add_argument("--landmarks", choices=("auto", "dlib", "oracle"), default="auto",
                   help="dlib (auto: noisy ground-truth points where dlib finds < 2 faces) or always those")
    e.add_argument("--no-baseline", action="store_true", help="skip the LargeSteps-alone baseline")
    _warping_flags(e)
    e.add_argument("--final", choices=("warped", "refined"), default="warped",
                   help="the stage the last line reports (the refinement is scored as a row either way)")
    e.add_argument("--refine-budget", type=float, default=60.0,
                   help="seconds of inverse-rendering refinement per frame (0: none; the normal fit of "
                        "--capture gradients runs its own rounds, any value > 0 switches it on)")
    e.add_argument("--capture", choices=("flat", "gradients"), default="flat",
                   help="what the refinement (and its baseline) fits: the flat-lit images, or a polarized "
                        "spherical-gradient capture rendered per frame (cross-polarized: diffuse only)")
    e.add_argument("--polarization", choices=("ghosh2011", "ma2007"), default="ghosh2011",
                   help="LED polarizers of the gradient capture: ghosh2011 (multi-view, one lighting state "
                        "per pattern; some specular light stays in the cross images) or ma2007 (exact per "
                        "camera: one capture per camera on a real stage)")
    e.add_argument("--gradient-refine", choices=("normals", "render"), default="normals",
                   help="with --capture gradients: fit the mesh to the capture's photometric normals (normals; "
                        "--refine-budget only switches it on) or refine by differentiable rendering for "
                        "--refine-budget seconds (render)")
    e.add_argument("--refine-unmasked", action="store_true",
                   help="refinement and baseline score every pixel, silhouettes included (default: only the "
                        "estimate's well-seen face, away from silhouettes)")
    _register_scan(sub)
    from vhr.commands.sequence import register_sequence, register_sequence_commands

    register_sequence(sub)              # capture-sequence
    register_sequence_commands(sub)     # sequence, evaluate-sequence


def cmd_capture(args) -> int:
    from vhr.recon.captures import write_captures
    from vhr.render.subjects import check_scan_flags, is_mesh_spec
    from vhr.subject import from_spec

    info = None
    if is_mesh_spec(args.subject):
        if args.template:
            raise InputError("vhr recon capture: '--template' needs a digital human (vhr's template topology), "
                             f"not the mesh {args.subject!r}; make the template with --subject default")
        subj, info = subject_parts(args)
    else:
        check_scan_flags(args.subject, args.albedo, args.units, args.align)
        subj = from_spec(args.subject)
    caps = write_captures(args.out, subj, width=args.width, views=args.views, spp=args.spp, light=args.light,
                          calibration=args.calibration, template=args.template, show_progress=progress_enabled(args),
                          subject_info=info, crop=args.crop)
    print(f"wrote {caps.n_views} views of {args.subject} to {args.out}"
          + ("" if info is None else " (a scan: no ground_truth.npz; reconstruct it with vhr recon frame)"))
    return 0


def cmd_capture_gradients(args) -> int:
    from vhr.recon.captures import DEFAULT_STAGE, select_cameras
    from vhr.render.polarized import PolarizedSettings, write_polarized_captures
    from vhr.render.subjects import is_mesh_spec
    from vhr.stage.presets import load_rig, load_stage
    from vhr.subject import from_spec

    if is_mesh_spec(args.subject):
        raise InputError(f"vhr recon capture-gradients: '--subject' must be a digital human (seed:<int>[:<expression>] "
                         f"or default), got the mesh {args.subject!r}")
    subj = from_spec(args.subject)
    cams = select_cameras(load_rig("mvs-12", width=args.width), args.views)
    write_polarized_captures(args.out, subj.render_parts(), load_stage(DEFAULT_STAGE), cams,
                             PolarizedSettings(spp=args.spp, seed=args.seed, sampler="multijitter",
                                               arrangement=args.polarization),
                             subject_info={"spec": args.subject}, show_progress=progress_enabled(args))
    print(f"wrote the polarized gradient capture of {args.subject} ({len(cams)} views, {args.polarization}) to {args.out}")
    return 0


def cmd_refine(args) -> int:
    import json
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from vhr.io.atomic import atomic_path
    from vhr.recon.captures import DEFAULT_STAGE
    from vhr.recon.evaluate import GRADIENT_REFINE, NORMAL_FIT, face_masks
    from vhr.recon.inverse import refine_gradients, refine_normals
    from vhr.recon.pipeline import ReconResult, write_result
    from vhr.recon.scan_fusion import read_capture_pairs
    from vhr.stage.presets import load_stage
    from vhr.subject.template import load_template

    if args.method == "render" and not (args.budget > 0):
        raise InputError(f"vhr recon refine: '--budget' must be > 0 seconds, got {args.budget}")
    npz = Path(args.frame) / "result.npz"
    if not npz.is_file():
        raise InputError(f"vhr recon refine: '--frame' must be an output folder of vhr recon frame (with result.npz), "
                         f"got {args.frame!r}")
    tpl = load_template()
    with np.load(npz) as d:
        v0 = np.asarray(d["vertices"], np.float64)
        lm3 = np.asarray(d["landmarks3d"]) if "landmarks3d" in d else np.full((68, 3), np.nan)
        pivots = np.asarray(d["eye_pivots"]) if "eye_pivots" in d else np.full((2, 3), np.nan)
    if v0.shape != (tpl.n_vertices, 3):
        raise InputError(f"vhr recon refine: '--frame' must hold a mesh in the template topology "
                         f"({tpl.n_vertices} vertices), got {v0.shape}")
    pairs, cams, _ = read_capture_pairs(args.gradients, where="vhr recon refine", flag="--gradients")
    still = tpl.non_skin
    out = Path(args.out)
    if args.method == "normals":
        nf = refine_normals(v0, tpl.faces, cams, pairs, NORMAL_FIT, fixed=still, region=~still,
                            progress=progress_enabled(args))
        vertices, seconds = nf.vertices, nf.seconds
        info = {"method": "normals", "seconds": nf.seconds, "residual_deg": nf.residual_deg.tolist(),
                "triangles_with_target": int((nf.target_weight > 0).sum()), "config": repr(nf.config)}
        summary = (f"{len(nf.residual_deg)} iterations in {nf.seconds:.1f} s (median normal residual "
                   f"{nf.residual_deg[0]:.2f} -> {nf.residual_deg[-1]:.2f} deg)")
    else:
        masks = None if args.unmasked else face_masks(v0, cams)
        res = refine_gradients(v0, tpl.faces, cams, pairs, load_stage(DEFAULT_STAGE),
                               replace(GRADIENT_REFINE, time_budget_s=float(args.budget)), fixed=still, masks=masks,
                               progress=progress_enabled(args))
        vertices, seconds = res.vertices, res.seconds
        info = {"method": "render", "iterations": res.iterations, "stopped": res.stopped, "seconds": res.seconds,
                "losses": res.losses.tolist(), "config": repr(res.config)}
        summary = f"{res.iterations} iterations in {res.seconds:.0f} s (loss {res.losses[0]:.5f} -> {res.losses[-1]:.5f})"
    write_result(out, ReconResult(vertices=vertices, stages={"input": v0, "refined": vertices},
                                  landmarks3d=lm3, eye_pivots=pivots,
                                  landmark_source="input", seconds=seconds, timings={"refine": seconds},
                                  cues=[]))
    with atomic_path(out / "refine.json") as tmp:
        tmp.write_text(json.dumps({"frame": str(args.frame), "gradients": str(args.gradients), **info}, indent=1))
    print(f"wrote {out}/mesh.obj: {summary}")
    return 0


def cmd_frame(args) -> int:
    from dataclasses import replace

    from vhr.recon.captures import read_captures, read_template
    from vhr.recon.pipeline import PipelineConfig, reconstruct, write_result

    for name in ("iterations", "polish", "dense_grid"):
        if getattr(args, name) < 0:
            raise InputError(f"vhr recon frame: '--{name.replace('_', '-')}' must be >= 0, got {getattr(args, name)}")
    caps = read_captures(args.captures)
    tpl = read_template(args.template)
    cfg = PipelineConfig(iterations=args.iterations, polish=args.polish, dense_grid=args.dense_grid,
                         landmarks=args.landmarks)
    if args.flow:
        cfg = replace(cfg, update=replace(cfg.update, flow_method=args.flow))
    res = reconstruct(caps, tpl, cfg, show_progress=progress_enabled(args))
    write_result(args.out, res)
    print(f"wrote {args.out}/mesh.obj ({len(res.vertices)} vertices, landmarks from {res.landmark_source}, "
          f"{res.seconds:.1f} s)")
    return 0


def cmd_evaluate(args) -> int:
    from vhr.recon.evaluate import run

    exprs = None if args.expressions is None else tuple(x for x in args.expressions.split(",") if x)
    run(args.out, fast=args.fast, seeds=args.seeds, expressions=exprs, width=args.width, views=args.views,
        spp=args.spp, refine_budget_s=args.refine_budget, final_stage=args.final, landmarks=args.landmarks,
        iterations=args.iterations, polish=args.polish, dense_grid=args.dense_grid, baseline=not args.no_baseline,
        refine_mask=not args.refine_unmasked, capture=args.capture, polarization=args.polarization,
        gradient_method=args.gradient_refine, show_progress=progress_enabled(args))
    return 0


# -- the light-stage scan (issue 17, part 2) --------------------------------------------------------
def _register_scan(sub) -> None:
    from vhr.recon.photometric import STENCILS  # numpy only: cheap at parse time

    s = add_leaf(sub, "scan", "light-stage scan of a polarized spherical-gradient capture (normals, albedo, "
                 "displacement in the face chart)", cmd_scan)
    s.add_argument("--captures", required=True, help="polarized capture folder (gradients/<x|y|z|full>_<cross|parallel>/, "
                   "calibration, capture.json; vhr.render.polarized.write_polarized_captures)")
    s.add_argument("--out", required=True, help="output folder (normals_*.exr, albedo.exr, displacement_mm.exr, scan.npz)")
    s.add_argument("--subject", default=None,
                   help="the digital human whose mesh without the fine displacement is the base mesh (the stand-in for "
                        "the stage's multi-view stereo base; default: capture.json's subject spec, else default)")
    s.add_argument("--res", type=positive_int("--res"), default=512, help="side of the face-chart maps (a power of two)")
    s.add_argument("--cutoff-mm", type=float, default=1.0,
                   help="longest wavelength (mm) the displacement takes from the normals; longer is the base mesh's")
    s.add_argument("--stencil", choices=STENCILS, default="central",
                   help="what a texel's normal is the slope of when the displacement is integrated: central (the "
                        "central difference, as normal maps are made; default) or edge (the step along each edge)")
    e = add_leaf(sub, "scan-evaluate", "render the digital human's polarized capture, scan it, score it against the "
                 "exact normals, albedo and displacement", cmd_scan_evaluate)
    e.add_argument("--fast", action="store_true", help="6 views, 512-px sensors cropped to the face, 36 spp, 256 maps "
                   "(minutes)")
    e.add_argument("--out", default="scan-eval", help="work folder (the capture is cached there)")
    e.add_argument("--subject", default="default", help="the digital human (default or seed:<int>[:<expression>])")
    e.add_argument("--width", type=positive_int("--width"), default=None, help="full sensor width (px; default 2048)")
    e.add_argument("--views", type=int_list("--views"), default=None, help="camera indices of mvs-12 (default all)")
    e.add_argument("--spp", type=positive_int("--spp"), default=None,
                   help="samples per pixel (default 16; the multijitter sampler wants a square: 16, 36, 64)")
    e.add_argument("--res", type=positive_int("--res"), default=None, help="face-chart map side (default 1024)")
    e.add_argument("--polarization", choices=("ghosh2011", "ma2007"), default="ghosh2011",
                   help="LED polarizers: ghosh2011 (multi-view, one lighting state per pattern) or ma2007 (exact "
                        "per camera: one capture per camera on a real stage)")


def _pow2(flag: str, v: int) -> None:
    if v < 16 or v & (v - 1):
        raise InputError(f"vhr recon: '{flag}' must be a power of two >= 16, got {v}")


def cmd_scan(args) -> int:
    from vhr.recon import scan_fusion as F
    from vhr.subject import from_spec

    _pow2("--res", args.res)
    if not args.cutoff_mm > 0:
        raise InputError(f"vhr recon scan: '--cutoff-mm' must be > 0, got {args.cutoff_mm}")
    pairs, cams, info = F.read_capture_pairs(args.captures)
    spec = args.subject or (info.get("subject") or {}).get("spec") or "default"
    parts, face = F.base_parts(from_spec(spec))
    settings = F.ScanSettings(res=args.res, cutoff_mm=args.cutoff_mm, stencil=args.stencil)
    led_t = float(info["polarization"].get("led_transmission", 0.5))
    scan = F.fuse_views(pairs, cams, F.base_geometry(face, args.res), parts, settings, led_t)
    F.write_scan(args.out, scan, {"captures": str(args.captures), "base_mesh": f"{spec} without the fine displacement"})
    print(f"wrote {args.out}: {args.res}x{args.res} face-chart maps from {len(cams)} views "
          f"({int(scan.seen.sum())} texels seen), base mesh {spec}")
    return 0


def cmd_scan_evaluate(args) -> int:
    from vhr.recon.scan_evaluate import run

    if args.res is not None:
        _pow2("--res", args.res)
    run(args.out, fast=args.fast, subject_spec=args.subject, width=args.width, views=args.views, spp=args.spp,
        res=args.res, polarization=args.polarization, show_progress=progress_enabled(args))
    return 0
