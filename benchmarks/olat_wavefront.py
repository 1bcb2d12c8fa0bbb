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


class _Film:
    """Accumulation buffers over the padded crop, and the filter's splat.

    Both buffers hold 4 floats per pixel, written as one packet scatter-add
    (``dr.ReduceMode.Expand``: per-thread copies, no atomics; Dr.Jit bundles the 4
    contiguous floats into one vector update): the base, (rows, cols, 4) = ([A], W, 0,
    0), and the conditions', condition-planar (C, rows, cols, 4) = (R, G, B, 0), so one
    light sample adds 3 channels to the pixels of its footprint, not 3 x C + 4.
    :meth:`tensor` interleaves them as Mitsuba's block holds them."""

    EXPAND_BYTES = 4 << 30  # above this (buffers x threads), atomic scatter-adds instead

    def __init__(self, film: mi.Film, n_base: int, n_conditions: int):
        self.rf = film.rfilter()
        self.box = self.rf.is_box_filter()
        self.foot = 1 if self.box else int(math.ceil(2.0 * self.rf.radius()))  # pixels per axis
        self.pad = self.foot
        size = film.crop_size()
        self.width, self.height = int(size[0]), int(size[1])
        self.wb, self.hb = self.width + 2 * self.pad, self.height + 2 * self.pad
        self.n_base, self.n_conditions = n_base, n_conditions
        cells = self.wb * self.hb
        self.base = dr.zeros(mi.Float, cells * 4)
        self.cond = dr.zeros(mi.Float, cells * 4 * n_conditions)
        threads = max(1, dr.thread_count())
        self.mode = dr.ReduceMode.Expand if cells * 16 * (n_conditions + 1) * threads <= self.EXPAND_BYTES \
            else dr.ReduceMode.Auto

    def _splat(self, buf, plane, pixel: mi.Point2u, pos: mi.Point2f, value: mi.Vector4f, active) -> mi.Float:
        """``buf`` plus ``value`` times the filter weight of sample position ``pos``
        (relative to the crop) at every pixel of its footprint in ``plane``; ``pixel`` is
        the sample's own pixel (the box filter's footprint)."""
        cells = self.wb * self.hb
        if self.box:
            cell = plane * cells + mi.UInt32(pixel.y + self.pad) * self.wb + mi.UInt32(pixel.x + self.pad)
            dr.scatter_add(buf, value, cell, active, mode=self.mode)
            return buf
        r = self.rf.radius()
        q0 = mi.Vector2i(dr.floor(pos - (0.5 + r))) + 1  # first pixel whose centre is within r
        rel = mi.Vector2f(q0) + 0.5 - pos
        wx = [self.rf.eval(rel.x + i) for i in range(self.foot)]
        wy = [self.rf.eval(rel.y + j) for j in range(self.foot)]
        cell0 = plane * cells + mi.UInt32(q0.y + self.pad) * self.wb + mi.UInt32(q0.x + self.pad)
        for j in range(self.foot):
            for i in range(self.foot):
                dr.scatter_add(buf, value * (wy[j] * wx[i]), cell0 + (j * self.wb + i), active, mode=self.mode)
        return buf

    def splat_base(self, pixel, pos, alpha, active) -> None:
        """One sample's filter weight (W) and alpha."""
        self._splat(self.base, mi.UInt32(0), pixel, pos, mi.Vector4f(alpha, 1.0, 0.0, 0.0), active)

    def splat_condition(self, pixel, pos, c, rgb: mi.Color3f, active) -> None:
        """Condition ``c``'s three channels of one light sample."""
        self._splat(self.cond, mi.UInt32(c), pixel, pos, mi.Vector4f(rgb.x, rgb.y, rgb.z, 0.0), active)

    def tensor(self) -> mi.TensorXf:
        """(height, width, n_base + 3 C) as Mitsuba's block holds the crop: R, G, B the sum
        over the conditions (``sample``'s spectrum), [A], W, then each condition's R, G, B."""
        p, nb, C = self.pad, self.n_base, self.n_conditions
        nch = nb + 3 * C
        cells = self.wb * self.hb
        idx = dr.arange(mi.UInt32, self.width * self.height * nch)
        px = idx // nch
        ch = idx - px * nch
        row = px // self.width
        cell = (row + p) * self.wb + (px - row * self.width) + p
        is_base = ch < nb
        c = (ch - nb) // 3
        base_slot = dr.select(ch == nb - 1, 1, 0)  # W in slot 1, A (when nb == 5) in slot 0
        out = dr.select(is_base & (ch >= 3), dr.gather(mi.Float, self.base, cell * 4 + base_slot, is_base & (ch >= 3)),
                        dr.gather(mi.Float, self.cond, (c * cells + cell) * 4 + (ch - nb - 3 * c), ~is_base))
        q = dr.arange(mi.UInt32, self.width * self.height)
        qr = q // self.width
        qc = (qr + p) * self.wb + (q - qr * self.width) + p
        s = mi.Vector4f(0.0)
        for cc in range(C):
            s += dr.gather(mi.Vector4f, self.cond, cc * cells + qc)
        for k in range(3):
            dr.scatter(out, s[k], q * nch + k)
        return mi.TensorXf(out, (self.height, self.width, nch))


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
    acc = _Film(film, first_aov, integ.n_conditions)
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
    block = mi.ImageBlock(acc.tensor(), offset=mi.ScalarPoint2i(film.crop_offset()),
                          rfilter=film.rfilter(), border=False)
    film.put_block(block)
    if not develop:
        film.schedule_storage()
        return mi.TensorXf()
    img = film.develop()
    if evaluate:
        dr.eval(img)
    return img


