"""``vhr_olat``'s own film: each non-zero light sample splatted by itself, 4 floats a packet.

Through Mitsuba's film, every camera sample of the one-pass integrator writes its
3 x C + 4 channels (zeros included: about six light samples in seven are zero on the
default subject) to every pixel of the pixel filter's footprint (5 x 5 for the default
Gaussian, with atomic adds). Here (:func:`render`, which ``OLATIntegrator.render`` calls)
the same kernel, with the same samples (Mitsuba's pixel and sample order, the sampler
seeded as Mitsuba's render seeds it), adds each visible light sample, inside the loop
over conditions, to its condition's 3 channels of the ``ceil(2 r)^2`` pixels where a
filter of radius r can be non-zero (4 x 4 for the Gaussian), as 4-float packet
scatter-adds without atomics; the MIS sample likewise; the filter weight (W) and alpha
once per sample; and the film's R, G, B at the end as the sum over conditions (what
``sample`` returns as its spectrum; the ray weight of a perspective or orthographic
camera is 1). The filter is evaluated exactly, as Mitsuba's film does from 4 spp on (below
that Mitsuba reads a discretized table), so the image equals Mitsuba's film's to float
rounding (tests/test_olat_film.py). :func:`supported` says when it applies; otherwise the
integrator renders through Mitsuba's film.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi


def supported(sensor: mi.Sensor, spp: int) -> str | None:
    """None if :func:`render` applies to ``sensor`` at ``spp``, else why not."""
    film = sensor.film()
    if not mi.is_rgb or mi.is_polarized:
        return f"variant {mi.variant()} (RGB only)"
    if sensor.class_name() not in ("PerspectiveCamera", "OrthographicCamera"):
        return f"sensor {sensor.class_name()} (its ray weight may differ from 1)"
    if film.class_name() != "HDRFilm" or mi.has_flag(film.flags(), mi.FilmFlags.Special):
        return f"film {film.class_name()}"
    if film.sample_border():
        return "a film with sample_border"
    if sensor.shutter_open_time() > 0.0:
        return "a sensor with motion blur"
    if sensor.needs_aperture_sample():
        return "a sensor with an aperture"
    size = film.crop_size()
    if int(size[0]) * int(size[1]) * max(int(spp), 1) >= 2**32:
        return "more than 2^32 samples (Mitsuba renders those in passes)"
    return None


class PacketFilm:
    """Accumulation buffers over the padded crop, and the filter's splat.

    Both buffers hold 4 floats per pixel, written as one packet scatter-add
    (``dr.ReduceMode.Expand``: per-thread copies, no atomics; Dr.Jit bundles 4
    contiguous floats into one vector update): the base, (rows, cols, 4) = (A, W, 0, 0),
    and the conditions', condition-planar (C, rows, cols, 4) = (R, G, B, 0), so a light
    sample adds 3 channels to the pixels of its footprint (not 3 x C + 4), and only where
    it is non-zero. :meth:`tensor` interleaves them as Mitsuba's block holds them."""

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

    def _splat(self, buf, plane, pixel: mi.Point2u, pos: mi.Point2f, value: mi.Vector4f, active) -> None:
        """Add to ``buf`` ``value`` times the filter weight of sample position ``pos``
        (relative to the crop) at every pixel of its footprint in ``plane``; ``pixel`` is
        the sample's own pixel (the box filter's footprint)."""
        cells = self.wb * self.hb
        if self.box:
            cell = plane * cells + mi.UInt32(pixel.y + self.pad) * self.wb + mi.UInt32(pixel.x + self.pad)
            dr.scatter_add(buf, value, cell, active, mode=self.mode)
            return
        r = self.rf.radius()
        q0 = mi.Vector2i(dr.floor(pos - (0.5 + r))) + 1  # first pixel whose centre is within r
        rel = mi.Vector2f(q0) + 0.5 - pos
        wx = [self.rf.eval(rel.x + i) for i in range(self.foot)]
        wy = [self.rf.eval(rel.y + j) for j in range(self.foot)]
        cell0 = plane * cells + mi.UInt32(q0.y + self.pad) * self.wb + mi.UInt32(q0.x + self.pad)
        for j in range(self.foot):
            for i in range(self.foot):
                dr.scatter_add(buf, value * (wy[j] * wx[i]), cell0 + (j * self.wb + i), active, mode=self.mode)

    def splat_base(self, pixel, pos, alpha, active) -> None:
        """One sample's filter weight (W) and alpha."""
        self._splat(self.base, mi.UInt32(0), pixel, pos, mi.Vector4f(alpha, 1.0, 0.0, 0.0), active)

    def splat_condition(self, pixel, pos, c, rgb: mi.Color3f, active) -> None:
        """Condition ``c``'s three channels of one light sample."""
        self._splat(self.cond, mi.UInt32(c), pixel, pos, mi.Vector4f(rgb.x, rgb.y, rgb.z, 0.0), active)

    def develop(self, film: mi.Film, develop: bool, evaluate: bool) -> mi.TensorXf:
        """Put the accumulated block into ``film`` and, with ``develop``, return its image
        (an empty tensor otherwise), as :meth:`mi.Integrator.render` does."""
        film.put_block(mi.ImageBlock(self.tensor(), offset=mi.ScalarPoint2i(film.crop_offset()),
                                     rfilter=film.rfilter(), border=False))
        if not develop:
            film.schedule_storage()
            if evaluate:
                dr.eval()
            return mi.TensorXf()
        img = film.develop()
        if evaluate:
            dr.eval(img)
        return img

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
           evaluate: bool) -> mi.TensorXf:
    """The image of ``integ`` (a ``vhr_olat`` integrator) as :meth:`mi.Integrator.render`
    returns it: with ``develop``, (height, width, 3 + [alpha] + 3 C)."""
    film = sensor.film()
    sampler = sensor.sampler().clone()
    if spp:
        sampler.set_sample_count(int(spp))
    spp = int(sampler.sample_count())
    sampler.set_samples_per_wavefront(spp)
    film.prepare(integ.aov_names())
    acc = PacketFilm(film, 5 if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else 4, integ.n_conditions)
    n = acc.width * acc.height * spp
    sampler.seed(seed, n)
    pix = dr.arange(mi.UInt32, n) // spp
    pixel = mi.Point2u(pix % acc.width, pix // acc.width)
    pos = mi.Point2f(pixel) + sampler.next_2d()  # relative to the crop
    ray, _ = sensor.sample_ray_differential(sensor.shutter_open(), 0.0,
                                            pos * mi.ScalarVector2f(1.0 / acc.width, 1.0 / acc.height),
                                            mi.Point2f(0.5))
    ray.scale_differential(1.0 / math.sqrt(spp))
    C = integ.n_conditions
    si = scene.ray_intersect(ray)
    active = si.is_valid()
    bsdf = si.bsdf(ray)
    nbin, tab = integ.prepare(scene, si)

    def cond(c, sampler):
        return (c < C) & active  # camera rays that miss the subject: no iteration

    def body(c, sampler):
        ok, val = integ.visible_light_sample(scene, si, bsdf, sampler, c, nbin, tab, active)
        acc.splat_condition(pixel, pos, c, val, ok)
        return c + 1, sampler

    c, sampler = dr.while_loop(state=(mi.UInt32(0), sampler), cond=cond, body=body, labels=("c", "sampler"))
    if integ._use_mis():  # the BSDF-sampled direction, added to the condition whose LED it hits
        cb, hit, val_b = integ.bsdf_sample(scene, si, bsdf, sampler, nbin, tab, active)
        acc.splat_condition(pixel, pos, dr.select(hit, cb, 0), val_b, hit)
    acc.splat_base(pixel, pos, dr.select(active, 1.0, 0.0), mi.Bool(True))
    dr.schedule(acc.base, acc.cond)
    return acc.develop(film, develop, evaluate)
