"""``vhr recon capture-sequence``: simulate a performance folder (issue 16, the input of
the seed's phases 3-6).

``vhr recon capture-sequence --subject seed:3 --sequence default --frames 40 --out DIR``
renders the named sequence (:data:`vhr.subject.sequence.SEQUENCES`: head motion of at
least 20 degrees and 5 cm, a wide-open mouth, blinks, gaze changes, at any frame count
from 8 on) of the subject as one capture folder per frame (``DIR/frames/0000/``, the
format of ``vhr recon capture``) plus the template (``DIR/template/``, for ``vhr recon
frame --template``) and ``DIR/performance.json`` with the exact ground truth per frame
(rigid pose, expression, gaze, eye pivots; :mod:`vhr.recon.performance`). Frames render
in parallel (``--cluster local``: Ray on this machine, ``--workers`` processes;
``--cluster none``: one process; ``--cluster ADDRESS``: a running Ray cluster whose nodes
share ``--out``). Rerunning the same command resumes: finished frames are kept.
"""

from __future__ import annotations

import argparse

from vhr.commands.common import (
    add_cluster_flags,
    add_leaf,
    cluster_kwargs,
    int_list,
    number_or_word,
    positive_int,
    progress_enabled,
)
from vhr.errors import InputError


def _subject_seed(s: str) -> int:
    """``--subject``: ``seed:<N>`` or ``default`` (seed 0) -> the identity seed."""
    if s == "default":
        return 0
    parts = s.split(":")
    if len(parts) == 2 and parts[0] == "seed" and parts[1].isdigit():
        return int(parts[1])
    if len(parts) == 3 and parts[0] == "seed" and parts[1].isdigit():
        raise argparse.ArgumentTypeError(f"--subject takes no expression here (the sequence sets the expressions): "
                                         f"use seed:{parts[1]}, got {s!r}")
    raise argparse.ArgumentTypeError(f"--subject must be seed:<N> or default (a digital human), got {s!r}")


def register_sequence(recon_sub) -> None:
    """Add ``capture-sequence`` to the ``vhr recon`` group (its subparsers action)."""
    from vhr.subject.sequence import SEQUENCES

    names = "; ".join(f"{k}: {v.description}" for k, v in SEQUENCES.items())
    c = add_leaf(recon_sub, "capture-sequence", "simulate a performance folder (one capture folder per frame)",
                 cmd_capture_sequence, description=__doc__)
    c.formatter_class = argparse.RawDescriptionHelpFormatter
    c.add_argument("--subject", type=_subject_seed, default=3, metavar="seed:N",
                   help="the digital human performing (seed:<N> or default = seed:0; default seed:3)")
    c.add_argument("--sequence", choices=tuple(SEQUENCES), default="default",
                   help=f"the named sequence ({names})")
    c.add_argument("--frames", type=positive_int("--frames"), default=40,
                   help="frames sampling the whole sequence (>= 2; 12 for a fast run; default 40)")
    c.add_argument("--out", required=True, help="performance folder to write (or to resume)")
    c.add_argument("--width", type=positive_int("--width"), default=512, help="sensor width (px; default 512)")
    c.add_argument("--views", type=int_list("--views"), default=None,
                   help="camera indices of mvs-12, comma-separated (default all 12)")
    c.add_argument("--spp", type=positive_int("--spp"), default=64, help="samples per pixel (default 64)")
    c.add_argument("--light", choices=("pattern", "uniform"), default="uniform",
                   help="the capture sphere's flat blue LEDs, or their uniform-environment limit (less noise; "
                        "the default, as vhr recon evaluate renders)")
    c.add_argument("--texture-res", type=positive_int("--texture-res"), default=1024,
                   help="the subject's face map side in texels (default 1024)")
    c.add_argument("--template-seed", type=int, default=0,
                   help="identity of the template subject (neutral) in DIR/template (default 0, the generic "
                        "template of vhr recon evaluate)")
    c.add_argument("--no-landmarks", action="store_true",
                   help="write no landmarks.json (the ground-truth landmarks with 1 px noise that stand in for dlib)")
    add_cluster_flags(c)


