"""Benchmark: relighting-network inference, frames per second at 512 x 512 on the CPU (seed 5.2.4).

Times one video frame in, one relit frame out (the network and the weighted sum of its 41
predicted OLAT images with one HDRI's weights, eq. 5.3; GrabCut, decoding and encoding are
timed apart) for two networks of :class:`vhr.relight.unet.UNet`:

- **default**: the architecture of :func:`vhr.relight.config.default_config` (what
  ``vhr relight evaluate`` trains by default);
- **seed**: the seed's 5.2.2 network (depth 10, base width 32, max width 512, 3x3 head,
  sigmoid OLAT output: ``UNetConfig()``).

Side by side in one run, timed interleaved (one call of each per round, ``--reps`` rounds
after a warm-up call each; the median per path), so a changing load falls on all alike:

- ``baseline``: eval mode, ``torch.no_grad()``, NCHW, the whole OLAT set out of the network
  and relit in NumPy (the path of ``vhr relight video`` before this benchmark);
- ``inference_mode``, then ``+ channels_last``, then ``+ BN folded``
  (:func:`vhr.relight.unet.inference_copy`);
- ``library, torch``: what ``vhr relight video`` runs now, :meth:`Relighter.relit_frames`
  (the folded channels-last copy and :meth:`UNet.relit`, which sums the head's maps with
  the weights without forming the OLAT set), at ``--batch`` and at twice that;
- ``bf16``: the library path with ``bf16=True`` (``torch.autocast`` in bfloat16; AMX on
  CPUs that have it; ``vhr relight video --bf16``), with its largest error relative to the
  float32 result (not the default: it changes the numbers);
- ``library, onnxruntime`` (when ``onnxruntime`` and ``onnx`` import, ``vhr[onnx]``): the
  same computation exported to ONNX and run by ONNX Runtime's CPU provider at
  ``--threads`` threads (``vhr relight video --backend onnx``);
- ``torch.compile`` (``--compile``) of the library path, its compile time printed.

``--sweep`` adds a table of other networks (depth, base width, max width, head kernel, output stride:
GMAC per frame and frames/s on the library path) to show what size reaches a frame rate.
The last line printed is exactly ``fps_512=<default> fps_512_seed=<seed>``: each the
frames/s of the faster float32 library backend that runs here (torch, or ONNX Runtime
when installed; the goal is 5 frames/s on 2 cores for the default).

Usage::

    python benchmarks/relight_infer.py                      # 512 x 512, 2 threads
    python benchmarks/relight_infer.py --sweep --reps 3
    python benchmarks/relight_infer.py --models default --compile
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _timing import interleaved_medians, median_time  # benchmarks/_timing.py

SWEEP = [  # (depth, base_width, max_width, head_kernel, output_stride)
    (10, 32, 512, 1, 1), (7, 16, 256, 1, 1), (6, 16, 128, 1, 1), (5, 16, 128, 1, 1), (6, 8, 128, 1, 1),
    (5, 8, 64, 1, 1), (4, 8, 64, 1, 1), (4, 4, 32, 1, 1), (6, 16, 128, 1, 2), (5, 16, 128, 1, 2),
    (5, 32, 128, 1, 2), (4, 16, 128, 1, 4),
]


def _nhwc(a):
    """(B, 3, H, W) -> (B, H, W, 3); (B, H, W, 3) unchanged."""
    a = np.asarray(a)
    return np.transpose(a, (0, 2, 3, 1)) if a.shape[1] == 3 and a.shape[-1] != 3 else a


def conv_gmac(net, res: int) -> float:
    """Multiply-accumulates of the convolutions for one res x res frame, in 10^9."""
    import torch

    total = [0]

    def hook(m, inp, out):
        total[0] += out[0].numel() * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.inference_mode():
        net(torch.zeros(1, 3, res, res))
    for h in hs:
        h.remove()
    return total[0] / 1e9


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="torch threads (the goal is for 2 cores)")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile (minutes of compiling)")
    ap.add_argument("--sweep", action="store_true", help="also time smaller networks (the library path)")
    ap.add_argument("--models", default="default,seed", help="comma-separated: default, seed")
    args = ap.parse_args(argv)

    import torch

    from vhr.errors import InputError
    from vhr.relight.config import default_config
    from vhr.relight.infer import Relighter, require_onnxruntime
    from vhr.relight.unet import UNet, UNetConfig, inference_copy

    torch.set_num_threads(args.threads)
    try:
        require_onnxruntime("relight_infer")
        has_onnx = True
    except InputError:
        has_onnx = False
    dc = default_config()
    nets = {"default": UNetConfig(depth=dc.depth, base_width=dc.base_width, max_width=dc.max_width,
                                  output=dc.output, head_kernel=dc.head_kernel, output_stride=dc.output_stride),
            "seed": UNetConfig()}
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 0.05, size=(41, 3)).astype(np.float32)
    frames = rng.uniform(0, 1, size=(2 * args.batch, args.res, args.res, 3)).astype(np.float32)
    masks = np.ones(frames.shape[:3], np.float32)
    print(f"# torch {torch.__version__}, {torch.get_num_threads()} threads, {args.res} x {args.res}, "
          f"batch {args.batch}, median of {args.reps} after a warm-up")

    def make_relighter(cfg):
        torch.manual_seed(0)
        net = UNet(cfg).eval()
        for m in net.modules():   # non-trivial batch-norm statistics, as after training
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 2.0)
        return Relighter(net, calibration=None)

    def line(name, mode, t, b, extra=""):
        print(f"{name:8s} {mode:34s} {1000 * t / b:9.1f} ms/frame {b / t:8.3f} frames/s {extra}", flush=True)
        return b / t

    def time_model(name, cfg) -> dict:
        """Print the side-by-side times of one network; return its frames/s per library backend."""
        rl = make_relighter(cfg)
        net = rl.model
        b = args.batch
        x = torch.as_tensor(np.transpose(frames[:b], (0, 3, 1, 2))).contiguous()
        xcl = x.contiguous(memory_format=torch.channels_last)
        print(f"{name}: {cfg}  {sum(p.numel() for p in net.parameters()) / 1e6:.2f} M parameters, "
              f"{conv_gmac(net, args.res):.1f} GMAC/frame", flush=True)

        def relight_np(olat):
            return np.einsum("ck,bckhw->bkhw", w, olat, optimize=True)

        def baseline():
            with torch.no_grad():
                return relight_np(net(x).numpy())

        def inf_mode():
            with torch.inference_mode():
                return relight_np(net(x).numpy())

        cl = UNet(cfg).eval()
        cl.load_state_dict(net.state_dict())
        cl = cl.to(memory_format=torch.channels_last)

        def chl():
            with torch.inference_mode():
                return relight_np(cl(xcl).numpy())

        folded = inference_copy(net)

        def fold():
            with torch.inference_mode():
                return relight_np(folded(xcl).numpy())

        def library(bb=b):
            return rl.relit_frames(frames[:bb], masks[:bb], w)

        def bf16():
            return rl.relit_frames(frames[:b], masks[:b], w, bf16=True)

        def onnx(bb=b):
            return rl.relit_frames(frames[:bb], masks[:bb], w, backend="onnx")

        ref = library()
        modes = {"baseline (no_grad, NCHW, numpy sum)": (baseline, b), "inference_mode": (inf_mode, b),
                 "+ channels_last": (chl, b), "+ BN folded": (fold, b), "library, torch": (library, b),
                 f"library, torch, batch {2 * b}": (lambda: library(2 * b), 2 * b),
                 "library, torch, bf16 autocast": (bf16, b)}
        if has_onnx:
            t0 = time.perf_counter()
            onnx()
            print(f"{name:8s} ONNX export and session: {time.perf_counter() - t0:.1f} s", flush=True)
            modes.update({"library, onnxruntime": (onnx, b),
                          f"library, onnxruntime, batch {2 * b}": (lambda: onnx(2 * b), 2 * b)})
        errs = {k: float(np.abs(_nhwc(f()) - ref).max() / np.abs(ref).max()) for k, (f, _) in modes.items()
                if "batch" not in k}
        times = interleaved_medians({k: f for k, (f, _) in modes.items()}, args.reps)
        result = {}
        for k, (_, bb) in modes.items():
            note = "" if k not in errs or k == "library, torch" else (
                f"(max error rel. to the library's torch path {errs[k]:.1e})")
            f_ = line(name, k, times[k], bb, note)
            if k in ("library, torch", "library, onnxruntime"):
                result[k.split(", ")[1]] = f_
        if args.compile:
            wt = torch.as_tensor(w)
            comp = torch.compile(lambda xx: folded.relit(xx, wt))
            t0 = time.perf_counter()
            try:
                with torch.inference_mode():
                    comp(xcl)
                tc = time.perf_counter() - t0

                def compiled():
                    with torch.inference_mode():
                        return comp(xcl).numpy()

                tt = interleaved_medians({"c": compiled, "l": library}, args.reps)
                err = float(np.abs(_nhwc(compiled()) - ref).max() / np.abs(ref).max())
                line(name, "torch.compile (library path)", tt["c"], b,
                     f"(compile {tc:.0f} s, max rel. diff {err:.1e}; library path in the same rounds "
                     f"{b / tt['l']:.3f} frames/s)")
            except Exception as exc:  # noqa: BLE001 - a benchmark reports what failed
                print(f"{name:8s} torch.compile failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
        return result

    fps = {name: time_model(name, nets[name]) for name in [m.strip() for m in args.models.split(",") if m.strip()]}

    if args.sweep:
        print(f"# sweep: the library path, float32, batch {args.batch}, ratio head; frames/s with torch"
              + (" and with onnxruntime" if has_onnx else ""))
        print(f"{'depth':>5s} {'base':>4s} {'max':>4s} {'head':>4s} {'stride':>6s} {'M params':>8s} {'GMAC':>6s} "
              f"{'torch':>8s}"
              + (f" {'onnxrt':>8s}" if has_onnx else ""))
        rls, fns = {}, {}
        for key in SWEEP:
            depth, base, mx, hk, st = key
            if args.res % (st * 2 ** (depth - 1)) == 0:
                rl = rls[key] = make_relighter(UNetConfig(depth=depth, base_width=base, max_width=mx, head_kernel=hk,
                                                          output="ratio", output_stride=st))
                for be in ("torch", "onnx") if has_onnx else ("torch",):
                    fns[key + (be,)] = (lambda rl=rl, be=be: rl.relit_frames(frames[:args.batch], masks[:args.batch],
                                                                             w, backend=be))
        tt = interleaved_medians(fns, args.reps)
        for key, rl in rls.items():
            cols = " ".join(f"{args.batch / tt[key + (be,)]:8.3f}" for be in (("torch", "onnx") if has_onnx
                                                                              else ("torch",)))
            print(f"{key[0]:5d} {key[1]:4d} {key[2]:4d} {key[3]:4d} {key[4]:6d} "
                  f"{sum(p.numel() for p in rl.model.parameters()) / 1e6:8.2f} {conv_gmac(rl.model, args.res):6.1f} "
                  f"{cols}", flush=True)

    from vhr.relight.masks import grabcut_mask

    enc = (frames[0] ** (1 / 2.2)).astype(np.float32)
    print(f"# apart from the network: GrabCut mask of one {args.res} x {args.res} frame "
          f"{1000 * median_time(lambda: grabcut_mask(enc), args.reps):.1f} ms at full resolution, "
          f"{1000 * median_time(lambda: grabcut_mask(enc, max_size=256), args.reps):.1f} ms shrunk to 256 "
          f"(vhr relight video's default --mask-size)")
    best = {k: max(v.values()) for k, v in fps.items()}
    for k, v in fps.items():
        print(f"# {k}: fastest float32 library backend {max(v, key=v.get)} ({best[k]:.3f} frames/s)")
    print(f"fps_512={best.get('default', float('nan')):.3f} fps_512_seed={best.get('seed', float('nan')):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
