"""``vhr olat``, ``vhr relight olat``, ``vhr validate stage``, ``vhr stage`` and ``vhr demo``."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check

log = logging.getLogger("vhr.render")


def _int_list(s: str) -> list[int]:
    try:
        return [int(x) for x in s.split(",") if x.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def _positive(name: str, v: int) -> None:
    check(int(v) >= 1, "vhr", f"--{name}", ">= 1", v)


def _stage(name: str, conditions: int | None = None):
    from vhr.stage.presets import load_stage

    dome = load_stage(name)
    if conditions is not None and conditions != dome.n_conditions:
        check(1 <= conditions <= dome.n_conditions, "vhr", "--conditions", f"in [1, {dome.n_conditions}] for stage {name}", conditions)
        dome = dome.even_subset(conditions)
    return dome


def _cameras(rig: str, res: int, ids: list[int] | None):
    from vhr.stage.presets import load_rig

    cams = load_rig(rig, width=res)
    if ids is None:
        return cams
    bad = [i for i in ids if not 0 <= i < len(cams)]
    if bad or not ids:
        raise InputError(f"vhr: '--cameras' must be indices in [0, {len(cams) - 1}] for rig {rig}, got {ids}")
    return [cams[i] for i in ids]


def _show(args) -> bool:
    from vhr.cli import progress_enabled

    return progress_enabled(args)


# -- vhr olat render -----------------------------------------------------------------------
def cmd_olat_render(args) -> int:
    from vhr.render.olat import render_olat_set
    from vhr.render.subjects import resolve_subject

    _positive("spp", args.spp)
    check(args.res >= 8, "vhr olat render", "--res", ">= 8 pixels", args.res)
    dome = _stage(args.stage, args.conditions)
    cams = _cameras(args.rig, args.res, args.cameras)
    parts, info = resolve_subject(args.subject, args.albedo, texture_res=args.texture_res)
    out = Path(args.out)
    t0 = time.perf_counter()
    olat = render_olat_set(parts, dome, cams, spp=args.spp, seed=args.seed, rfilter=args.rfilter,
                           subject=info, show_progress=_show(args))
    olat.save(out)
    if args.png:
        write_olat_grids(olat, out)
    dt = time.perf_counter() - t0
    n = olat.n_cameras * olat.n_conditions
    print(f"wrote {n} OLAT images ({olat.n_cameras} cameras x {olat.n_conditions} conditions, "
          f"{cams[0].width}x{cams[0].height}, {args.spp} spp) to {out} in {dt:.1f} s ({dt / n:.3f} s per image)")
    return 0


def write_olat_grids(olat, out: Path) -> list[Path]:
    """One contact sheet PNG per camera (conditions in a grid, a common exposure)."""
    from vhr.io.images import write_png

    paths = []
    for k, cam in enumerate(olat.manifest["cameras"]):
        st = olat.images[k]
        C, H, W, _ = st.shape
        cols = int(np.ceil(np.sqrt(C)))
        rows = int(np.ceil(C / cols))
        sheet = np.zeros((rows * H, cols * W, 3), np.float32)
        for c in range(C):
            r, q = divmod(c, cols)
            sheet[r * H:(r + 1) * H, q * W:(q + 1) * W] = st[c]
        hi = np.percentile(st, 99.5)
        p = out / f"olat_grid_{cam['name']}.png"
        write_png(p, sheet, exposure=0.8 / max(float(hi), 1e-12))
        paths.append(p)
    return paths


# -- vhr relight olat ----------------------------------------------------------------------
def cmd_relight_olat(args) -> int:
    from vhr.io.atomic import atomic_dir
    from vhr.io.images import write_exr, write_png
    from vhr.render.envmap import env_weights, load_hdri
    from vhr.render.olat import OLATSet
    from vhr.render.relight import relight
    from vhr.stage.patterns import by_name

    olat = OLATSet.load(args.olat)
    man = olat.manifest
    dome = dome_from_manifest(man["dome"])
    if args.pattern is not None:
        pat = by_name(dome, args.pattern)
        w = pat.condition_weights(dome) * dome.condition_power[:, None]
        label = f"pattern {args.pattern}"
    elif args.probe is not None:
        from vhr.render.probe import probe_weights

        w, _ = probe_weights(dome, by_name(dome, args.probe), res=256, spp=64)
        label = f"mirror-ball probe of {args.probe}"
    else:
        w = env_weights(dome, load_hdri(args.hdri), rotate_deg=args.rotate, method=args.method)
        w = w * args.intensity
        label = f"HDRI {args.hdri} rotated {args.rotate:g} deg"
    out = Path(args.out)
    with atomic_dir(out) as tmp:
        for k, cam in enumerate(man["cameras"]):
            img = relight(olat.images[k], w, olat.condition_power)
            write_exr(tmp / f"relit_{cam['name']}.exr", img)
            write_png(tmp / f"relit_{cam['name']}.png", img, exposure=args.exposure)
        (tmp / "weights.json").write_text(json.dumps({"lighting": label, "weights": w.tolist(),
                                                      "olat": str(args.olat)}, indent=1))
    print(f"relit {olat.n_cameras} camera(s) under {label}: {out}")
    return 0


def dome_from_manifest(info: dict):
    """The :class:`~vhr.stage.dome.Dome` an OLAT set was rendered with, from its manifest."""
    from vhr.stage.dome import Dome

    try:
        return Dome(info["name"], float(info["diameter_m"]), np.asarray(info["led_positions"], dtype=np.float64),
                    float(info["led_radius_m"]), float(info["led_radiance"]),
                    tuple(np.asarray(c["leds"]) for c in info["conditions"]))
    except KeyError as exc:
        raise InputError(f"vhr relight olat: the OLAT manifest's dome lacks {exc} (not written by this vhr)") from exc


# -- vhr validate stage ----------------------------------------------------------------------
def cmd_validate_stage(args) -> int:
    from vhr.render.subjects import resolve_subject
    from vhr.render.validate import validate_stage

    _positive("spp", args.spp)
    check(args.res >= 8, "vhr validate stage", "--res", ">= 8 pixels", args.res)
    parts, _ = resolve_subject(args.subject, None, texture_res=256)
    v = validate_stage(parts, res=args.res, spp=args.spp, hdri=args.hdri, seed=args.seed, show_progress=_show(args))
    if args.json:
        from vhr.io.atomic import write_text

        write_text(args.json, json.dumps({"linearity_rel_err": v.linearity_rel_err,
                                          "linearity_flux_err": v.linearity_flux_err,
                                          "env_err": v.env_err, "env_err_near": v.env_err_near,
                                          "hdri": v.hdri, "res": v.res, "spp": v.spp, "seconds": v.seconds}, indent=1))
    print(v.table())
    print(v.last_line())
    return 0


# -- vhr stage -----------------------------------------------------------------------------
def cmd_stage_list(args) -> int:
    from vhr.stage.presets import list_rigs, list_stages, load_rig, load_stage, rig_info, stage_info

    print("stages:")
    for name in list_stages():
        d = load_stage(name)
        desc = str(stage_info(name).get("description", "")).strip().split("\n")[0]
        print(f"  {name:16s} {d.n_leds:4d} LEDs, {d.n_conditions:4d} conditions, {d.diameter:g} m  {desc}")
    print("rigs:")
    for name in list_rigs():
        cams = load_rig(name)
        desc = str(rig_info(name).get("description", "")).strip().split("\n")[0]
        print(f"  {name:16s} {len(cams):3d} cameras, {cams[0].width}x{cams[0].height}, {cams[0].fps:g} fps  {desc}")
    return 0


def cmd_stage_calib(args) -> int:
    from vhr.io.calibration import write_rig

    cams = _cameras(args.rig, args.res, None)
    write_rig(args.out, cams)
    print(f"wrote the calibration of {len(cams)} cameras ({args.rig}) to {args.out}")
    return 0


# -- registration --------------------------------------------------------------------------
def register(sub, groups: dict) -> None:
    from vhr.cli import add_common

    fmt = argparse.ArgumentDefaultsHelpFormatter

    def leaf(parent, name, help, func, description=None):
        p = parent.add_parser(name, help=help, description=description or help, formatter_class=fmt)
        add_common(p)
        p.set_defaults(func=func)
        return p

    # olat
    g = sub.add_parser("olat", help="render OLAT (one-light-at-a-time) reflectance fields",
                       description="Render OLAT reflectance fields of a subject in a simulated light stage (seed 5.2.1).")
    gs = g.add_subparsers(dest="olat_command", metavar="<olat command>")
    gs.required = True
    p = leaf(gs, "render", "render all conditions x cameras to linear EXRs + manifest.json", cmd_olat_render,
             "Render every lighting condition of a stage for every camera of a rig in one pass per camera "
             "(the vhr_olat integrator). Writes <out>/<camera>/olat_<c>.exr, manifest.json and PNG contact sheets.")
    p.add_argument("--stage", default="ndt-931", help="stage preset (see 'vhr stage list')")
    p.add_argument("--conditions", type=int, default=None, help="use this many evenly spread conditions of the stage")
    p.add_argument("--rig", default="mvs-12", help="camera rig preset")
    p.add_argument("--res", type=int, default=128, help="image width in pixels (height keeps the rig's aspect)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel")
    p.add_argument("--cameras", type=_int_list, default=None, help="comma-separated camera indices (default all)")
    p.add_argument("--subject", default="default", help="default | sphere | seed:<N>[:<expression>] | mesh.obj/ply")
    p.add_argument("--albedo", default=None, help="albedo texture for a mesh subject")
    p.add_argument("--texture-res", type=int, default=512, help="texture resolution of the digital human")
    p.add_argument("--rfilter", default="gaussian", choices=["gaussian", "box", "tent"], help="pixel filter")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--no-png", dest="png", action="store_false", help="skip the PNG contact sheets")
    p.add_argument("--out", required=True, help="output directory (written atomically)")

    # relight
    g = sub.add_parser("relight", help="relight OLAT sets and video",
                       description="Image-based relighting from OLAT reflectance fields (seed ch. 5).")
    gs = g.add_subparsers(dest="relight_command", metavar="<relight command>")
    gs.required = True
    groups["relight"] = gs
    p = leaf(gs, "olat", "relight an OLAT set with an HDRI, a dome pattern or a mirror-ball probe", cmd_relight_olat,
             "Relight an OLAT set (from 'vhr olat render'): weights from an HDR lat-long map integrated over each "
             "condition's region of the sphere, or from a dome pattern, or measured by a simulated mirror-ball probe.")
    p.add_argument("--olat", required=True, help="OLAT directory (with manifest.json)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--hdri", default="studio", help="built-in HDRI name (city, courtyard, forest, interior, night, "
                     "studio, sunrise, sunset) or an EXR/HDR path")
    src.add_argument("--pattern", default=None, help="a dome pattern instead: interview, flat-white, gradient-x, olat-<i>...")
    src.add_argument("--probe", default=None, help="a dome pattern measured through a mirror-ball light probe")
    p.add_argument("--rotate", type=float, default=0.0, help="rotate the HDRI about the vertical axis (degrees)")
    p.add_argument("--method", default="voronoi", choices=["voronoi", "barycentric"], help="HDRI projection")
    p.add_argument("--intensity", type=float, default=1.0, help="scale of the HDRI")
    p.add_argument("--exposure", type=float, default=1.0, help="exposure of the PNG previews")
    p.add_argument("--out", required=True, help="output directory (written atomically)")

    # validate
    g = sub.add_parser("validate", help="validate the simulated light stage",
                       description="Validation checks whose numbers users of a simulated light stage need.")
    gs = g.add_subparsers(dest="validate_command", metavar="<validate command>")
    gs.required = True
    p = leaf(gs, "stage", "linearity and HDRI convergence (41/146/931 conditions)", cmd_validate_stage,
             "Linearity: a random LED pattern rendered directly vs the weighted sum of single-LED OLATs. "
             "Convergence: OLAT relighting with an HDRI vs Mitsuba's envmap render, for 41, 146 and 931 conditions. "
             "The last line is machine-readable.")
    p.add_argument("--res", type=int, default=64, help="image size")
    p.add_argument("--spp", type=int, default=32, help="samples per pixel per condition")
    p.add_argument("--hdri", default="courtyard", help="HDRI for the convergence check")
    p.add_argument("--subject", default="default", help="default | sphere | seed:<N> | mesh path")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")

    # stage
    g = sub.add_parser("stage", help="list stage and rig presets, write calibrations",
                       description="Light-stage and camera-rig presets (scenes/).")
    gs = g.add_subparsers(dest="stage_command", metavar="<stage command>")
    gs.required = True
    leaf(gs, "list", "list the stage and rig presets", cmd_stage_list)
    p = leaf(gs, "calib", "write a rig's calibration (OpenCV .yaml/.json, or a COLMAP folder)", cmd_stage_calib)
    p.add_argument("--rig", default="mvs-12", help="camera rig preset")
    p.add_argument("--res", type=int, default=None, help="image width (default the rig's)")
    p.add_argument("--out", required=True, help="file (.yaml, .json) or folder (COLMAP text)")

    # demo
    from vhr.render.demo import register as register_demo

    register_demo(sub, leaf)
