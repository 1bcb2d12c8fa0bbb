"""``vhr validate stage``: linearity and HDRI convergence of the simulated stage;
``vhr validate skin``: the digital human's skin carries what the seed's methods need;
``vhr validate polarization``: the polarized capture against the unpolarized renderer."""

from __future__ import annotations

import json

from vhr.commands.common import (
    add_group,
    add_leaf,
    add_subject_flags,
    check_positive,
    progress_enabled,
    subject_parts,
)
from vhr.errors import check


def register(sub, groups: dict) -> None:
    gs = add_group(sub, groups, "validate", "validate the simulated light stage",
                   "Validation checks whose numbers users of a simulated light stage need.")
    p = add_leaf(gs, "stage", "linearity and HDRI convergence (41/146/931 conditions)", cmd_validate_stage,
             "Linearity: a random LED pattern rendered directly vs the weighted sum of single-LED OLATs. "
             "Convergence: OLAT relighting with an HDRI vs Mitsuba's envmap render, for 41, 146 and 931 conditions. "
             "The last line is machine-readable.")
    p.add_argument("--res", type=int, default=64, help="image size")
    p.add_argument("--spp", type=int, default=32, help="samples per pixel per condition")
    p.add_argument("--hdri", default="courtyard", help="HDRI for the convergence check")
    add_subject_flags(p)
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")

    q = add_leaf(gs, "skin", "pore visibility, registration markers, texel size and the face seam", cmd_validate_skin,
                 "On a fresh subject: the face chart's texel size; a blob detector's recall and precision of the "
                 "generated pores in flat-lit 0.1 mm/px close-ups of the cheeks and nose (its threshold chosen on a "
                 "validation subject, seed + 1000); DIS flow's end-point error recovering a known smooth warp of "
                 "cheek and forehead close-ups, over the legacy skin's (same warp, same run); the face chart's seam "
                 "in flat-lit head renders. The last line is machine-readable: "
                 "face_mm_per_texel= pore_recall= pore_precision= flow_epe_ratio=")
    q.add_argument("--seed", type=int, default=0, help="the test subject's seed (>= 0)")
    q.add_argument("--val-seed", type=int, default=None, help="the validation subject's seed (default seed + 1000)")
    q.add_argument("--texture-res", type=int, default=4096, help="face map side (a power of two, 64-8192)")
    q.add_argument("--spp", type=int, default=256, help="samples per pixel of the close-ups and head renders")
    q.add_argument("--size", type=int, default=256, help="close-up side in pixels (0.1 mm per pixel)")
    q.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    q.add_argument("--out", default=None,
                   help="folder for results.json (default: a vhr-validate-skin-seedN folder in the temp dir); the "
                        "section skin-seedN of docs/results.md is written too (VHR_RESULTS_MD= to skip it)")
    _register_polarization(gs)


def _register_polarization(gs) -> None:
    r = add_leaf(gs, "polarization", "polarized capture: sum rule, mirror-sphere cross image, sheets vs emitter",
                 cmd_validate_polarization,
                 "Every camera of the rig under the full-on sphere, LED polarizers in the given arrangement "
                 "(ghosh2011: lines of longitude, fixed vertical/horizontal analysers; ma2007: Ma et al. 2007's "
                 "pattern re-derived per camera; circular: circular polarizers and analysers), analysers applied in "
                 "post to one Stokes render. Sum rule: "
                 "parallel + cross vs the unpolarized render x the polarizers' transmission, on a diffuse + ideal "
                 "conductor sphere (and the physical deviation of a pplastic skin sphere). Mirror sphere: cross / "
                 "parallel per camera. Emitter plugin vs polarizer sheets in front of the LED disks; the polarized "
                 "variant's slowdown. The last line is machine-readable: pol_sum_rel_err= cross_specular_frac=")
    r.add_argument("--res", type=int, default=96, help="image width in pixels")
    r.add_argument("--spp", type=int, default=16, help="samples per pixel")
    r.add_argument("--rig", default="mvs-12", help="camera rig preset")
    r.add_argument("--stage", default="capture-sphere", help="stage preset (its LED radiance scale)")
    r.add_argument("--arrangement", default="ghosh2011", choices=("ghosh2011", "ma2007", "circular"),
                   help="LED polarizer arrangement")
    r.add_argument("--timing-subject", default="sphere",
                   help="subject of the slowdown measurement (sphere, default = the digital human, seed:N)")
    r.add_argument("--views", default=None, help="comma-separated camera indices of the rig (default all)")
    r.add_argument("--seed", type=int, default=0, help="random seed")
    r.add_argument("--json", default=None, help="also write the numbers to this JSON file")


