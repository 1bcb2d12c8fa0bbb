"""``vhr_olat``: every lighting condition of a dome in one rendering pass.

Seed 5.2.1 records a reflectance field as one image per lighting condition (bank of
LEDs). Rendering each condition as its own Mitsuba scene re-traces the camera rays and
rebuilds the scene C times. This integrator traces each camera ray once and, inside a
``dr.while_loop`` over conditions (a symbolic loop, so the kernel's size does not grow
with C), does next-event estimation to one LED of each condition's bank, writing the
result into a Dr.Jit local-memory array (``dr.alloc_local``) that is read out as one
RGB AOV group per condition.

Estimator, per camera sample and condition c with bank B_c of |B_c| LEDs:
pick an LED j uniformly in B_c, sample a point on it with the emitter's own
``sample_direction`` (weight = L_e / pdf), test visibility, and add
``|B_c| * weight * f(wi, wo) cos``. It is unbiased for the image under bank c with
all its LEDs on, like Mitsuba's ``direct`` integrator with emitter sampling only.
LEDs are not visible to the camera (the subject is rendered, not the dome).

Parameters
----------
.. list-table::
   * - emitter_ids
     - |string| — comma-separated indices into ``scene.emitters()`` of every LED used,
       bank after bank.
   * - bank_sizes
     - |string| — comma-separated number of LEDs in each condition's bank.
   * - hide_emitters
     - |bool| — ignored (always hidden), accepted for symmetry with ``direct``.

AOVs ``c<index>.R/G/B`` per condition; the main image is the sum over conditions.

Example::

    mi.load_dict({"type": "vhr_olat", "emitter_ids": "0,1,2,3", "bank_sizes": "2,2"})
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


class OLATIntegrator(mi.SamplingIntegrator):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        ids = [int(s) for s in str(props.get("emitter_ids", "")).split(",") if s.strip()]
        sizes = [int(s) for s in str(props.get("bank_sizes", "")).split(",") if s.strip()]
        if not sizes or sum(sizes) != len(ids) or min(sizes) < 1:
            raise ValueError("vhr_olat: 'bank_sizes' must be positive and sum to the number of "
                             f"'emitter_ids' ({len(ids)}), got {sizes[:8]}...")
        offsets = [0]
        for s in sizes[:-1]:
            offsets.append(offsets[-1] + s)
        self.n_conditions = len(sizes)
        self.emitter_ids = mi.UInt32(ids)
        self.bank_sizes = mi.UInt32(sizes)
        self.bank_offsets = mi.UInt32(offsets)
        self._names = [f"c{c:03d}.{ch}" for c in range(self.n_conditions) for ch in "RGB"]

    def aov_names(self):
        return self._names

    def to_string(self):
        return f"OLATIntegrator[conditions={self.n_conditions}]"

    def sample(self, scene: mi.Scene, sampler: mi.Sampler, ray: mi.RayDifferential3f,
               medium=None, active=True):
        n = self.n_conditions
        si = scene.ray_intersect(ray, active)
        active = mi.Bool(active) & si.is_valid()
        bsdf = si.bsdf(ray)
        ctx = mi.BSDFContext()
        emitters = scene.emitters_dr()

        out = dr.alloc_local(mi.Color3f, n, mi.Color3f(0.0))
        c = mi.UInt32(0)
        total = mi.Color3f(0.0)

        def cond(c, sampler, out, total):
            return c < n

        def body(c, sampler, out, total):
            size = dr.gather(mi.UInt32, self.bank_sizes, c)
            offset = dr.gather(mi.UInt32, self.bank_offsets, c)
            pick = dr.minimum(mi.UInt32(sampler.next_1d(active) * mi.Float(size)), size - 1)
            eid = dr.gather(mi.UInt32, self.emitter_ids, offset + pick)
            emitter = dr.gather(mi.EmitterPtr, emitters, eid, active)
            ds, weight = emitter.sample_direction(si, sampler.next_2d(active), active)
            ok = active & (ds.pdf > 0.0)
            ok &= ~scene.ray_test(si.spawn_ray_to(ds.p), ok)
            wo = si.to_local(ds.d)
            f = bsdf.eval(ctx, si, wo, ok)
            val = dr.select(ok, mi.Color3f(weight * f) * mi.Float(size), mi.Color3f(0.0))
            out[c] = val
            total += val
            c += 1
            return c, sampler, out, total

        c, sampler, out, total = dr.while_loop(
            state=(c, sampler, out, total), cond=cond, body=body, labels=("c", "sampler", "out", "total"))

        aovs = []
        for k in range(n):
            v = out[k]
            aovs.extend([v.x, v.y, v.z])
        return mi.Spectrum(total), active, aovs


def register() -> None:
    """Register ``vhr_olat`` for the current variant."""
    mi.register_integrator("vhr_olat", lambda props: OLATIntegrator(props))
