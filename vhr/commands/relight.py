"""``vhr relight``: relight OLAT sets and video (seed ch. 5).

``relight olat`` relights an OLAT set with an HDRI, a dome pattern or a mirror-ball probe
(seed 5.2.1); ``relight video``, ``train`` and ``evaluate`` drive :mod:`vhr.relight`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import replace
from pathlib import Path

from vhr.commands.common import add_group, add_leaf, progress_enabled
from vhr.errors import check

log = logging.getLogger("vhr.relight")


def register(sub, groups: dict) -> None:
    gs = add_group(sub, groups, "relight", "relight OLAT sets and video",
                   "Image-based relighting from OLAT reflectance fields (seed ch. 5).")
    p = add_leaf(gs, "olat", "relight an OLAT set with an HDRI, a dome pattern or a mirror-ball probe", cmd_relight_olat,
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

    def leaf(name, help, func, description=None):
        p = add_leaf(gs, name, help, func, description)
        p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
        return p

    p = leaf("video", "relight interview frames or a video file with a trained network and an HDRI", cmd_video,
             "Predict each frame's OLAT set with a trained U-Net (its directory holds final.pt and "
             "calibration.json) and relight it with an HDRI, batch by batch; writes relit_<t>.exr/.png, or an "
             "MP4 when --out ends in .mp4. Video files in and out need PyAV: pip install 'vhr[video]'.")
    p.add_argument("--model", required=True, help="final.pt of 'vhr relight train' (or its directory)")
    p.add_argument("--frames", required=True, help="directory of frames (PNG/JPEG camcorder images or linear EXR), "
                   "or a video file (MP4, MOV, MKV, ...)")
    p.add_argument("--hdri", default="courtyard", help="built-in HDRI name or an EXR/HDR lat-long path")
    p.add_argument("--rotate-per-frame", type=float, default=0.0, help="rotate the HDRI by this many degrees per frame")
    p.add_argument("--batch", type=int, default=4, help="frames per network batch")
    p.add_argument("--fps", type=float, default=None, help="frame rate of an MP4 output (None: the input "
                   "video's, else 30)")
    p.add_argument("--bf16", action="store_true", help="run the network in bfloat16 (faster on CPUs with "
                   "bfloat16 matrix units, e.g. AMX; results differ by bfloat16 rounding)")
    p.add_argument("--mask-size", type=int, default=256, help="GrabCut (the foreground mask of every frame) runs "
                   "on the frame shrunk to this longer side, its mask scaled back (default 256; 0: full "
                   "resolution, slower)")
    p.add_argument("--backend", choices=["torch", "onnx"], default="torch", help="run the network in torch, or "
                   "exported to ONNX Runtime (pip install 'vhr[onnx]')")
    p.add_argument("--out", required=True, help="output directory, or an .mp4 file (H.264)")

    p = leaf("train", "train the relighting U-Net on a data set directory", cmd_train,
             "Fit the dual gamma on the exemplars and train the U-Net with the semi-supervised schedule "
             "(seed 5.2.3) on a data set written by vhr.relight.capture.build_dataset (e.g. by 'vhr relight evaluate').")
    p.add_argument("--data", required=True, help="data set directory (with manifest.json)")
    p.add_argument("--out", required=True, help="output directory: last.pt, final.pt, calibration.json")
    p.add_argument("--variant", default="full", choices=["full", "supervised-only", "no-dual-gamma"])
    p.add_argument("--fast", action="store_true", help="the --fast schedule and network (depth 4)")
    p.add_argument("--preset", choices=["default", "seed"], default=None,
                   help="the schedule and network of 'vhr relight evaluate --preset' (default: 'default')")
    p.add_argument("--epochs", type=int, default=None, help="total epochs (default: the schedule's)")
    p.add_argument("--depth", type=int, default=None, help="U-Net depth (default: the preset's, 5; --fast: 4; seed: 10)")
    p.add_argument("--output-stride", type=int, choices=[1, 2, 4], default=None,
                   help="the quotient maps at 1/N of the frame's resolution (default: the preset's, 2; "
                        "--fast and seed: 1)")
    _add_head_and_ema(p)

    p = leaf("evaluate", "simulate the capture, train, and score against held-out ground truth", cmd_evaluate,
             "Render (or load cached) exemplars and a video in the simulated stage, fit the dual gamma, train the "
             "U-Net and two ablations, and score predicted OLATs and HDRI relighting of the video frames "
             "against ground truth, with two baselines. Writes results.json (--out) and its section of "
             "docs/results.md; the last line is machine-readable.")
    p.add_argument("--fast", action="store_true", help="96x96, 6 exemplars, 16 frames, depth 5 at "
                   "output stride 2, 144 epochs, 3 seeds (about 10 minutes on 2 idle cores, cold)")
    p.add_argument("--preset", choices=["default", "seed"], default=None,
                   help="'default': sized for 2 CPU cores (3 h, 12 GB); 'seed': the seed's 512x512, depth 10, "
                        "1040 epochs (a GPU run: the backend picks CUDA when it works)")
    p.add_argument("--seeds", type=int, default=None, help="training seeds; every score is their mean ± std "
                   "(default 3)")
    p.add_argument("--data-root", default=None, help="cache directory of rendered data sets "
                   "(default $VHR_CACHE_DIR/relight or ~/.cache/vhr/relight)")
    p.add_argument("--size", type=int, default=None, help="override the crop size S")
    p.add_argument("--frames", dest="frames_n", type=int, default=None, help="override the number of video frames")
    p.add_argument("--spp", type=int, default=None, help="override the samples per pixel")
    p.add_argument("--epochs", type=int, default=None, help="override the total epochs")
    p.add_argument("--depth", type=int, default=None, help="override the U-Net depth (default 5; --fast: 4; seed: 10)")
    p.add_argument("--output-stride", type=int, choices=[1, 2, 4], default=None,
                   help="override the output stride: the quotient maps at 1/N of the frame's resolution "
                        "(default 2; --fast and seed: 1)")
    _add_head_and_ema(p)
    p.add_argument("--out", default="relight-eval", help="folder of results.json")
    p.add_argument("--json", default=None, help="also write all results to this JSON file")



def _add_head_and_ema(p) -> None:
    """The --head, --ema and --shift-px flags, the same for 'train' and 'evaluate'."""
    p.add_argument("--head", choices=["ratio", "olat"], default=None,
                   help="the U-Net's output: 'ratio' (default: quotient images OLAT_i / frame, times the frame) "
                        "or 'olat' (the seed's direct sigmoid output)")
    p.add_argument("--ema", type=float, default=None, metavar="DECAY",
                   help="decay per step of an exponential moving average of the weights, which becomes the "
                        "trained network (0: none; default: the preset's)")
    p.add_argument("--shift-px", type=int, default=None, metavar="N",
                   help="largest random translation of the training images, masks and OLAT sets, in pixels "
                        "on each axis (0: none; default: the preset's, 24 for the default, none for --fast "
                        "and the seed's)")


def cmd_relight_olat(args) -> int:
    from vhr.io.atomic import atomic_dir
    from vhr.io.images import write_exr, write_png
    from vhr.render.envmap import env_weights, load_hdri
    from vhr.render.olat import OLATSet, dome_from_manifest
    from vhr.render.relighting import relight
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


def _threads(n) -> None:
    import torch

    if n:
        torch.set_num_threads(int(n))


def _eval_config(args):
    from vhr.relight.config import fast_config, preset_config

    cfg = fast_config() if args.fast else preset_config(getattr(args, "preset", None) or "default")
    data = cfg.data
    if getattr(args, "size", None):
        data = replace(data, size=int(args.size))
    if getattr(args, "frames_n", None):
        data = replace(data, frames=int(args.frames_n))
    if getattr(args, "spp", None):
        data = replace(data, spp=int(args.spp), video_spp=int(args.spp))
    if data.frames != cfg.data.frames and cfg.split is not None:   # keep the split's proportions
        cfg = replace(cfg, data=data, split=_rescale_split(cfg.split, data.frames))
        if cfg.split[1] == 0:   # no choose frames: nothing to choose the learning rate on
            cfg = replace(cfg, lrs=())
    cfg = replace(cfg, data=data)
    if getattr(args, "seeds", None):
        cfg = replace(cfg, seeds=int(args.seeds))
    if getattr(args, "epochs", None):
        cfg = replace(cfg, epochs=int(args.epochs))
    if getattr(args, "head", None):
        cfg = replace(cfg, output=args.head)
    if getattr(args, "depth", None):
        cfg = replace(cfg, depth=int(args.depth))
    if getattr(args, "output_stride", None):
        cfg = replace(cfg, output_stride=int(args.output_stride))
    if getattr(args, "ema", None) is not None:
        cfg = replace(cfg, ema=float(args.ema))
    if getattr(args, "shift_px", None) is not None:
        cfg = replace(cfg, shift_px=int(args.shift_px))
    return cfg


def _rescale_split(split, frames: int) -> tuple:
    """(transductive, choose, inductive) counts for ``frames`` frames in ``split``'s proportions,
    with at least one transductive and (from 2 frames) one inductive frame."""
    tot = sum(split)
    ind = max(1 if frames >= 2 else 0, int(round(split[2] * frames / tot)))
    ch = min(int(round(split[1] * frames / tot)) if frames >= 3 else 0, max(frames - ind - 1, 0))
    return (frames - ch - ind, ch, ind)


def _overrides(args) -> dict:
    """The configuration flags given (as :func:`_eval_config` applies them), by section-name key."""
    given = {"size": getattr(args, "size", None), "frames": getattr(args, "frames_n", None),
             "spp": getattr(args, "spp", None), "epochs": getattr(args, "epochs", None),
             "head": getattr(args, "head", None), "seeds": getattr(args, "seeds", None),
             "depth": getattr(args, "depth", None), "output-stride": getattr(args, "output_stride", None),
             "preset": getattr(args, "preset", None)}
    out = {k: v for k, v in given.items() if v}
    if getattr(args, "ema", None) is not None:      # --ema 0 is a setting too
        out["ema"] = args.ema
    if getattr(args, "shift_px", None) is not None:
        out["shift-px"] = args.shift_px
    return out


def cmd_evaluate(args) -> int:
    from vhr.io.atomic import write_text
    from vhr.relight.evaluate import evaluate
    from vhr.relight.report import (
        beats_lines,
        command_line,
        format_report,
        section_name,
        write_record,
    )
    from vhr.relight.report_html import write_report_html

    _threads(args.threads)
    check(not (args.fast and args.preset), "vhr relight evaluate", "--preset", "not given with --fast",
          args.preset)
    cfg = _eval_config(args)
    t0 = time.perf_counter()
    res = evaluate(cfg, root=args.data_root, show_progress=progress_enabled(args))
    examples = res.pop("examples", None)     # arrays for the page, not for results.json
    over = _overrides(args)
    record = write_record(res, args.out, section_name(args.fast, over), command_line(args.fast, over),
                          seconds=time.perf_counter() - t0)
    page = write_report_html(args.out, record, res, examples, beats_lines(res), res.get("choose_baselines"))
    log.info("report: %s", page)
    if args.json:
        write_text(args.json, json.dumps(res, indent=1, default=str))
    log.info("evaluate took %.1f s; results: %s", time.perf_counter() - t0, Path(args.out) / "results.json")
    print(format_report(res), flush=True)   # the key line is the last line printed
    return 0


def cmd_train(args) -> int:
    from vhr.relight.calibration import fit_calibration
    from vhr.relight.dataset import load_dataset
    from vhr.relight.variants import train_variant

    _threads(args.threads)
    ds = load_dataset(args.data)
    cfg = _eval_config(args)
    m, st = cfg.depth, cfg.output_stride
    check(ds.size[0] % (st * 2 ** (m - 1)) == 0, "vhr relight train", "--depth",
          f"such that the data set's size {ds.size[0]} is divisible by output_stride * 2^(depth-1) "
          f"(output stride {st})", m)
    cal = fit_calibration(ds, "single" if args.variant == "no-dual-gamma" else "dual")
    print(f"calibration: g1={cal.g1:.4f} g2={cal.g2:.4f} scale={cal.scale:.4f} rms={cal.rms:.4f}")
    _, ckdir = train_variant(ds, cal, cfg, args.variant, show_progress=progress_enabled(args),
                             checkpoint_dir=args.out)
    print(f"trained {args.variant} ({cfg.epochs} epochs, depth {cfg.depth}) -> {ckdir / 'final.pt'}")
    return 0


def cmd_video(args) -> int:
    from vhr.relight.infer import load_relighter, relight_video

    _threads(args.threads)
    rl = load_relighter(args.model)
    t0 = time.perf_counter()
    res = relight_video(rl, args.frames, args.hdri, args.out, rotate_per_frame=args.rotate_per_frame,
                        batch=args.batch, show_progress=progress_enabled(args), fps=args.fps,
                        bf16=args.bf16, backend=args.backend, mask_size=args.mask_size or None)
    dt = time.perf_counter() - t0
    print(f"relit {res.frames} frames under {args.hdri} -> {args.out} in {dt:.1f} s "
          f"({res.frames / max(dt, 1e-9):.2f} frames/s)")
    return 0