def cmd_capture_sequence(args) -> int:
    from vhr.recon.frames_parallel import FrameError
    from vhr.recon.performance import write_performance

    if args.frames < 2:
        raise InputError(f"vhr recon capture-sequence: '--frames' must be >= 2 (a performance is a sequence), "
                         f"got {args.frames}")
    if args.template_seed < 0:
        raise InputError(f"vhr recon capture-sequence: '--template-seed' must be >= 0, got {args.template_seed}")
    try:
        perf = write_performance(args.out, args.subject, args.sequence, args.frames, width=args.width,
                                 views=args.views, spp=args.spp, light=args.light, texture_res=args.texture_res,
                                 template_seed=args.template_seed, landmarks=not args.no_landmarks,
                                 show_progress=progress_enabled(args), **cluster_kwargs(args))
    except FrameError as exc:
        import sys

        print(f"vhr recon capture-sequence: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {perf.n_frames} frames x {len(perf.cameras)} views of seed:{args.subject} ({args.sequence}) and the template "
          f"to {args.out}")
    return 0


# ----------------------------------------------------------------------------- vhr recon sequence / evaluate-sequence
SEQUENCE_DOC = """Reconstruct a whole performance in one topology (seed ch. 3, phases 2-6).

Phase 2 warps the shared template onto every frame; phase 3 aligns the rotations (eq 3.4)
and translations with one pair of eye pivots (eq 3.5), denoises by PCA at 95 % and picks
the personalized template frame (the one closest to the PCA mean); phase 4 warps the
personalized template onto every frame from its denoised estimate; phase 5 registers
again, denoises at 99 % and smooths the gaze; phase 6 ("darker is deeper", 3.3.6) extracts
each frame's face texture and turns its difference to the personalized template's into a
wrinkle displacement. Phases 2, 4 and 6 run frame-parallel (--cluster) and are kept on
disk per frame: rerunning the command resumes.

Writes to --out: meshes/<frame>.obj (template topology, metres), sequence.npz (every
phase's meshes, rigid poses, eye pivots, gaze), poses.json, displacement/<frame>.npz
(medium, high and total, mm, face chart), report.html (error plots when the performance
has ground truth, a looping side-by-side), timings.json.
"""

EVAL_DOC = """Simulate a performance with exact ground truth, reconstruct it (phases 2-6), and score
every phase against the baselines (Procrustes poses, sequential tracking, dark is deep).

Frames 1, 5, 9, ... choose the settings (gaze smoothing, phase-6 scales); the other frames
are only scored. The default is 40 frames at 512 px x 12 views (hours on 2 cores; it
resumes, so it may run in parts); --fast is 12 frames at 256 px x 6 views. An oracle row,
"phase5, exact template", runs phases 4-5 again from the personalized frame's exact mesh:
what the method reaches when the template's own correspondence is exact (--no-exact-template
skips it, about as long as phase 4). The last line:
rot_err_deg= rot_err_procrustes_deg= trans_err_mm= jitter_mm= jitter_phase2_mm=
corr_err_mm= drift_mm_per_100= drift_tracking_mm_per_100= seconds_per_frame=
"""


def register_sequence_commands(recon_sub) -> None:
    """Add ``sequence`` and ``evaluate-sequence`` to the ``vhr recon`` group."""

    s = add_leaf(recon_sub, "sequence", "reconstruct a whole performance (phases 2-6, frame-parallel, resumable)",
                 cmd_sequence, description=SEQUENCE_DOC)
    s.formatter_class = argparse.RawDescriptionHelpFormatter
    s.add_argument("--performance", required=True, help="performance folder (vhr recon capture-sequence)")
    s.add_argument("--template", default=None,
                   help="template folder (captures + template.npz; default: the performance's template/)")
    s.add_argument("--out", required=True, help="output folder (rerun to resume)")
    s.add_argument("--gaze-sigma", type=float, default=1.0, help="Gaussian smoothing of the gaze, frames (default 1)")
    s.add_argument("--rigid-cut", type=_rigid_cut, default=None,
                   help="phase 5: Tukey cut (m) on vertices that move far from the mean shape, so the jaw and lips "
                        "stop steering the head's rotation (default 0.002, which vhr recon evaluate-sequence "
                        "chose on both its configurations; 'none': off, the seed's method)")
    s.add_argument("--pose-min-views", type=_min_views, default=None,
                   help="phase 5: estimate the head pose from the skin that faces at least this many cameras in "
                        "every frame (0: all skin, the seed's method; default 'auto': the largest of 2, 3, 4, 5, 6, "
                        "8, 10, 12 that is at most two thirds of the rig's cameras and leaves >= 200 skin vertices, "
                        "8 on the 12-view rig, which vhr recon evaluate-sequence chose there)")
    s.add_argument("--gaze-from", choices=("phase4", "phase2"), default="phase4",
                   help="phase 5 smooths the gaze of these eyes: phase4 (the seed's order, default) or phase2 (each "
                        "frame's own fit; an error in the personalized template's gaze reaches every phase-4 frame)")
    s.add_argument("--detail-params", default=None,
                   help="phase 6's fitted scales: a results.json of vhr recon evaluate-sequence (default: "
                        "unit scales, mm per unit luminance difference)")
    s.add_argument("--no-detail", action="store_true", help="skip phase 6 (textures and displacement maps)")
    add_cluster_flags(s)

    e = add_leaf(recon_sub, "evaluate-sequence", "simulate a performance, reconstruct it and score every phase",
                 cmd_evaluate_sequence, description=EVAL_DOC)
    e.formatter_class = argparse.RawDescriptionHelpFormatter
    e.add_argument("--fast", action="store_true", help="12 frames, 256 px, 6 views")
    e.add_argument("--out", default="recon-sequence-eval", help="work folder (the performance is cached there)")
    e.add_argument("--seed", type=int, default=None, help="the performing subject (default 3)")
    e.add_argument("--frames", type=positive_int("--frames"), default=None, help="frames (default 40; --fast 12)")
    e.add_argument("--width", type=positive_int("--width"), default=None, help="sensor width (default 512; --fast 256)")
    e.add_argument("--views", type=int_list("--views"), default=None, help="camera indices of mvs-12")
    e.add_argument("--no-tracking", action="store_true", help="skip the sequential-tracking baseline")
    e.add_argument("--no-detail", action="store_true", help="skip phase 6")
    e.add_argument("--no-exact-template", action="store_true",
                   help="skip the oracle row (phases 4-5 from the personalized frame's exact mesh)")
    add_cluster_flags(e)