def _pass_seed(seed: int, p: int) -> int:
    """A seed for pass ``p`` > 0 of a render seeded ``seed`` (a 32-bit integer hash)."""
    h = (int(seed) * 0x9E3779B1 + p * 0x85EBCA77) & 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    return h ^ (h >> 12)


def _pass(integ, scene, sensor, sampler, acc: _Film, per: int, spp: int) -> int:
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
    acc.splat_base(pixel, pos, dr.select(active, 1.0, 0.0), mi.Bool(True))  # R, G, B: _Film.tensor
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


def supported(sensor) -> str | None:
    """None if :func:`render` applies to ``sensor``, else why not."""
    film = sensor.film()
    if not mi.is_rgb or mi.is_polarized:
        return f"variant {mi.variant()} (RGB only)"
    if sensor.class_name() not in ("PerspectiveCamera", "OrthographicCamera"):
        return f"sensor {sensor.class_name()} (its ray weight may differ from 1)"
    if film.class_name() != "HDRFilm" or film.sample_border() or sensor.shutter_open_time() > 0.0:
        return "film or shutter"
    if sensor.needs_aperture_sample() or not str(sensor.sampler()).startswith("IndependentSampler"):
        return "aperture or sampler"
    return None


def wavefront_integrator(integ, scene, dome):
    """A ``vhr_olat`` integrator like ``integ`` whose render is :func:`render`."""
    from vhr.plugins.olat_integrator import OLATIntegrator

    from vhr.render.olat import set_led_tables

    class Wavefront(OLATIntegrator):
        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            why = supported(sensor)
            if why is not None:
                raise RuntimeError(f"olat_wavefront: {why}")
            return render(self, scene, sensor, int(seed), int(spp), develop, evaluate)

    p = mi.Properties()
    p["emitter_ids"] = ",".join(map(str, integ._ids))
    p["bank_sizes"] = ",".join(map(str, integ._sizes))
    wf = Wavefront(p)
    w = np.zeros((dome.n_leds, 3))
    for b in dome.banks:
        w[b] = 1.0
    set_led_tables(wf, scene, dome, [led for b in dome.banks for led in b], w)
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
