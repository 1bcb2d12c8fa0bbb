"""``vhr olat render``: OLAT reflectance fields of a subject in a simulated stage (seed 5.2.1)."""

from __future__ import annotations

import time
from pathlib import Path

from vhr.commands.common import (
    add_group,
    add_leaf,
    add_subject_flags,
    check_positive,
    int_list,
    progress_enabled,
    rig_cameras,
    stage_dome,
    subject_parts,
)
from vhr.errors import check


def cmd_olat_render(args) -> int:
    from vhr.render.olat import render_olat_set, write_olat_grids

    check_positive("spp", args.spp)
    check(args.res >= 8, "vhr olat render", "--res", ">= 8 pixels", args.res)
    dome = stage_dome(args.stage, args.conditions)
    cams = rig_cameras(args.rig, args.res, args.cameras)
    parts, info = subject_parts(args, texture_res=args.texture_res)
    out = Path(args.out)
    t0 = time.perf_counter()
    olat = render_olat_set(parts, dome, cams, spp=args.spp, seed=args.seed, rfilter=args.rfilter,
                           subject=info, show_progress=progress_enabled(args))
    olat.save(out)
    if args.png:
        write_olat_grids(olat, out)
    dt = time.perf_counter() - t0
    n = olat.n_cameras * olat.n_conditions
    print(f"wrote {n} OLAT images ({olat.n_cameras} cameras x {olat.n_conditions} conditions, "
          f"{cams[0].width}x{cams[0].height}, {args.spp} spp) to {out} in {dt:.1f} s ({dt / n:.3f} s per image)")
    return 0


def register(sub, groups: dict) -> None:
    gs = add_group(sub, groups, "olat", "render OLAT (one-light-at-a-time) reflectance fields",
                   "Render OLAT reflectance fields of a subject in a simulated light stage (seed 5.2.1).")
    p = add_leaf(gs, "render", "render all conditions x cameras to linear EXRs + manifest.json", cmd_olat_render,  # its one leaf
             "Render every lighting condition of a stage for every camera of a rig in one pass per camera "
             "(the vhr_olat integrator). Writes <out>/<camera>/olat_<c>.exr, manifest.json and PNG contact sheets.")
    p.add_argument("--stage", default="ndt-931", help="stage preset (see 'vhr stage list')")
    p.add_argument("--conditions", type=int, default=None, help="use this many evenly spread conditions of the stage")
    p.add_argument("--rig", default="mvs-12", help="camera rig preset")
    p.add_argument("--res", type=int, default=128, help="image width in pixels (height keeps the rig's aspect)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel")
    p.add_argument("--cameras", type=int_list("--cameras"), default=None, help="comma-separated camera indices (default all)")
    add_subject_flags(p)
    p.add_argument("--texture-res", type=int, default=512, help="texture resolution of the digital human")
    p.add_argument("--rfilter", default="gaussian", choices=["gaussian", "box", "tent"], help="pixel filter")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--no-png", dest="png", action="store_false", help="skip the PNG contact sheets")
    p.add_argument("--out", required=True, help="output directory (written atomically)")
