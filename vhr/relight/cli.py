"""``vhr relight video``, ``vhr relight train``, ``vhr relight evaluate`` (leaves of the ``relight`` group).

The ``relight`` group itself is created by :mod:`vhr.render.cli` (``groups["relight"]``);
this module adds its leaves there.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

from vhr.errors import check

log = logging.getLogger("vhr.relight")


def _show(args) -> bool:
    from vhr.cli import progress_enabled

    return progress_enabled(args)


def _threads(n) -> None:
    import torch

    if n:
        torch.set_num_threads(int(n))


def _eval_config(args):
    from dataclasses import replace

    from vhr.relight.evaluate import default_config, fast_config

    cfg = fast_config() if args.fast else default_config()
    data = cfg.data
    if getattr(args, "size", None):
        data = replace(data, size=int(args.size))
    if getattr(args, "frames_n", None):
        data = replace(data, frames=int(args.frames_n))
    if getattr(args, "spp", None):
        data = replace(data, spp=int(args.spp), video_spp=int(args.spp))
    cfg = replace(cfg, data=data)
    if getattr(args, "epochs", None):
        cfg = replace(cfg, epochs=int(args.epochs))
    if getattr(args, "head", None):
        cfg = replace(cfg, output=args.head)
    return cfg


def cmd_evaluate(args) -> int:
    from vhr.relight.evaluate import evaluate, format_report

    _threads(args.threads)
    cfg = _eval_config(args)
    t0 = time.perf_counter()
    res = evaluate(cfg, root=args.data_root, show_progress=_show(args))
    if args.json:
        from vhr.io.atomic import write_text

        write_text(args.json, json.dumps(res, indent=1, default=str))
    print(format_report(res))
    log.info("evaluate took %.1f s", time.perf_counter() - t0)
    return 0


def cmd_train(args) -> int:
    from dataclasses import replace

    from vhr.relight.data import load_dataset
    from vhr.relight.evaluate import fit_calibration, train_variant

    _threads(args.threads)
    ds = load_dataset(args.data)
    cfg = _eval_config(args)
    if args.depth:
        cfg = replace(cfg, depth=int(args.depth))
    m = cfg.depth
    check(ds.size[0] % 2 ** (m - 1) == 0, "vhr relight train", "--depth",
          f"such that the data set's size {ds.size[0]} is divisible by 2^(depth-1)", m)
    cal = fit_calibration(ds, "single" if args.variant == "no-dual-gamma" else "dual")
    print(f"calibration: g1={cal.g1:.4f} g2={cal.g2:.4f} scale={cal.scale:.4f} rms={cal.rms:.4f}")
    _, ckdir = train_variant(ds, cal, cfg, args.variant, show_progress=_show(args),
                             checkpoint_dir=args.out)
    print(f"trained {args.variant} ({cfg.epochs} epochs, depth {cfg.depth}) -> {ckdir / 'final.pt'}")
    return 0


def cmd_video(args) -> int:
    from vhr.relight.infer import load_relighter, relight_video

    _threads(args.threads)
    rl = load_relighter(args.model)
    t0 = time.perf_counter()
    files = relight_video(rl, args.frames, args.hdri, args.out, rotate_per_frame=args.rotate_per_frame,
                          batch=args.batch, show_progress=_show(args))
    dt = time.perf_counter() - t0
    print(f"relit {len(files)} frames under {args.hdri} -> {args.out} in {dt:.1f} s "
          f"({len(files) / max(dt, 1e-9):.2f} frames/s)")
    return 0


def register(sub, groups: dict) -> None:
    from vhr.cli import add_common

    fmt = argparse.ArgumentDefaultsHelpFormatter
    gs = groups.get("relight")
    if gs is None:  # the render group is absent from this build: make the group here
        g = sub.add_parser("relight", help="relight video", description="Relighting (seed ch. 5).")
        gs = g.add_subparsers(dest="relight_command", metavar="<relight command>")
        gs.required = True
        groups["relight"] = gs

    def leaf(name, help, func, description=None):
        p = gs.add_parser(name, help=help, description=description or help, formatter_class=fmt)
        add_common(p)
        p.set_defaults(func=func)
        p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
        return p

    p = leaf("video", "relight interview frames with a trained network and an HDRI", cmd_video,
             "Predict each frame's OLAT set with a trained U-Net (its directory holds final.pt and "
             "calibration.json) and relight it with an HDRI, batch by batch; writes relit_<t>.exr/.png.")
    p.add_argument("--model", required=True, help="final.pt of 'vhr relight train' (or its directory)")
    p.add_argument("--frames", required=True, help="directory of frames (PNG/JPEG camcorder images or linear EXR)")
    p.add_argument("--hdri", default="courtyard", help="built-in HDRI name or an EXR/HDR lat-long path")
    p.add_argument("--rotate-per-frame", type=float, default=0.0, help="rotate the HDRI by this many degrees per frame")
    p.add_argument("--batch", type=int, default=4, help="frames per network batch")
    p.add_argument("--out", required=True, help="output directory")

    p = leaf("train", "train the relighting U-Net on a data set directory", cmd_train,
             "Fit the dual gamma on the exemplars and train the U-Net with the semi-supervised schedule "
             "(seed 5.2.3) on a data set written by vhr.relight.data.build_dataset (e.g. by 'vhr relight evaluate').")
    p.add_argument("--data", required=True, help="data set directory (with manifest.json)")
    p.add_argument("--out", required=True, help="output directory: last.pt, final.pt, calibration.json")
    p.add_argument("--variant", default="full", choices=["full", "supervised-only", "no-dual-gamma"])
    p.add_argument("--fast", action="store_true", help="the fast schedule and network (depth 5)")
    p.add_argument("--epochs", type=int, default=None, help="total epochs (default: the schedule's)")
    p.add_argument("--depth", type=int, default=None, help="U-Net depth (default: 10, --fast: 5)")
    p.add_argument("--head", choices=["ratio", "olat"], default=None,
                   help="the U-Net's output: 'ratio' (default: quotient images OLAT_i / frame, times the frame) "
                        "or 'olat' (the seed's direct sigmoid output)")

    p = leaf("evaluate", "simulate the capture, train, and score against held-out ground truth", cmd_evaluate,
             "Render (or load cached) exemplars and a video in the simulated stage, fit the dual gamma, train the "
             "U-Net and two ablations, and score predicted OLATs and HDRI relighting of the video frames "
             "against ground truth, with two baselines. The last line is machine-readable.")
    p.add_argument("--fast", action="store_true", help="128x128, 6 exemplars, 8 frames, depth 5, 120 epochs (under 10 minutes on 2 cores)")
    p.add_argument("--data-root", default=None, help="cache directory of rendered data sets "
                   "(default $VHR_CACHE_DIR/relight or ~/.cache/vhr/relight)")
    p.add_argument("--size", type=int, default=None, help="override the crop size S")
    p.add_argument("--frames", dest="frames_n", type=int, default=None, help="override the number of video frames")
    p.add_argument("--spp", type=int, default=None, help="override the samples per pixel")
    p.add_argument("--epochs", type=int, default=None, help="override the total epochs")
    p.add_argument("--head", choices=["ratio", "olat"], default=None,
                   help="the U-Net's output: 'ratio' (default: quotient images OLAT_i / frame, times the frame) "
                        "or 'olat' (the seed's direct sigmoid output)")
    p.add_argument("--json", default=None, help="also write all results to this JSON file")
