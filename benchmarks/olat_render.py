"""Benchmark: the one-pass ``vhr_olat`` integrator vs per-condition ``direct`` loops.

For the 41 conditions of the ``ndt-931`` stage (banks of ~22 of 931 LEDs on an 8 m
dome), 512x512, 32 spp, Mitsuba's default (Gaussian) pixel filter, three ways of
rendering every OLAT image:

- ``one-pass``: :func:`vhr.render.olat.render_olat` (one camera ray per sample, next-event
  estimation to every condition's bank inside a ``dr.while_loop``);
- ``fresh``: a fresh scene per condition with only that bank's LEDs, Mitsuba ``direct``
  (:func:`vhr.render.olat.render_patterns`);
- ``traverse``: one scene with all banks; per condition the other banks are switched off
  through ``mi.traverse`` (``emitter.sampling_weight`` and ``emitter.radiance`` to 0).

Each method is run twice: ``cold`` is its first run in this process (kernels compiled;
the Dr.Jit kernel cache is a fresh temporary ``$HOME/.drjit`` unless ``--keep-cache``),
``warm`` the second run (kernels cached). Clocks stop after the images are in numpy
(rendering is asynchronous). The speedup is the faster per-condition loop's warm time
over the one-pass warm time.

Quality: for a few conditions, each method's RMSE against a high-spp reference (1024
spp, averaged from 64-spp passes with their own seeds; by default rendered with the
one-pass integrator on those conditions only, which is unbiased (tests/test_render_olat.py)
and much faster than ``direct`` here; ``--ref-method direct`` for Mitsuba's). The
one-pass RMSE must be within 5 % of the faster loop's (equal noise at equal spp). The last line printed is exactly ``speedup=<ratio>`` (goal: at least 3).

Usage::

    python benchmarks/olat_render.py               # 512 px, 32 spp, 41 conditions
    python benchmarks/olat_render.py --quick       # 128 px smoke run
    python benchmarks/olat_render.py --res 256 --spp 16 --conditions 10
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time

import numpy as np


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=512, help="image width = height (default 512)")
    ap.add_argument("--spp", type=int, default=32, help="samples per pixel (default 32)")
    ap.add_argument("--conditions", type=int, default=0, help="first N conditions of ndt-931 (default all 41)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 128 px")
    ap.add_argument("--ref-spp", type=int, default=1024, help="spp of the reference (default 1024)")
    ap.add_argument("--ref-method", choices=("one-pass", "direct"), default="one-pass",
                    help="reference renderer: the one-pass integrator on the reference conditions only "
                         "(default; unbiased, tests/test_render_olat.py) or Mitsuba direct (slower)")
    ap.add_argument("--ref-conditions", type=int, default=3, help="conditions with an RMSE check (default 3)")
    ap.add_argument("--keep-cache", action="store_true", help="use the normal ~/.drjit kernel cache for the cold runs")
    ap.add_argument("--subject", choices=("auto", "spheres"), default="auto",
                    help="auto: vhr.subject.default_subject() if it imports, else two spheres")
    a = ap.parse_args(argv)
    if a.quick:
        a.res = 128
        a.ref_spp = min(a.ref_spp, 512)
    return a


def subject_parts(kind: str):
    """The default subject's render parts, or a head-sized sphere plus a small occluder."""
    if kind == "auto":
        try:
            from vhr.subject import default_subject

            parts = default_subject().render_parts()
            return parts, "vhr.subject.default_subject()"
        except Exception as exc:  # noqa: BLE001 - fall back to spheres, say why
            print(f"# vhr.subject unavailable ({type(exc).__name__}: {exc}); using spheres", flush=True)
    import trimesh

    from vhr.mesh import Material, RenderPart

    big = trimesh.creation.icosphere(subdivisions=4, radius=0.09)
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    parts = [RenderPart("head", np.asarray(big.vertices), np.asarray(big.faces), material=Material("skin")),
             RenderPart("ball", np.asarray(small.vertices) + [0.07, 0.06, 0.09], np.asarray(small.faces),
                        material=Material("diffuse", albedo=(0.7, 0.7, 0.7)))]
    return parts, "spheres (r 9 cm + r 3 cm occluder)"


def sync(img) -> np.ndarray:
    """Force the asynchronous render to finish (numpy conversion)."""
    return np.asarray(img)


def run_one_pass(parts, dome, cam, spp, seed):
    from vhr.render.olat import render_olat

    return render_olat(parts, dome, cam, spp=spp, seed=seed, show_progress=False)


def run_fresh(parts, dome, cam, spp, seed):
    from vhr.render.olat import render_patterns
    from vhr.stage.patterns import olat_sequence

    return render_patterns(parts, dome, cam, olat_sequence(dome), spp=spp, seed=seed, show_progress=False)


def run_traverse(parts, dome, cam, spp, seed):
    """One scene with every bank; per condition the others off via mi.traverse."""
    import mitsuba as mi

    from vhr.render.scene import build_scene

    w = np.zeros((dome.n_leds, 3))
    for b in dome.banks:
        w[b] = 1.0
    scene, led_of_emitter = build_scene(parts, cam, dome=dome, led_weights=w, spp=spp, seed=seed)
    params = mi.traverse(scene)
    cond = dome.condition_of_led[led_of_emitter]
    ids = [e.get_shape().id() for e in scene.emitters()]
    on_rad = float(dome.led_radiance)
    state = np.ones(len(ids), dtype=bool)
    out = np.zeros((dome.n_conditions, cam.height, cam.width, 3), dtype=np.float32)
    for c in range(dome.n_conditions):
        want = cond == c
        for k in np.flatnonzero(want != state):
            params[f"{ids[k]}.emitter.sampling_weight"] = 1.0 if want[k] else 0.0
            params[f"{ids[k]}.emitter.radiance.value"] = mi.Color3f(on_rad if want[k] else 0.0)
        params.update()
        state = want
        out[c] = sync(mi.render(scene, seed=seed, spp=spp))[..., :3]
    del params
    del scene
    gc.collect()
    return out