# these parse to SequenceConfig's values; left out (None), SequenceConfig's defaults apply
_rigid_cut = number_or_word("none", float, lambda v: v > 0, "> 0 metres")
_min_views = number_or_word("auto", int, lambda v: v >= 0, "a count of cameras >= 0")


def _detail_params(path):
    import json
    from pathlib import Path

    from vhr.meso.darkdeep import DarkerIsDeeper

    if path is None:
        return DarkerIsDeeper()
    p = Path(path)
    if not p.is_file():
        raise InputError(f"vhr recon sequence: '--detail-params' must be a results.json of vhr recon "
                         f"evaluate-sequence, got {path!r} (no such file)")
    try:
        d = json.loads(p.read_text())["detail_params"]
        return DarkerIsDeeper(**d)
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"vhr recon sequence: '--detail-params' {path!r} holds no phase-6 scales "
                         f"(detail_params): {exc}") from None


def cmd_sequence(args) -> int:
    from pathlib import Path

    from vhr.recon.frames_parallel import FrameError
    from vhr.recon.sequence import SequenceConfig, run_sequence, write_detail

    if args.gaze_sigma < 0:
        raise InputError(f"vhr recon sequence: '--gaze-sigma' must be >= 0 frames, got {args.gaze_sigma}")
    if args.template is not None and not (Path(args.template) / "template.npz").is_file():
        raise InputError(f"vhr recon sequence: '--template' must be a template folder with template.npz, "
                         f"got {args.template!r}")
    params = None if args.no_detail else _detail_params(args.detail_params)
    try:
        pose = {} if args.pose_min_views is None else {"pose_min_views": args.pose_min_views}
        if args.rigid_cut is not None:
            pose["rigid_cut"] = None if args.rigid_cut == "none" else args.rigid_cut
        res = run_sequence(args.performance, args.out, SequenceConfig(gaze_sigma_frames=args.gaze_sigma,
                                                                 gaze_source=args.gaze_from, **pose),
                           template=args.template, show_progress=progress_enabled(args), **cluster_kwargs(args))
        if params is not None:
            from vhr.meso.darkdeep import darker_is_deeper

            write_detail(args.performance, args.out, res, lambda tex, ref: darker_is_deeper(tex, ref, params),
                         show_progress=progress_enabled(args), **cluster_kwargs(args))
        from vhr.recon.performance import read_performance
        from vhr.recon.sequence_report import performance_page

        performance_page(args.out, read_performance(args.performance, need_template=False), res)
    except FrameError as exc:
        import sys

        print(f"vhr recon sequence: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {len(res.vertices)} meshes (personalized template: frame {res.template_index}) to {args.out}")
    return 0


def cmd_evaluate_sequence(args) -> int:
    from vhr.meso.sequence_detail import detail_sequence
    from vhr.recon.evaluate_sequence import run

    run(args.out, fast=args.fast, seed=args.seed, frames=args.frames, width=args.width, views=args.views,
        tracking=not args.no_tracking, exact_template=not args.no_exact_template, detail=None if args.no_detail else detail_sequence,
        show_progress=progress_enabled(args), **cluster_kwargs(args))
    return 0
