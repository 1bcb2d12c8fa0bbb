"""Experiment: ``vhr_olat`` rendered as a wavefront, against its one-kernel render.

``vhr_olat`` (plugins/olat_integrator.py) renders in one kernel: one lane per camera
sample, a loop over the conditions that traces each shadow ray where it is needed, and
Mitsuba's film splatting every sample's 3 x C AOVs through the pixel filter. This script
renders the same estimator on the same samples as a wavefront, per pass:

1. one lane per camera sample, in Mitsuba's pixel and sample order and drawing the same
   random numbers as ``sample``: the primary ray, the loop over conditions making each
   light sample (``OLATIntegrator.light_sample``) and appending the ones that need a
   shadow ray to a compact list (``dr.scatter_inc``, one region and counter per
   (condition, block of lanes): no contended counter), the MIS BSDF sample and the filter
   weight splatted directly;
2. the list's shadow rays traced in one dense ``ray_test``, condition after condition,
   each unoccluded one splatted, its condition's 3 channels only, to the ``ceil(2 r)^2``
   pixels of its footprint where the filter can be non-zero, as 4-float packet
   scatter-adds (``dr.ReduceMode.Expand``) into a condition-planar buffer;
3. the film's R, G, B as the sum over conditions.

For each size it prints both renders' best-of-3 warm times (interleaved) and how the two
images rendered with the same seed compare: rendered in one pass they use the same
samples and differ by float rounding; a render whose list would exceed ``MAX_RAYS`` slots
is split into passes of whole samples per pixel, the passes after the first draw other
samples, and the line gives how far the image means differ. The last line is
``ratio_<res>x<spp>=<wavefront / one-kernel time>`` for every size.

The wavefront was not made the integrator's render: it wins at low sample counts and
loses at high ones (docs/light_stage.md has the numbers). With many samples per pixel the
one-kernel render's SIMD packets hold samples of one pixel (same normal, same bank
visibility, the film's conflicting writes pre-reduced within the packet), which the
wavefront's passes give up.

Usage::

    python benchmarks/olat_wavefront.py                      # 256x6, 512x13, 512x32
    python benchmarks/olat_wavefront.py --sizes 128x4,128x16 --reps 2   # what --quick runs
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

BLOCK = 1 << 14  # lanes per list region (a multiple of the SIMD width)
MAX_RAYS = 1 << 25  # list slots per pass (44 bytes each, of address space: touched as filled), at least one spp


def render(integ, scene: mi.Scene, sensor: mi.Sensor, seed: int, spp: int, develop: bool,
           evaluate: bool, max_rays: int = MAX_RAYS) -> mi.TensorXf:
    """The image of ``integ`` (a ``vhr_olat`` integrator) as :meth:`mi.Integrator.render`
    returns it: (height, width, 3 + [alpha] + 3 x C) with ``develop``."""
    film = sensor.film()
    sampler = sensor.sampler().clone()
    if spp:
        sampler.set_sample_count(int(spp))
    spp = int(sampler.sample_count())
    film.prepare(integ.aov_names())
    has_alpha = mi.has_flag(film.flags(), mi.FilmFlags.Alpha)
    first_aov = 5 if has_alpha else 4
    from vhr.plugins.olat_film import PacketFilm  # its splat is the integrator's own film

    acc = PacketFilm(film, first_aov, integ.n_conditions)
    n_px = acc.width * acc.height
    C = integ.n_conditions
    # whole samples per pixel per pass: a list slot for every light sample (at least one sample)
    per = max(1, min(spp, int(max_rays) // max(n_px * C, 1)))
    done, p = 0, 0
    while done < spp:
        k = min(per, spp - done)
        sampler.set_sample_count(k)  # the independent sampler's numbers do not depend on it
        sampler.set_samples_per_wavefront(k)
        sampler.seed(seed if p == 0 else _pass_seed(seed, p), n_px * k)
        _pass(integ, scene, sensor, sampler, acc, k, spp)
        done += k
        p += 1
    return acc.develop(film, develop, evaluate)


def _pass_seed(seed: int, p: int) -> int:
    """A seed for pass ``p`` > 0 of a render seeded ``seed`` (a 32-bit integer hash)."""
    h = (int(seed) * 0x9E3779B1 + p * 0x85EBCA77) & 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    return h ^ (h >> 12)


def _pass(integ, scene, sensor, sampler, acc, per: int, spp: int) -> int:
    """One pass of ``per`` samples per pixel into ``acc``; returns the shadow rays traced."""
    C = integ.n_conditions
    n = acc.width * acc.height * per
    lane = dr.arange(mi.UInt32, n)
    pix = lane // per
    pixel = mi.Point2u(pix % acc.width, pix // acc.width)
    pos = mi.Point2f(pixel) + sampler.next_2d()  # relative to the crop
    scale = mi.ScalarVector2f(1.0 / acc.width, 1.0 / acc.height)
    ray, _ = sensor.sample_ray_differential(sensor.shutter_open(), 0.0, pos * scale, mi.Point2f(0.5))
    ray.scale_differential(1.0 / math.sqrt(spp))
    si = scene.ray_intersect(ray)
    active = si.is_valid()
    bsdf = si.bsdf(ray)
    nbin, tab = integ.prepare(scene, si)

    # the list: a region of BLOCK slots per (condition, block of BLOCK lanes), each with its
    # own counter, so every light sample has a slot; one thread writes a block, and a
    # block's counters share no cache line with another block's (no contention)
    blocks = (n + BLOCK - 1) // BLOCK
    cpad = (C + 15) // 16 * 16
    counts = dr.zeros(mi.UInt32, blocks * cpad)
    blk = lane // BLOCK
    cap = C * blocks * BLOCK  # uninitialised: only the slots written are read (and touched)
    ro, rd, rt = dr.empty(mi.Point3f, cap), dr.empty(mi.Vector3f, cap), dr.empty(mi.Float, cap)
    rv, rl = dr.empty(mi.Color3f, cap), dr.empty(mi.UInt32, cap)

    def cond(c, sampler):
        return (c < C) & active  # camera rays that miss the subject: no iteration

    def body(c, sampler):
        sray, ok, val = integ.light_sample(scene, si, bsdf, sampler, c, nbin, tab, active)
        slot = (c * blocks + blk) * BLOCK + dr.scatter_inc(counts, blk * cpad + c, ok)
        dr.scatter(ro, sray.o, slot, ok)
        dr.scatter(rd, sray.d, slot, ok)
        dr.scatter(rt, sray.maxt, slot, ok)
        dr.scatter(rv, val, slot, ok)
        dr.scatter(rl, lane, slot, ok)
        return c + 1, sampler

    c, sampler = dr.while_loop(state=(mi.UInt32(0), sampler), cond=cond, body=body, labels=("c", "sampler"))
    if integ._use_mis():  # the BSDF-sampled direction, added to the condition whose LED it hits
        cb, hit, val_b = integ.bsdf_sample(scene, si, bsdf, sampler, nbin, tab, active)
        acc.splat_condition(pixel, pos, dr.select(hit, cb, 0), val_b, hit)
    acc.splat_base(pixel, pos, dr.select(active, 1.0, 0.0), mi.Bool(True))  # R, G, B: PacketFilm.tensor
    pos = mi.Point2f(pos)
    dr.eval(acc.base, acc.cond, counts, ro, rd, rt, rv, rl, pos, sampler)

    k = np.asarray(counts, dtype=np.int64).reshape(blocks, cpad)[:, :C].T.ravel()  # (C x blocks) regions
    total = int(k.sum())
    if total:
        # the listed slots, condition after condition, each in lane order (coherent packets)
        start = np.arange(C * blocks, dtype=np.int64) * BLOCK - np.concatenate([[0], np.cumsum(k)[:-1]])
        j = mi.UInt32((np.repeat(start, k) + np.arange(total, dtype=np.int64)).astype(np.uint32))
        sray = mi.Ray3f(dr.gather(mi.Point3f, ro, j), dr.gather(mi.Vector3f, rd, j), dr.gather(mi.Float, rt, j),
                        sensor.shutter_open(), mi.Color0f())
        seen = ~scene.ray_test(sray)
        s = dr.gather(mi.UInt32, rl, j)
        spix = s // per
        acc.splat_condition(mi.Point2u(spix % acc.width, spix // acc.width), dr.gather(mi.Point2f, pos, s),
                            j // (blocks * BLOCK), dr.gather(mi.Color3f, rv, j), seen)
        dr.eval(acc.cond)
    return total


def supported(sensor, spp: int) -> str | None:
    """None if :func:`render` applies to ``sensor``, else why not: where the integrator's own
    film applies (:func:`vhr.plugins.olat_film.supported`) and with the ``independent``
    sampler (the passes after the first draw other samples)."""
    from vhr.plugins.olat_film import supported as film_supported

    why = film_supported(sensor, spp)
    if why is None and not str(sensor.sampler()).startswith("IndependentSampler"):
        why = f"sampler {sensor.sampler().class_name()}"
    return why


def wavefront_integrator(integ, scene, dome):
    """A ``vhr_olat`` integrator like ``integ`` whose render is :func:`render`."""
    import olat_render as bench
    from vhr.plugins.olat_integrator import OLATIntegrator

    class Wavefront(OLATIntegrator):
        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            why = supported(sensor, int(spp) or int(sensor.sampler().sample_count()))
            if why is not None:
                raise RuntimeError(f"olat_wavefront: {why}")
            return render(self, scene, sensor, int(seed), int(spp), develop, evaluate)

    p = mi.Properties()
    p["emitter_ids"] = ",".join(map(str, integ._ids))
    p["bank_sizes"] = ",".join(map(str, integ._sizes))
    wf = Wavefront(p)
    bench.give_led_tables(wf, scene, dome)
    return wf


def timed_render(scene, integ, seed: int, spp: int):
    """(image, seconds) of one render, the image in numpy."""
    t = time.perf_counter()
    img = np.asarray(mi.render(scene, integrator=integ, seed=seed, spp=spp))
    return img, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="256x6,512x13,512x32",
                    help="comma-separated RESxSPP (default 256x6,512x13,512x32; 512x13 is olat_render.py's "
                         "equal-RMSE sample count at its default 32)")
    ap.add_argument("--rfilter", choices=("box", "gaussian", "tent"), default="gaussian",
                    help="pixel filter (default gaussian, vhr olat render's)")
    ap.add_argument("--reps", type=int, default=3, help="warm renders per method and size (best taken)")
    ap.add_argument("--mitsuba-film", action="store_true",
                    help="the one-kernel render through Mitsuba's film (own_film=false) instead of its own film")
    ap.add_argument("--quick", action="store_true", help="smoke run: --sizes 128x4,128x16 --reps 2")
    a = ap.parse_args(argv)
    if a.quick:
        a.sizes, a.reps = "128x4,128x16", 2
    sizes = []
    for tok in a.sizes.split(","):
        try:
            r, s = (int(x) for x in tok.lower().split("x"))
        except ValueError:
            print(f"error: --sizes must be RESxSPP items like 256x6, got {tok!r}", file=sys.stderr)
            return 2
        if r < 8 or s < 1:
            print(f"error: --sizes needs RES >= 8 and SPP >= 1, got {tok!r}", file=sys.stderr)
            return 2
        sizes.append((r, s))

    from vhr import backend

    backend.init()
    import olat_render as bench

    from vhr.io.results import provenance
    from vhr.render.validate import validation_camera
    from vhr.stage.presets import load_stage

    bench.RFILTER = a.rfilter
    dome = load_stage("ndt-931")
    parts, subj = bench.subject_parts("auto")
    print(f"# {provenance().machine}", flush=True)
    print(f"# variant={mi.variant()} threads={dr.thread_count()} subject={subj} dome={dome.name} "
          f"C={dome.n_conditions} filter={a.rfilter} one-kernel film={'Mitsuba' if a.mitsuba_film else 'own'}",
          flush=True)
    ratios = []
    for res, spp in sizes:
        cam = validation_camera(res)
        scene, integ = bench.one_pass_scene(parts, dome, cam, spp, 0)
        integ.own_film = not a.mitsuba_film
        wf = wavefront_integrator(integ, scene, dome)

        a_img, _ = timed_render(scene, integ, 5, spp)
        b_img, _ = timed_render(scene, wf, 5, spp)  # also compiles
        passes = -(-spp // max(1, MAX_RAYS // (res * res * dome.n_conditions)))
        if passes == 1:
            same = (f"one pass, the same samples: largest difference {float(np.abs(a_img - b_img).max()):.3g} "
                    f"(largest value {float(np.abs(a_img).max()):.3g})")
        else:  # the passes after the first draw other samples
            ma, mb = a_img[..., 3:].mean(axis=(0, 1)), b_img[..., 3:].mean(axis=(0, 1))
            same = (f"{passes} passes, other samples: image means differ by {float(np.abs(mb / ma - 1).max()):.2%} "
                    f"at most over the {len(ma)} channels")
        best = {"one-kernel": np.inf, "wavefront": np.inf}
        for r in range(a.reps):
            for name, ig in (("one-kernel", integ), ("wavefront", wf)):
                best[name] = min(best[name], timed_render(scene, ig, 10 + r, spp)[1])
        ratio = best["wavefront"] / best["one-kernel"]
        ratios.append((res, spp, ratio))
        print(f"{res} px {spp} spp: one-kernel {best['one-kernel']:.3f} s, wavefront {best['wavefront']:.3f} s "
              f"(best of {a.reps} warm) = {ratio:.3f}; {same}", flush=True)
        del wf, integ, scene
    print(" ".join(f"ratio_{r}x{s}={q:.3f}" for r, s, q in ratios))
    return 0


if __name__ == "__main__":
    sys.exit(main())
