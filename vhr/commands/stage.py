"""``vhr stage list`` and ``vhr stage calib``: stage and rig presets, rig calibrations."""

from __future__ import annotations

from vhr.commands.common import add_group, add_leaf, rig_cameras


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
    from vhr.stage.calibration import write_rig

    cams = rig_cameras(args.rig, args.res, None)
    write_rig(args.out, cams)
    print(f"wrote the calibration of {len(cams)} cameras ({args.rig}) to {args.out}")
    return 0


def register(sub, groups: dict) -> None:
    gs = add_group(sub, groups, "stage", "list stage and rig presets, write calibrations",
                   "Light-stage and camera-rig presets (scenes/).")
    add_leaf(gs, "list", "list the stage and rig presets", cmd_stage_list)
    p = add_leaf(gs, "calib", "write a rig's calibration (OpenCV .yaml/.json, or a COLMAP folder)", cmd_stage_calib)
    p.add_argument("--rig", default="mvs-12", help="camera rig preset")
    p.add_argument("--res", type=int, default=None, help="image width (default the rig's)")
    p.add_argument("--out", required=True, help="file (.yaml, .json) or folder (COLMAP text)")
