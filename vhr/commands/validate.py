"""``vhr validate stage``: linearity and HDRI convergence of the simulated stage."""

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
