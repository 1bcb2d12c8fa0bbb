"""``vhr meso``: dataset, train, infer, evaluate (seed ch. 4).

* ``vhr meso dataset --identities 19 --expressions 6 --res 512 --out DIR``: render and
  extract the training/test textures with exact displacement (:mod:`vhr.meso.dataset`).
* ``vhr meso train --data DIR --out CKPT``: Texture2Disp + SR on the training identities
  with the default evaluation's settings (``--fast``: the --fast evaluation's;
  ``--seed-settings``: the seed's x4 and pix2pix's optimizer, unmeasured); resumable: rerun
  the same command to continue.
* ``vhr meso infer --texture T.png --model CKPT --out D.exr``: a texture of the model's
  input size (the face window of the atlas, downsampled by the SR factor) -> the total
  displacement in mm at the output size.
* ``vhr meso refine --data DIR --model CKPT --sample NAME --out R.npz``: the model's
  prediction of one sample refined against the sample's multi-view renders in Mitsuba
  (:mod:`vhr.meso.refine`), scored before and after.
* ``vhr meso ceiling --res 2048 --factors 2,4``: the L1 the exact map keeps at each SR
  factor's input texel, as a share of the zero map's (:mod:`vhr.meso.ceiling`; no rendering).
* ``vhr meso evaluate [--fast] [--seeds N]``: trains every method on the training identities, fits the
  baselines and makes every choice on the validation identities, scores once on the test
  identities (:func:`vhr.meso.evaluate.split_identities`); writes ``results.json`` and
  ``report.html``; the last line is ``l1_mm=<x> l1_best_baseline_mm=<y> l1_pigment_mm=<z>
  l1_pigment_darkdeep_rms_mm=<w> l1_pigment_best_baseline_mm=<v>``.
  Default: 15 identities (10 train, 2 validation, 3 test) x 3 expressions in the 2K face
  chart, rendered by face-cropped 4096 px cameras, SR x4 (:data:`FULL_DATA`) with :meth:`~vhr.meso.settings.Settings.evaluation`, section ``meso``
  of ``docs/results.md``; ``--fast``: 7 identities (4 train, 1 validation, 2 test) x 3 at 512
  with :meth:`~vhr.meso.settings.Settings.fast`, section ``meso-fast`` (``--epochs`` and a
  ``--data`` set of other settings add a suffix). ``--seeds N`` (default 3, :data:`EVALUATE_SEEDS`;
  another count adds ``-seeds<N>``): the networks are trained with seeds 0..N-1 on the same
  data and split (``<work>/seed<s>/``, resumable) and reported as mean ± sample std over the
  seeds; the per-seed lines and the goal check are printed before the key line (the means).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from vhr.commands.common import add_common, add_group, int_list, positive_int, progress_enabled
from vhr.errors import InputError, check
from vhr.io.atomic import atomic_path
from vhr.io.images import read_image, write_exr
from vhr.meso.ceiling import ORACLES, texel_ceiling
from vhr.meso.dataset import (
    EXPRESSIONS,
    Dataset,
    DatasetConfig,
    build,
    load_split,
    normalize_texture,
)
from vhr.meso.evaluate import METHODS, NETWORK_METHODS, beats_line, evaluate, seed_line
from vhr.meso.model import load_model
from vhr.meso.refine import RefineConfig, measure
from vhr.meso.report import COLUMNS
from vhr.meso.settings import Settings
from vhr.meso.train import train_model

# --fast: 7 identities (0-3 to train on, 4 for validation, 5-6 held out for test) x 3 expressions
# (neutral, smile, brow-raise),
# a 512 atlas (the face at about 1.3 mm per texel), the four frontal cameras at 256 pixels
# (about 1.5 mm per pixel at the head), 16 spp stratified, the flat-lit stage light.
FAST_DATA = dict(identities=7, expressions=3, held_out=2, res=512, width=256, spp=16, cameras=(2, 3, 8, 9))
# the default evaluation, at the seed's sampling (issue 18): 15 identities (0-9 to train on,
# 10-11 for validation, 12-14 held out for test) x 3 expressions (neutral, smile, brow-raise),
# the 2K face chart (the face at about 0.12 mm per texel, median: the seed's 4K-class maps, the
# face having a chart of its own), the four frontal cameras at 4096 pixels reading out the face
# window only (about 0.09 mm per pixel: the pores resolve), 16 spp; with SR x4 the network input
# is at about 0.5 mm per texel.
FULL_DATA = dict(identities=15, expressions=3, held_out=3, res=2048, width=4096, crop="face", spp=16,
                 cameras=(2, 3, 8, 9))
# the default number of training seeds of 'vhr meso evaluate' (a trained result is a mean and spread)
EVALUATE_SEEDS = 3


def register(subparsers, groups) -> None:
    sub = add_group(subparsers, groups, "meso", "mesoscopic detail: texture -> displacement (seed ch. 4)", __doc__)

    d = sub.add_parser("dataset", help="render digital humans and extract textures with ground truth")
    d.add_argument("--identities", type=positive_int("--identities"), default=19)
    d.add_argument("--expressions", type=positive_int("--expressions"), default=6)
    d.add_argument("--res", type=positive_int("--res"), default=512, help="texture / displacement side (texels)")
    d.add_argument("--held-out", type=positive_int("--held-out"), default=None,
                   help="identities never trained on (default identities // 5, at least 1)")
    d.add_argument("--width", type=positive_int("--width"), default=None, help="camera image width (default res)")
    d.add_argument("--spp", type=positive_int("--spp"), default=36)
    d.add_argument("--light", choices=("stage", "uniform", "dome"), default="stage",
                   help="flat light: the stage seen from the face (no light from below; default), a uniform "
                        "environment, or the capture-sphere LEDs")
    d.add_argument("--sampler", choices=("multijitter", "independent", "stratified", "ldsampler"),
                   default="multijitter")
    d.add_argument("--shading", choices=("normalmap", "emboss"), default="normalmap")
    d.add_argument("--no-occlusion", dest="occlusion", action="store_false",
                   help="render without the relief's micro-occlusion (the normal map alone does not darken "
                        "cavities; see vhr.subject.skin.micro_occlusion)")
    d.add_argument("--cameras", default=None, help="comma-separated indices of the rig's cameras (default all 12)")
    d.add_argument("--crop", choices=("face",), default=None,
                   help="'face': each camera renders only the window of its sensor that holds the face, at the "
                        "sensor's full sampling (with --width 4096 about 0.09 mm per pixel: pores resolve; "
                        "docs/crop.md); default: whole frames")
    d.add_argument("--out", required=True, help="output folder (samples are cached: a rerun resumes)")
    add_common(d)
    d.set_defaults(func=cmd_dataset)

    t = sub.add_parser("train", help="train Texture2Disp + super-resolution (resumable)")
    t.add_argument("--data", required=True, help="a folder from 'vhr meso dataset'")
    t.add_argument("--out", required=True, help="model checkpoint to write")
    t.add_argument("--fast", action="store_true", help="the --fast evaluation's settings (400 epochs); default: "
                                                    "the default evaluation's (the same networks, 160 epochs, SR x4)")
    t.add_argument("--seed-settings", action="store_true",
                   help="the seed's x4 SR with pix2pix's lr 2e-4 and batch 1, 200 epochs (not measured; at a 512 "
                        "atlas the input is 64 px, whose texel holds little of the map: see 'vhr meso ceiling')")
    t.add_argument("--epochs", type=positive_int("--epochs"), default=None, help="Texture2Disp epochs")
    add_common(t)
    t.set_defaults(func=cmd_train)

    i = sub.add_parser("infer", help="texture -> displacement map (mm, EXR)")
    i.add_argument("--texture", required=True, help="input texture (PNG sRGB or EXR linear), the model's input size")
    i.add_argument("--model", required=True, help="checkpoint from 'vhr meso train'")
    i.add_argument("--out", required=True, help="output displacement .exr (mm)")
    i.add_argument("--no-sr", action="store_true", help="bicubic instead of the SR network for D_H")
    add_common(i)
    i.set_defaults(func=cmd_infer)

    r = sub.add_parser("refine", help="refine a model's prediction of a dataset sample against its multi-view "
                                      "images in Mitsuba (photometric loss, dr.wrap), scored before/after")
    r.add_argument("--data", required=True, help="a dataset from 'vhr meso dataset' (ground truth for the scores)")
    r.add_argument("--model", required=True, help="checkpoint from 'vhr meso train' or 'vhr meso evaluate' (<work>/seed<s>/model.pt)")
    r.add_argument("--sample", required=True, help="sample name, e.g. id004_smile (manifest.json lists them)")
    r.add_argument("--views", type=int_list("--views"), default=None,
                   help="rig camera indices (default: the dataset's cameras)")
    r.add_argument("--iterations", type=positive_int("--iterations"), default=20, help="Adam steps (default 20)")
    r.add_argument("--lr", type=float, default=0.005, help="Adam step, mm (default 0.005)")
    r.add_argument("--spp", type=positive_int("--spp"), default=4, help="samples per pixel per render (default 4)")
    r.add_argument("--prior", type=float, default=0.0,
                   help="weight of the pull towards the network's map (default 0)")
    r.add_argument("--coarse", type=positive_int("--coarse"), default=1,
                   help="optimize the correction on a grid this many times coarser than the texels (default 1)")
    r.add_argument("--out", required=True, help="output .npz (refined window map, mm, and the losses)")
    add_common(r)
    r.set_defaults(func=cmd_refine)

    c = sub.add_parser("ceiling", help="the best L1 any method can reach at an atlas size and SR factor "
                                       "(the exact map at the input texel; no rendering)")
    c.add_argument("--res", type=positive_int("--res"), default=2048,
                   help="face chart side (default 2048, the default evaluation's; 4096 takes about a minute and "
                        "9 GB per map)")
    c.add_argument("--identities", type=int_list("--identities"), default=[12, 13, 14],
                   help="identity seeds (default 12,13,14: the default evaluation's held-out ones)")
    c.add_argument("--expressions", default="neutral,smile,brow-raise",
                   help="comma-separated expressions (default neutral,smile,brow-raise)")
    c.add_argument("--factors", type=int_list("--factors"), default=[2, 4, 8],
                   help="SR factors: the input is the face window divided by each (default 2,4,8)")
    add_common(c)
    c.set_defaults(func=cmd_ceiling)

    e = sub.add_parser("evaluate", help="full method, ablations and baselines: trained on the training "
                                        "identities, chosen on validation, scored on test")
    e.add_argument("--fast", action="store_true",
                   help="7 identities (4 train, 1 validation, 2 test) x 3 expressions at a 512 atlas; "
                        "default: 15 identities (10 train, 2 validation, 3 test) x 3 expressions in the 2K face "
                        "chart from face-cropped 4096 px cameras, SR x4 (about 0.5 -> 0.12 mm per texel)")
    e.add_argument("--data", default=None, help="an existing dataset (default: build one in --work)")
    e.add_argument("--epochs", type=positive_int("--epochs"), default=None,
                   help="Texture2Disp epochs (default 400 with --fast, 160 without; scale it with the "
                        "training set: both are about 1600 steps of 3 pairs)")
    e.add_argument("--seeds", type=positive_int("--seeds"), default=3,
                   help="training seeds 0..N-1 (default 3): the networks are trained once per seed (network init "
                        "and data order) on the same data and split, and scored as mean and sample std over seeds; "
                        "the baselines do not depend on the seed")
    e.add_argument("--workers", type=positive_int("--workers"), default=None,
                   help="seeds trained at a time, each in its own process with VHR_TORCH_THREADS threads "
                        "(default: the smaller of --seeds and twice the CPU count, so that with 3 seeds on 2 cores "
                        "no core idles through a last round; the scores do not depend on it)")
    e.add_argument("--out", "--work", dest="work", default=None,
                   help="work folder for the dataset, models (seed<s>/, resumable) and report (default meso-eval "
                        "or meso-eval-fast; --work is the same flag, as the other evaluate commands call it --out)")
    add_common(e)
    e.set_defaults(func=cmd_evaluate)


def _threads() -> None:
    """One torch thread by default (VHR_TORCH_THREADS overrides): these small networks gain
    nothing from intra-op threads and lose much on a shared machine."""
    import torch  # lazy: the command group loads without torch installed

    torch.set_num_threads(max(1, int(os.environ.get("VHR_TORCH_THREADS", "1"))))


def cmd_dataset(args) -> int:
    cams = None
    if args.cameras:
        try:
            cams = tuple(int(c) for c in args.cameras.split(","))
        except ValueError:
            raise InputError(f"meso dataset: '--cameras' must be comma-separated integers, got {args.cameras!r}") from None
    cfg = DatasetConfig(identities=args.identities, expressions=args.expressions, res=args.res,
                        held_out=args.held_out, width=args.width, spp=args.spp, light=args.light,
                        shading=args.shading, cameras=cams, sampler=args.sampler, occlusion=args.occlusion,
                        crop=args.crop)
    t = time.perf_counter()
    ds = build(args.out, cfg, show_progress=progress_enabled(args))
    print(f"dataset: {len(ds.manifest['samples'])} samples ({len(ds.names('train'))} train, "
          f"{len(ds.names('test'))} test, held-out seeds {cfg.test_seeds}) in {args.out} "
          f"({time.perf_counter() - t:.1f} s)")
    return 0


def _settings(fast: bool, epochs=None, seed_settings: bool = False):
    """--fast: Settings.fast(); otherwise Settings.evaluation() (the measured default of both
    ``train`` and ``evaluate``), or the seed-sized Settings() with ``seed_settings`` (x4,
    pix2pix's lr 2e-4 and batch 1, 200 epochs: not measured); ``epochs`` overrides the
    Texture2Disp epochs."""
    st = Settings() if seed_settings else Settings.fast() if fast else Settings.evaluation()
    return replace(st, t2d_epochs=epochs) if epochs else st


def cmd_train(args) -> int:
    _threads()
    if args.fast and args.seed_settings:
        raise InputError("meso train: '--seed-settings' and '--fast' choose different settings; give one of them")
    ds = Dataset.open(args.data)
    st = _settings(args.fast, args.epochs, args.seed_settings)
    data = load_split(ds, "train", st.scale)
    side = data["total"].shape[1]
    check((side // st.scale) % 16 == 0 and side % st.scale == 0, "meso train", "--data",
          f"a dataset whose face window ({side}) / scale ({st.scale}) is a multiple of 16", ds.res)
    t = time.perf_counter()
    meta = train_model(data, args.out, st)
    print(f"model: {args.out} (input {meta['input_size']}, output {meta['output_size']}, window "
          f"{meta['window']}; {len(data['name'])} training samples; {time.perf_counter() - t:.1f} s)")
    return 0


def read_texture(path) -> np.ndarray:
    """(H, W, 3) linear float texture (:func:`vhr.io.images.read_image`: EXR/HDR linear, PNG/JPEG
    8 or 16 bit sRGB-decoded); InputError for unreadable files or other channel counts.

    The channel count is checked on the file itself first, because ``read_image`` widens a grey
    image to RGB and drops an alpha channel, and a texture that is not RGB is a mistake here."""
    import cv2  # lazy: OpenCV only when a texture is read

    p = Path(path)
    check(p.is_file(), "meso infer", "--texture", "an existing image file", str(p))
    if p.suffix.lower() in (".exr", ".hdr"):
        a = read_image(p)
        ch = 1 if a.ndim == 2 else a.shape[2]
        check(ch == 3, "meso infer", "--texture", "an RGB (3-channel) texture", f"{ch} channel(s)")
        return a.astype(np.float32)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"meso infer: '--texture' must be a readable image (PNG, JPEG, EXR), got {str(p)!r}")
    ch = 1 if raw.ndim == 2 else raw.shape[2]
    check(ch == 3, "meso infer", "--texture", "an RGB (3-channel) texture", f"{ch} channel(s)")
    return read_image(p)


def cmd_infer(args) -> int:
    _threads()
    model = load_model(args.model)
    tex = read_texture(args.texture)
    n = model.input_size
    check(tex.shape[:2] == (n, n), "meso infer", "--texture", f"a {n}x{n} texture (the model's input size)",
          f"{tex.shape[1]}x{tex.shape[0]}")
    if not str(args.out).lower().endswith(".exr"):
        raise InputError(f"meso infer: '--out' must be an .exr path, got {args.out!r}")
    t = time.perf_counter()
    d = model.predict(normalize_texture(tex), use_sr=not args.no_sr)
    write_exr(args.out, d)
    print(f"displacement: {args.out} ({d.shape[1]}x{d.shape[0]}, mm, range [{d.min():.3f}, {d.max():.3f}]; "
          f"{time.perf_counter() - t:.2f} s)")
    return 0


def cmd_refine(args) -> int:
    _threads()
    if not str(args.out).lower().endswith(".npz"):
        raise InputError(f"meso refine: '--out' must be an .npz path, got {args.out!r}")
    ds = Dataset.open(args.data)
    cfg = RefineConfig(iterations=args.iterations, lr=args.lr, spp=args.spp, prior=args.prior, coarse=args.coarse)
    r = measure(ds, args.model, args.sample, views=args.views, config=cfg, show_progress=progress_enabled(args))
    with atomic_path(args.out) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, refined_mm=r["refined"], losses=r["losses"])
    print(f"{'':8s} {'L1 mm':>8s} {'pigment':>8s} {'medium':>8s} {'high':>8s} {'ang deg':>8s}")
    for k in ("zero", "before", "after"):
        m = r[k]
        print(f"{k:8s} {m['l1_mm']:8.4f} {m['l1_pigment_mm']:8.4f} {m['l1_medium_mm']:8.4f} {m['l1_high_mm']:8.4f} "
              f"{m['angular_deg']:8.3f}")
    print(f"loss over every view, same samples: prediction {r['loss_start']:.6f}, exact map {r['loss_exact']:.6f}")
    print(f"loss {r['losses'][0]:.5f} -> {r['losses'][-1]:.5f} over {len(r['losses'])} steps, {r['seconds']:.1f} s; "
          f"refined map: {args.out}")
    return 0


def cmd_ceiling(args) -> int:
    t = time.perf_counter()
    exprs = [e.strip() for e in args.expressions.split(",") if e.strip()]
    check(len(exprs) > 0 and all(e in EXPRESSIONS for e in exprs), "meso ceiling", "--expressions",
          f"comma-separated names from {', '.join(EXPRESSIONS)}", args.expressions)
    check(args.res >= 64 and args.res & (args.res - 1) == 0, "meso ceiling", "--res", "a power of two >= 64",
          args.res)
    c = texel_ceiling(args.identities, exprs, args.res, args.factors, show_progress=progress_enabled(args))
    print(f"texel ceiling: {len(c.samples)} maps at a {c.res} atlas ({c.mm_per_texel:.2f} mm/texel on the face); "
          f"zero map L1 {c.zero_mm:.4f} mm, pigment {c.zero_pigment_mm:.4f} mm")
    print(f"{'SR factor':>9s} {'input mm':>9s} {'L1 mm':>8s} {'/ zero':>7s} {'pigment':>8s} {'/ zero':>7s}")
    for r in c.rows:
        print(f"{r.factor:9d} {r.input_texel_mm:9.2f} {r.l1_mm:8.4f} {r.ratio:7.3f} {r.l1_pigment_mm:8.4f} "
              f"{r.ratio_pigment:7.3f}")
    print(f"({time.perf_counter() - t:.1f} s)")
    return 0


def _evaluate_name(args, ds: Dataset) -> str:
    """The results section: ``meso`` or ``meso-fast``, ``-epochs<N>`` for --epochs, ``-data`` for a
    --data set built with other settings than the command's own."""
    name = "meso-fast" if args.fast else "meso"
    if args.epochs:
        name += f"-epochs{args.epochs}"
    own = json.loads(json.dumps(asdict(DatasetConfig(**(FAST_DATA if args.fast else FULL_DATA)))))
    if args.data and ds.manifest.get("config") != own:
        name += "-data"
    if args.seeds != EVALUATE_SEEDS:
        name += f"-seeds{args.seeds}"
    return name


def _evaluate_command(args) -> str:
    return " ".join(["vhr meso evaluate"] + (["--fast"] if args.fast else [])
                    + ([f"--epochs {args.epochs}"] if args.epochs else []) + ([f"--data {args.data}"] if args.data else [])
                    + [f"--seeds {args.seeds}"])


def cmd_evaluate(args) -> int:
    _threads()
    t0 = time.perf_counter()
    work = Path(args.work or ("meso-eval-fast" if args.fast else "meso-eval"))
    if args.data:
        ds = Dataset.open(args.data)
    else:
        cfg = DatasetConfig(**(FAST_DATA if args.fast else FULL_DATA))
        ds = build(work / "data", cfg, show_progress=progress_enabled(args))
    st = _settings(args.fast, args.epochs)
    seeds = tuple(range(args.seeds))
    workers = args.workers or max(1, min(len(seeds), 2 * (os.cpu_count() or 1)))
    res = evaluate(ds, work, st, show_progress=progress_enabled(args), name=_evaluate_name(args, ds),
                   command=_evaluate_command(args), seeds=seeds, workers=workers)
    s = res["summary"]
    sd = res["spread"]["std"]
    info = res["info"]
    print(f"meso evaluate: {info['train_samples']} training samples (seeds {info['train_seeds']}), "
          f"{info['val_samples']} validation samples (seeds {info['val_seeds']}), "
          f"{info['test_samples']} test samples (seeds {info['test_seeds']}); window {info['window']} "
          f"of the {info['atlas_res']} atlas, input {info['input_size']} -> output {info['output_size']}, "
          f"{info['mm_per_texel']:.2f} mm/texel; training seeds {list(seeds)}")
    n_l1 = sum(not k.startswith("angular") for k in COLUMNS)
    print(f"{'method':18s} {'L1 mm':>15s} {'pigment':>15s} {'medium':>15s} {'high':>15s} {'wrinkle':>15s} "
          f"{'flat':>15s} {'ang deg':>13s} {'ang pig':>13s}")
    for m in METHODS + ORACLES:
        if m in s:
            r, e = s[m], sd[m]
            if m in NETWORK_METHODS:
                print(f"{m:18s} " + " ".join(f"{r[k]:.4f}±{e[k]:.4f}".rjust(15) for k in COLUMNS[:n_l1]) + " "
                      + " ".join(f"{r[k]:.3f}±{e[k]:.3f}".rjust(13) for k in COLUMNS[n_l1:]))
            else:
                print(f"{m:18s} " + " ".join(f"{r[k]:.4f}".rjust(15) for k in COLUMNS[:n_l1]) + " "
                      + " ".join(f"{r[k]:.3f}".rjust(13) for k in COLUMNS[n_l1:]))
    b = res["best"]
    print(f"test identities above; {', '.join(NETWORK_METHODS)}: mean ± sample std (ddof 1) over {len(seeds)} "
          f"training seed(s); the other rows do not depend on the training seed (the same each seed); best "
          f"baseline chosen on validation: {b['l1']} (L1), {b['l1_pigment']} (pigment L1); dark_is_deep*, "
          f"darker_is_deeper add the atlas prior")
    print(f"report: {work / 'report.html'}  results: {work / 'results.json'}  "
          f"({time.perf_counter() - t0:.1f} s)")
    for sd_ in seeds:
        print(seed_line(sd_, res["per_seed"][sd_], b))
    print(beats_line(res["goals"]), flush=True)
    print(res["record"]["key_line"], flush=True)
    return 0


__all__ = ["register", "read_texture"]