METHODS = {"one-pass": run_one_pass, "fresh": run_fresh, "traverse": run_traverse}


def reference(parts, dome, cam, ids, spp, method, pass_spp=64):
    """High-spp images of conditions ``ids``: the mean of independent renders of at most
    ``pass_spp`` spp each (one Mitsuba render of 512 x 512 x 1024 samples would not fit in
    memory), seeds disjoint from the timed runs."""
    from vhr.render.olat import render_olat, render_patterns
    from vhr.stage.patterns import olat

    sub = dome.with_conditions(ids)
    n = max(1, -(-spp // pass_spp))
    acc = np.zeros((len(ids), cam.height, cam.width, 3), np.float64)
    for k in range(n):
        s = min(pass_spp, spp - k * pass_spp) if spp > pass_spp else spp
        if method == "one-pass":
            img = render_olat(parts, sub, cam, spp=s, seed=1000 + k, show_progress=False)
        else:
            img = render_patterns(parts, dome, cam, [olat(dome, c) for c in ids], spp=s, seed=1000 + k,
                                  show_progress=False)
        acc += img * (s / spp)
        gc.collect()
    return acc


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def main(argv=None) -> int:
    args = parse_args(argv)
    if not args.keep_cache:
        # an empty kernel cache for the cold numbers; Dr.Jit reads $HOME when it starts
        tmp_home = tempfile.mkdtemp(prefix="vhr-bench-home-")
        os.environ["HOME"] = tmp_home
    from vhr import backend

    mi = backend.init()
    import drjit as dr

    from vhr.render.validate import validation_camera
    from vhr.stage.presets import load_stage

    dome = load_stage("ndt-931")
    if args.conditions:
        dome = dome.with_conditions(list(range(min(args.conditions, dome.n_conditions))))
    C = dome.n_conditions
    parts, subj = subject_parts(args.subject)
    cam = validation_camera(args.res)
    print(f"# variant={mi.variant()} threads={dr.thread_count()} subject={subj} dome={dome.name} "
          f"C={C} LEDs/bank={dome.bank_sizes.min()}-{dome.bank_sizes.max()} res={args.res} spp={args.spp} "
          f"filter=gaussian kernel_cache={'~/.drjit' if args.keep_cache else 'fresh temporary'}", flush=True)

    times: dict[str, dict[str, float]] = {}
    images: dict[str, np.ndarray] = {}
    for name, fn in METHODS.items():
        times[name] = {}
        for phase, seed in (("cold", 11), ("warm", 12)):
            gc.collect()
            t = time.perf_counter()
            img = fn(parts, dome, cam, args.spp, seed)
            dr.sync_thread()
            times[name][phase] = time.perf_counter() - t
            print(f"{name:9s} {phase}: {times[name][phase]:7.2f} s  ({1000 * times[name][phase] / C:7.1f} ms per OLAT image)",
                  flush=True)
        images[name] = img
        gc.collect()

    # quality: RMSE against a high-spp direct reference for a few conditions
    nref = max(1, min(args.ref_conditions, C))
    ref_ids = sorted({int(round(x)) for x in np.linspace(0, C - 1, nref)})
    t = time.perf_counter()
    ref = reference(parts, dome, cam, ref_ids, args.ref_spp, args.ref_method)
    t_ref = time.perf_counter() - t
    print(f"# reference: {args.ref_method}, {args.ref_spp} spp, conditions {ref_ids} ({t_ref:.1f} s)", flush=True)
    err = {}
    for name in METHODS:
        per = [rmse(images[name][c], ref[i]) for i, c in enumerate(ref_ids)]
        err[name] = float(np.sqrt(np.mean(np.square(per))))
        print(f"rmse {name:9s}: " + " ".join(f"c{c}={e:.4g}" for c, e in zip(ref_ids, per)) + f"  all={err[name]:.4g}",
              flush=True)
    best_loop = min(("fresh", "traverse"), key=lambda m: times[m]["warm"])
    rel = err["one-pass"] / max(err[best_loop], 1e-30) - 1.0
    agree = abs(rel) <= 0.05
    print(f"rmse one-pass vs {best_loop}: {rel:+.2%} -> {'agree within 5%' if agree else 'DIFFER by more than 5%'}")
    for phase in ("cold", "warm"):
        fastest = min(times["fresh"][phase], times["traverse"][phase])
        print(f"speedup ({phase}): {fastest / times['one-pass'][phase]:.2f}x "
              f"(fresh {times['fresh'][phase]:.2f} s, traverse {times['traverse'][phase]:.2f} s, "
              f"one-pass {times['one-pass'][phase]:.2f} s)")
    print(f"time per OLAT image (warm): one-pass {1000 * times['one-pass']['warm'] / C:.1f} ms, "
          f"{best_loop} {1000 * times[best_loop]['warm'] / C:.1f} ms")
    speedup = times[best_loop]["warm"] / times["one-pass"]["warm"]
    print(f"speedup={speedup:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
