"""What the command groups share: common flags, argparse types, leaves, stage/rig lookups."""

from __future__ import annotations

import argparse
import os

from vhr.errors import InputError, check


def add_common(p: argparse.ArgumentParser) -> None:
    """Flags every leaf command takes."""
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def int_at_least(name: str, low: int):
    """An argparse ``type=`` for integers >= ``low``; errors name the flag ``name``."""
    def conv(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{name} must be >= {low}, got {v}")
        return v
    return conv


def number_or_word(word: str, convert, ok, valid: str):
    """An argparse ``type=`` for a number (``convert``, accepted when ``ok(value)``) or the
    word ``word`` (any case; returned as ``word``); ``valid`` says what numbers are valid."""
    def conv(s):
        if s.strip().lower() == word:
            return word
        try:
            v = convert(s)
        except ValueError:
            v = None
        if v is None or not ok(v):
            raise argparse.ArgumentTypeError(f"must be {valid} or {word!r}, got {s!r}")
        return v
    return conv


def positive_int(name: str):
    """An argparse ``type=`` for integers >= 1; errors name the flag ``name``."""
    return int_at_least(name, 1)


def add_cluster_flags(parser: argparse.ArgumentParser, default: str = "local") -> None:
    """``--cluster local|none|ADDRESS``, ``--workers N`` and ``--retries N`` for a command
    that runs :func:`vhr.recon.frames_parallel.map_frames` (pass them on with
    :func:`cluster_kwargs`)."""
    from vhr.recon.frames_parallel import CLUSTER_HELP

    parser.add_argument("--cluster", default=default, metavar="local|none|ADDRESS", help=CLUSTER_HELP)
    parser.add_argument("--workers", type=positive_int("--workers"), default=None,
                        help="Ray worker processes with --cluster local (default: every CPU core; 1 runs the plain "
                             "loop); ignored otherwise")
    parser.add_argument("--retries", type=int_at_least("--retries", 0), default=2,
                        help="extra tries of a frame whose worker dies or that raises")


def cluster_kwargs(args) -> dict:
    """``cluster``, ``workers``, ``retries`` of :func:`vhr.recon.frames_parallel.map_frames`
    from the parsed flags."""
    return {"cluster": args.cluster, "workers": args.workers, "retries": args.retries}


def int_list(name: str):
    """An argparse ``type=`` for comma-separated integers -> tuple; errors name ``name``."""
    def conv(s):
        try:
            return tuple(int(x) for x in s.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be comma-separated integers, got {s!r}") from None
    return conv


def add_group(subparsers, groups: dict, name: str, help: str, description: str):
    """A command group ``vhr <name>``: its parser (description shown verbatim) and the
    required sub-command action, registered in ``groups`` so later modules can add leaves."""
    p = subparsers.add_parser(name, help=help, description=description,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest=f"{name}_command", metavar=f"<{name} command>")
    sub.required = True
    groups[name] = sub
    return sub


def add_leaf(parent, name: str, help: str, func, description: str | None = None) -> argparse.ArgumentParser:
    """A leaf command under ``parent`` with the common flags, defaults shown in --help."""
    p = parent.add_parser(name, help=help, description=description or help,
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common(p)
    p.set_defaults(func=func)
    return p


def progress_enabled(args) -> bool:
    """Whether a command shows progress bars (not ``-q``, not ``VHR_NO_PROGRESS=1``)."""
    return not getattr(args, "quiet", False) and os.environ.get("VHR_NO_PROGRESS") != "1"


def check_positive(name: str, v: int) -> None:
    """``--name`` must be >= 1 (an :class:`~vhr.errors.InputError` naming the flag)."""
    check(int(v) >= 1, "vhr", f"--{name}", ">= 1", v)


def stage_dome(name: str, conditions: int | None = None):
    """The stage preset ``name``, cut to ``conditions`` evenly spread conditions if given."""
    from vhr.stage.presets import load_stage

    dome = load_stage(name)
    if conditions is not None and conditions != dome.n_conditions:
        check(1 <= conditions <= dome.n_conditions, "vhr", "--conditions",
              f"in [1, {dome.n_conditions}] for stage {name}", conditions)
        dome = dome.even_subset(conditions)
    return dome


def rig_cameras(rig: str, res: int | None, ids=None):
    """The cameras of rig preset ``rig`` at width ``res`` (the rig's own if None), or those
    with indices ``ids``."""
    from vhr.stage.presets import load_rig

    cams = load_rig(rig, width=res)
    if ids is None:
        return cams
    bad = [i for i in ids if not 0 <= i < len(cams)]
    if bad or not ids:
        raise InputError(f"vhr: '--cameras' must be indices in [0, {len(cams) - 1}] for rig {rig}, got {list(ids)}")
    return [cams[i] for i in ids]


SUBJECT_HELP = "default | sphere | seed:<N>[:<expression>] | a scan: mesh.obj/.ply with UVs"


def add_subject_flags(p: argparse.ArgumentParser, default: str = "default", help: str = SUBJECT_HELP,
                      albedo: bool = True) -> None:
    """``--subject`` and, for a scan (a mesh path), ``--albedo``, ``--units`` and ``--align``
    (:func:`vhr.render.subjects.resolve_subject`, :mod:`vhr.render.scan`)."""
    p.add_argument("--subject", default=default, help=help)
    if albedo:
        p.add_argument("--albedo", default=None, help="albedo texture of a mesh subject (default: the mesh's own)")
    p.add_argument("--units", default=None, choices=("mm", "cm", "m"),
                   help="length unit of a mesh subject's file (default m)")
    p.add_argument("--align", default=None, metavar="none|auto|landmarks:FILE",
                   help="move a mesh subject into vhr's frame (eye midpoint at the origin, +Y up, face +Z) by "
                        "its 68 iBUG landmarks: from FILE (.json/.pts/.ljson, in the mesh's coordinates and "
                        "units) or found by dlib on renders (auto); default none: the mesh as it is")


def subject_parts(args, texture_res: int = 512):
    """(parts, info) of the subject flags that :func:`add_subject_flags` added."""
    from vhr.render.subjects import resolve_subject

    return resolve_subject(args.subject, getattr(args, "albedo", None), texture_res=texture_res,
                           units=getattr(args, "units", None), align=getattr(args, "align", None))