def cmd_validate_polarization(args) -> int:
    from vhr.render.polarized_validate import validate_polarization

    check_positive("spp", args.spp)
    check(args.res >= 8, "vhr validate polarization", "--res", ">= 8 pixels", args.res)
    views = None
    if args.views:
        try:
            views = [int(x) for x in args.views.split(",")]
        except ValueError:
            check(False, "vhr validate polarization", "--views", "comma-separated integers", args.views)
    parts = None
    if args.timing_subject != "sphere":
        from vhr.render.subjects import resolve_subject

        parts, _ = resolve_subject(args.timing_subject, texture_res=256)
    v = validate_polarization(res=args.res, spp=args.spp, rig=args.rig, stage=args.stage, arrangement=args.arrangement,
                              seed=args.seed, timing_parts=parts, views=views, show_progress=progress_enabled(args))
    if args.json:
        from vhr.io.atomic import write_text

        write_text(args.json, json.dumps({
            "pol_sum_rel_err": v.pol_sum_rel_err, "sum_noise": v.sum_noise, "skin_sum_ratio": v.skin_sum_ratio,
            "cross_specular_frac": v.cross_specular_frac, "cross_frac": dict(zip(v.cameras, v.cross_frac.tolist())),
            "cross_frac_centre": dict(zip(v.cameras, v.cross_frac_centre.tolist())),
            "ma2007_frac": dict(zip(v.cameras, v.ma2007_frac.tolist())), "sheets_rel_diff": v.sheets_rel_diff,
            "slowdown": v.slowdown, "arrangement": v.arrangement, "res": v.res, "spp": v.spp,
            "seconds": v.seconds}, indent=1))
    print(v.table())
    print(v.last_line())
    return 0


def cmd_validate_skin(args) -> int:
    from vhr.render.skin_checks import validate_skin
    from vhr.subject.skin import check_res

    check(args.seed >= 0, "vhr validate skin", "--seed", "an int >= 0", args.seed)
    check_positive("spp", args.spp)
    check(args.size >= 64, "vhr validate skin", "--size", ">= 64 pixels", args.size)
    check_res(args.texture_res, "vhr validate skin", "--texture-res")
    v = validate_skin(args.seed, res=args.texture_res, spp=args.spp, size=args.size, val_seed=args.val_seed,
                      show_progress=progress_enabled(args))
    w = max(len(r["check"]) for r in v["rows"])
    for r in v["rows"]:
        print(f"{r['check']:<{w}}  {r['value']:<40}  {r['detail']}")
    if args.json:
        from vhr.io.atomic import write_text

        write_text(args.json, json.dumps({k: v[k] for k in v if k != "rows"}, indent=1, default=float))
    _skin_results(args, v)
    print(f"face_mm_per_texel={v['face_mm_per_texel']:.4f} pore_recall={v['pore_recall']:.3f} "
          f"pore_precision={v['pore_precision']:.3f} flow_epe_ratio={v['flow_epe_ratio']:.3f}")
    return 0


def _skin_results(args, v: dict) -> None:
    """results.json in ``--out`` and the section ``skin-seedN`` (with a suffix per setting
    that differs from the defaults) of docs/results.md."""
    import os
    import tempfile

    from vhr.io.results import write_results

    name = f"skin-seed{args.seed}"
    defaults = {"val_seed": None, "texture_res": 4096, "spp": 256, "size": 256}
    extra = [f"{k.replace('_', '')}{getattr(args, k)}" for k, d in defaults.items() if getattr(args, k) != d]
    name = "-".join([name, *extra])
    out = args.out or os.path.join(tempfile.gettempdir(), f"vhr-validate-{name}")
    os.makedirs(out, exist_ok=True)
    cmd = " ".join(["vhr validate skin", f"--seed {args.seed}",
                    *[f"--{k.replace('_', '-')} {getattr(args, k)}" for k, d in defaults.items() if getattr(args, k) != d]])
    split = (f"test subject seed {v['seed']} scored once; the blob detector's threshold chosen on the validation "
             f"subject seed {v['val_seed']} (best F1 of its cheek and nose close-ups); the detector's other settings "
             "(radii, background, edge ratio, overlap pruning, sub-pixel step) chosen on the validation subjects "
             "1000-1002")
    summary = {k: round(float(v[k]), 4) for k in ("face_mm_per_texel", "pore_recall", "pore_precision", "flow_epe_ratio")}
    write_results(name, out, command=cmd, split=split, table=v["rows"], summary=summary,
                  config={"texture_res": args.texture_res, "spp": args.spp, "size": args.size},
                  notes="Recall over the pores of at least 0.25 mm in view, precision over all detections; flow: "
                        "DIS end-point error on the new skin over the legacy skin's, same warp, same run.")


def cmd_validate_stage(args) -> int:
    from vhr.render.validate import validate_stage

    check_positive("spp", args.spp)
    check(args.res >= 8, "vhr validate stage", "--res", ">= 8 pixels", args.res)
    parts, _ = subject_parts(args, texture_res=256)
    v = validate_stage(parts, res=args.res, spp=args.spp, hdri=args.hdri, seed=args.seed, show_progress=progress_enabled(args))
    if args.json:
        from vhr.io.atomic import write_text

        write_text(args.json, json.dumps({"linearity_rel_err": v.linearity_rel_err,
                                          "linearity_flux_err": v.linearity_flux_err,
                                          "env_err": v.env_err, "env_err_near": v.env_err_near,
                                          "hdri": v.hdri, "res": v.res, "spp": v.spp, "seconds": v.seconds}, indent=1))
    print(v.table())
    print(v.last_line())
    return 0
