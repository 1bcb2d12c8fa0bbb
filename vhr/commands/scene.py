"""``vhr scene export``: a Mitsuba 3 XML scene of a subject in a stage, for stock Mitsuba."""

from __future__ import annotations

from pathlib import Path

from vhr.commands.common import (
    add_group,
    add_leaf,
    add_subject_flags,
    check_positive,
    rig_cameras,
    stage_dome,
    subject_parts,
)
from vhr.errors import check


def _pattern(dome, spec: str):
    """``flat`` (every LED on, white), ``olat:N`` (condition N's bank), or a pattern name
    of :func:`vhr.stage.patterns.by_name`."""
    from vhr.stage.patterns import by_name, flat, olat

    if spec == "flat":
        return flat(dome)
    if spec.startswith("olat:"):
        n = spec[5:]
        check(n.isdigit() and int(n) < dome.n_conditions, "vhr scene export", "--pattern",
              f"olat:<N> with N in [0, {dome.n_conditions - 1}]", spec)
        return olat(dome, int(n))
    return by_name(dome, spec)


def cmd_scene_export(args) -> int:
    from vhr.render.export import export_scene

    check_positive("spp", args.spp)
    check(args.res >= 8, "vhr scene export", "--res", ">= 8 pixels", args.res)
    dome = stage_dome(args.stage, args.conditions)
    cam = rig_cameras(args.rig, args.res, (args.camera,))[0]
    pattern = _pattern(dome, args.pattern)
    parts, _ = subject_parts(args, texture_res=args.texture_res)
    path = export_scene(parts, dome, cam, pattern, Path(args.out), spp=args.spp, seed=args.seed, rfilter=args.rfilter)
    n = int((pattern.weights.max(axis=1) > 0).sum())
    print(f"wrote {path}: {len(parts)} mesh(es), {n} LED(s) on ({pattern.name}), camera {cam.name} "
          f"{cam.width}x{cam.height}, {args.spp} spp; render it with: mitsuba {path} -o image.exr")
    return 0


def register(sub, groups: dict) -> None:
    gs = add_group(sub, groups, "scene", "export scenes for stock Mitsuba",  # one leaf so far: export
                   "Mitsuba 3 XML scenes of a subject in a simulated stage.")
    p = add_leaf(gs, "export", "write a Mitsuba 3 XML scene (meshes, textures, LEDs, camera) for stock Mitsuba",
                 cmd_scene_export,
                 "Write <out>/scene.xml with meshes/ (PLY) and textures/ (EXR): the subject, the stage's LEDs "
                 "that a pattern turns on (disk area emitters), one camera of a rig and the direct integrator, "
                 "as 'vhr olat render' and pattern renders build them. Stock Mitsuba ('mitsuba scene.xml', "
                 "mi.load_file) renders it to vhr's image within Monte Carlo noise; no vhr plugin is needed.")
    add_subject_flags(p)
    p.add_argument("--texture-res", type=int, default=512, help="texture resolution of the digital human")
    p.add_argument("--stage", default="ndt-931", help="stage preset (see 'vhr stage list')")
    p.add_argument("--conditions", type=int, default=None, help="use this many evenly spread conditions of the stage")
    p.add_argument("--pattern", default="flat", help="flat | olat:<N> (condition N's LEDs) | interview | "
                   "gradient-<x|y|z|full> | flat-<colour>")
    p.add_argument("--rig", default="mvs-12", help="camera rig preset")
    p.add_argument("--camera", type=int, default=0, help="camera index in the rig")
    p.add_argument("--res", type=int, default=128, help="image width in pixels (height keeps the rig's aspect)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel")
    p.add_argument("--rfilter", default="gaussian", choices=["gaussian", "box", "tent"], help="pixel filter")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--out", required=True, help="output directory (written atomically)")
