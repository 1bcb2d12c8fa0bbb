"""``vhr_olat``: every lighting condition of a dome in one rendering pass.

Seed 5.2.1 records a reflectance field as one image per lighting condition (bank of
LEDs). Rendering each condition as its own Mitsuba scene re-traces the camera rays and
rebuilds the scene C times. This integrator traces each camera ray once and, inside a
``dr.while_loop`` over conditions (a symbolic loop, so the kernel's size does not grow
with C), does next-event estimation to one LED of each condition's bank, writing the
result into a Dr.Jit local-memory array (``dr.alloc_local``) that is read out as one
RGB AOV group per condition.

Estimator, per camera sample and condition c with bank B_c of |B_c| LEDs: pick an LED
j in B_c with probability p_j, sample a point on it with the emitter's own
``sample_direction`` (weight = L_e / pdf), evaluate the BSDF, and add
``weight * f(wi, wo) cos / p_j`` if the point is visible. With ``mis`` (default), one
BSDF-sampled ray per camera sample is shared by all conditions: if it hits an LED, its
light goes to that LED's condition, and both strategies get balance-heuristic weights
(light strategy pdf = p_j x the disk's solid-angle pdf), as in Mitsuba's ``direct``.
It is unbiased for the image under bank c with all its LEDs on whenever p_j > 0 for
every LED that can contribute; here p_j > 0 for every LED.

- ``led_sampling="cosine"`` (default): p_j is tabulated per condition and per bin of
  the surface normal (an octahedral map of ``normal_bins`` x ``normal_bins`` bins of the
  shading normal, flipped to the side the camera sees): proportional to the LED's
  solid angle from the subject's centre times the largest cosine to any normal of the
  bin (plus a margin for the subject's extent and the LED's size), mixed with a
  ``defensive`` fraction of the uniform choice, so that every LED keeps p_j >= defensive
  / |B_c| (bounded weights, unbiased for any BSDF, normal-mapped ones included). LEDs
  below the horizon are then rarely picked, and the bank's light is sampled by its
  cosine.
- ``led_sampling="uniform"``: p_j = 1 / |B_c| (the estimator of Mitsuba's ``direct``
  when the bank's LEDs are the scene's emitters).

Shadow rays are traced only where they can matter: the BSDF is evaluated first and the
visibility test is made only where ``weight * f`` is non-zero, i.e. not for LEDs the
BSDF zeroes (below the horizon of the shading frame, or of the normal map's perturbed
frame, exactly as the BSDF decides), nor for zero-radiance LEDs or conditions.
LEDs are not visible to the camera (the subject is rendered, not the dome).

Parameters
----------
.. list-table::
   * - emitter_ids
     - |string| — comma-separated indices into ``scene.emitters()`` of every LED used,
       bank after bank.
   * - bank_sizes
     - |string| — comma-separated number of LEDs in each condition's bank.
   * - led_sampling
     - |string| — ``"cosine"`` (default) or ``"uniform"``: how the LED within a bank is
       picked (both unbiased).
   * - normal_bins
     - |int| — bins per side of the octahedral normal map of the ``cosine`` tables
       (default 32; 41 conditions of 23 LEDs: 5.4 MB).
   * - defensive
     - |float| — fraction of uniform choice mixed into the ``cosine`` tables, in (0, 1]
       (default 0.1).
   * - mis
     - |bool| — one shared BSDF-sampled ray per camera sample, combined with the light
       samples by multiple importance sampling (default true; off when an emitter is
       listed in two banks).
   * - hide_emitters
     - |bool| — ignored (always hidden), accepted for symmetry with ``direct``.

AOVs ``c<index>.R/G/B`` per condition; the main image is the sum over conditions.

Example::

    mi.load_dict({"type": "vhr_olat", "emitter_ids": "0,1,2,3", "bank_sizes": "2,2"})
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

_SAMPLINGS = ("cosine", "uniform")


def _octahedral_normals(m: int, k: int) -> np.ndarray:
    """(m * m, k * k, 3) unit normals on a k x k grid (edges included) over each of the
    m x m bins of the octahedral map (bin b = row * m + col, u along columns)."""
    t = np.linspace(0.0, 1.0, k)
    uu, vv = np.meshgrid(t, t)  # within-bin offsets
    cols, rows = np.meshgrid(np.arange(m), np.arange(m))
    u = (cols.reshape(-1, 1) + uu.reshape(1, -1)) / m  # (m*m, k*k)
    v = (rows.reshape(-1, 1) + vv.reshape(1, -1)) / m
    x, y = 2.0 * u - 1.0, 2.0 * v - 1.0
    z = 1.0 - np.abs(x) - np.abs(y)
    neg = z < 0
    x2 = np.where(neg, (1.0 - np.abs(y)) * np.sign(x), x)
    y2 = np.where(neg, (1.0 - np.abs(x)) * np.sign(y), y)
    n = np.stack([x2, y2, z], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _octahedral_bin(n: mi.Vector3f, m: int) -> mi.UInt32:
    """Bin index (row * m + col) of unit vectors ``n`` in the m x m octahedral map."""
    s = dr.abs(n.x) + dr.abs(n.y) + dr.abs(n.z)
    s = dr.select(s > 0, s, 1.0)
    x, y = n.x / s, n.y / s
    neg = n.z < 0
    x2 = dr.select(neg, (1.0 - dr.abs(y)) * dr.mulsign(1.0, x), x)
    y2 = dr.select(neg, (1.0 - dr.abs(x)) * dr.mulsign(1.0, y), y)
    col = dr.clip(mi.Int32(dr.floor((x2 * 0.5 + 0.5) * m)), 0, m - 1)
    row = dr.clip(mi.Int32(dr.floor((y2 * 0.5 + 0.5) * m)), 0, m - 1)
    return mi.UInt32(row * m + col)


class OLATIntegrator(mi.SamplingIntegrator):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        ids = [int(s) for s in str(props.get("emitter_ids", "")).split(",") if s.strip()]
        sizes = [int(s) for s in str(props.get("bank_sizes", "")).split(",") if s.strip()]
        if not sizes or sum(sizes) != len(ids) or min(sizes) < 1:
            raise ValueError("vhr_olat: 'bank_sizes' must be positive and sum to the number of "
                             f"'emitter_ids' ({len(ids)}), got {sizes[:8]}...")
        self.led_sampling = str(props.get("led_sampling", "cosine"))
        if self.led_sampling not in _SAMPLINGS:
            raise ValueError(f"vhr_olat: 'led_sampling' must be one of {_SAMPLINGS}, got {self.led_sampling!r}")
        self.normal_bins = int(props.get("normal_bins", 32))
        if not 1 <= self.normal_bins <= 256:
            raise ValueError(f"vhr_olat: 'normal_bins' must be in [1, 256], got {self.normal_bins}")
        self.mis = bool(props.get("mis", True))
        self.defensive = float(props.get("defensive", 0.1))
        if not 0.0 < self.defensive <= 1.0:
            raise ValueError(f"vhr_olat: 'defensive' must be in (0, 1], got {self.defensive}")
        offsets = [0]
        for s in sizes[:-1]:
            offsets.append(offsets[-1] + s)
        self.n_conditions = len(sizes)
        self._ids = np.asarray(ids, dtype=np.int64)
        self._sizes = np.asarray(sizes, dtype=np.int64)
        self._offsets = np.asarray(offsets, dtype=np.int64)
        self.emitter_ids = mi.UInt32(ids)
        self.bank_sizes = mi.UInt32(sizes)
        self.bank_offsets = mi.UInt32(offsets)
        # padded bank width of the CDF tables: a power of two for a branch-free search
        self._width = 1 << int(np.ceil(np.log2(max(sizes))))
        self._unique = len(set(ids)) == len(ids)
        self._names = [f"c{c:03d}.{ch}" for c in range(self.n_conditions) for ch in "RGB"]

    def aov_names(self):
        return self._names

    def to_string(self):
        return f"OLATIntegrator[conditions={self.n_conditions}, led_sampling={self.led_sampling}]"

    # -- LED selection tables ----------------------------------------------------------
    def _uses_table(self) -> bool:
        return self.led_sampling == "cosine" and self._width > 1

    def led_pmf_table(self, scene: mi.Scene) -> np.ndarray:
        """(C, normal_bins**2, width) float64 selection probabilities of the ``cosine``
        sampler for ``scene`` (rows sum to 1 over each bank's LEDs, zero padding beyond).
        Built once per render (when :meth:`sample` is traced); no scene is kept."""
        return self._build_pmf(scene)

    def _cdf(self, scene: mi.Scene) -> mi.Float:
        pmf = self.led_pmf_table(scene)
        cdf = np.cumsum(pmf, axis=-1)
        for c, s in enumerate(self._sizes):  # exactly 1 at (and after) each bank's last LED
            cdf[c, :, s - 1:] = 1.0
        return mi.Float(cdf.astype(np.float32).ravel())

    def _build_pmf(self, scene: mi.Scene) -> np.ndarray:
        m, w = self.normal_bins, self._width
        C = self.n_conditions
        n_led = len(self._ids)
        # every LED at once (one kernel): centre, normal and area of its shape, its weight
        em = dr.gather(mi.EmitterPtr, scene.emitters_dr(), mi.UInt32(self._ids))
        has_shape = np.asarray(dr.reinterpret_array(mi.UInt32, em.get_shape())) != 0
        ps, _ = em.sample_position(0.0, mi.Point2f(0.5, 0.5), mi.Bool(True))
        pos = np.asarray(ps.p, dtype=np.float64).reshape(3, n_led).T
        nrm = np.asarray(ps.n, dtype=np.float64).reshape(3, n_led).T
        pdf = np.asarray(ps.pdf, dtype=np.float64).reshape(n_led)
        power = np.asarray(em.sampling_weight(), dtype=np.float64).reshape(n_led)
        has_shape &= np.isfinite(pos).all(1) & np.isfinite(nrm).all(1) & (pdf > 0) & np.isfinite(pdf)
        area = np.where(has_shape, 1.0 / np.where(pdf > 0, pdf, 1.0), 0.0)
        # the subject: every non-emitter shape
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for sh in scene.shapes():
            if sh.is_emitter():
                continue
            bb = sh.bbox()
            lo = np.minimum(lo, np.asarray(bb.min, dtype=np.float64).reshape(3))
            hi = np.maximum(hi, np.asarray(bb.max, dtype=np.float64).reshape(3))
        if not np.isfinite(lo).all():
            lo = hi = np.zeros(3)
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        d = pos - centre
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        u = d / dist[:, None]
        solid = area * np.abs((nrm * u).sum(1)) / dist**2 * np.maximum(power, 0.0)
        # margin: directions from any point of the subject to any point of the LED
        margin = np.arcsin(np.clip(radius / dist, 0.0, 1.0)) + np.arcsin(np.clip(np.sqrt(area / np.pi) / dist, 0.0, 1.0))
        normals = _octahedral_normals(m, 3)  # (m*m, 9, 3): corners, edge midpoints, centre
        cmax_all = (normals.reshape(-1, 3) @ u.T).reshape(m * m, 9, n_led).max(axis=1)  # (m*m, LEDs)
        cmax_all = np.minimum(cmax_all + np.sin(np.minimum(margin, np.pi / 2))[None, :], 1.0)
        pmf = np.zeros((C, m * m, w))
        for c in range(C):
            s, o = int(self._sizes[c]), int(self._offsets[c])
            sl = slice(o, o + s)
            uniform = np.full(s, 1.0 / s)
            if not has_shape[sl].all():
                pmf[c, :, :s] = uniform
                continue
            wt = solid[sl][None, :] * np.maximum(cmax_all[:, sl], 0.0)
            tot = wt.sum(1, keepdims=True)
            p = np.where(tot > 0, wt / np.where(tot > 0, tot, 1.0), uniform[None, :])
            pmf[c, :, :s] = (1.0 - self.defensive) * p + self.defensive * uniform[None, :]
        return pmf

    # -- one light sample per condition ------------------------------------------------
    def _pick(self, c, u, nbin, cdf, active):
        """LED slot within bank c for uniform ``u`` and its probability."""
        size = dr.gather(mi.UInt32, self.bank_sizes, c, active)
        if not self._uses_table():
            pick = dr.minimum(mi.UInt32(u * mi.Float(size)), size - 1)
            return pick, size, dr.rcp(mi.Float(size))
        w = self._width
        base = (c * self.normal_bins * self.normal_bins + nbin) * w
        idx = mi.UInt32(0)
        step = w // 2
        while step >= 1:  # smallest idx with cdf[idx] > u (cdf of the last LED is exactly 1)
            go = dr.gather(mi.Float, cdf, base + idx + step - 1, active) <= u
            idx = dr.select(go, idx + step, idx)
            step //= 2
        idx = dr.minimum(idx, size - 1)
        hi = dr.gather(mi.Float, cdf, base + idx, active)
        lo = dr.gather(mi.Float, cdf, base + idx - 1, active & (idx > 0))
        return idx, size, hi - lo

    def _pmf(self, c, slot, size, nbin, cdf, active):
        """Probability that :meth:`_pick` picks ``slot`` of bank ``c``."""
        if not self._uses_table():
            return dr.rcp(mi.Float(size))
        base = (c * self.normal_bins * self.normal_bins + nbin) * self._width
        hi = dr.gather(mi.Float, cdf, base + slot, active)
        lo = dr.gather(mi.Float, cdf, base + slot - 1, active & (slot > 0))
        return hi - lo

    def _use_mis(self) -> bool:
        return self.mis and self._unique

    def _emitter_maps(self, scene: mi.Scene):
        """(condition, slot) of each emitter, indexed by its registry id (0xFFFFFFFF: none)."""
        reg = np.asarray(dr.reinterpret_array(mi.UInt32, scene.emitters_dr()), dtype=np.int64)
        cond = np.full(int(reg.max(initial=0)) + 1, 0xFFFFFFFF, dtype=np.uint32)
        slot = np.zeros_like(cond)
        for c in range(self.n_conditions):
            o, n = int(self._offsets[c]), int(self._sizes[c])
            cond[reg[self._ids[o:o + n]]] = c
            slot[reg[self._ids[o:o + n]]] = np.arange(n, dtype=np.uint32)
        return mi.UInt32(cond), mi.UInt32(slot)

    def bsdf_sample(self, scene, si, bsdf, sampler, nbin, cdf, active):
        """The BSDF-sampled half of the MIS estimator, shared by all conditions:
        (condition hit, mask, contribution). Traces one ray per camera sample."""
        ctx = mi.BSDFContext()
        bs, bw = bsdf.sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
        ok = active & (bs.pdf > 0.0) & dr.any(mi.Color3f(bw) != 0.0)
        si_b = scene.ray_intersect(si.spawn_ray(si.to_world(bs.wo)), ok)
        em = si_b.emitter(scene, ok)
        ok &= si_b.is_valid() & (dr.reinterpret_array(mi.UInt32, em) != 0)
        cond_of, slot_of = self._emitter_maps(scene)
        reg = dr.reinterpret_array(mi.UInt32, em)
        cb = dr.gather(mi.UInt32, cond_of, reg, ok)
        ok &= cb != 0xFFFFFFFF
        slot = dr.gather(mi.UInt32, slot_of, reg, ok)
        size = dr.gather(mi.UInt32, self.bank_sizes, cb, ok)
        ds = mi.DirectionSample3f(scene, si_b, si)
        p_l = self._pmf(cb, slot, size, nbin, cdf, ok) * em.pdf_direction(si, ds, ok)
        delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        w = dr.select(delta, 1.0, bs.pdf / (bs.pdf + p_l))
        le = em.eval(si_b, ok)
        val = dr.select(ok, mi.Color3f(bw * le) * w, mi.Color3f(0.0))
        ok &= dr.any(val != 0.0)
        return cb, ok, val

    def light_sample(self, scene: mi.Scene, si: mi.SurfaceInteraction3f, bsdf, sampler: mi.Sampler, c,
                     nbin, cdf, active):
        """(shadow ray, trace mask, contribution if visible) of condition ``c``: the shadow
        ray is needed only where the mask is set (non-zero BSDF x emitted light)."""
        offset = dr.gather(mi.UInt32, self.bank_offsets, c, active)
        pick, size, p = self._pick(c, sampler.next_1d(active), nbin, cdf, active)
        eid = dr.gather(mi.UInt32, self.emitter_ids, offset + pick, active)
        emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), eid, active)
        ds, weight = emitter.sample_direction(si, sampler.next_2d(active), active)
        ok = active & (ds.pdf > 0.0) & (p > 0.0)
        wo = si.to_local(ds.d)
        if self._use_mis():
            f, pdf_b = bsdf.eval_pdf(mi.BSDFContext(), si, wo, ok)
            p_l = p * ds.pdf
            mis = dr.select(ds.delta, 1.0, p_l / (p_l + pdf_b))
        else:
            f, mis = bsdf.eval(mi.BSDFContext(), si, wo, ok), mi.Float(1.0)
        val = mi.Color3f(weight * f) * dr.select(ok, mis / p, 0.0)
        ok &= dr.any(val != 0.0)
        return si.spawn_ray_to(ds.p), ok, val

    def prepare(self, scene: mi.Scene, si: mi.SurfaceInteraction3f):
        """(normal bin, CDF table) for :meth:`light_sample` (placeholders when unused)."""
        if not self._uses_table():
            return mi.UInt32(0), mi.Float(0.0)
        n = si.sh_frame.n
        n = dr.select(mi.Frame3f.cos_theta(si.wi) < 0.0, -n, n)
        return _octahedral_bin(n, self.normal_bins), self._cdf(scene)

    def sample(self, scene: mi.Scene, sampler: mi.Sampler, ray: mi.RayDifferential3f,
               medium=None, active=True):
        n = self.n_conditions
        si = scene.ray_intersect(ray, active)
        active = mi.Bool(active) & si.is_valid()
        bsdf = si.bsdf(ray)
        nbin, cdf = self.prepare(scene, si)

        out = dr.alloc_local(mi.Color3f, n, mi.Color3f(0.0))
        c = mi.UInt32(0)
        total = mi.Color3f(0.0)

        def cond(c, sampler, out, total):
            return c < n

        def body(c, sampler, out, total):
            sray, ok, val = self.light_sample(scene, si, bsdf, sampler, c, nbin, cdf, active)
            ok &= ~scene.ray_test(sray, ok)
            val = dr.select(ok, val, mi.Color3f(0.0))
            out[c] = val
            total += val
            c += 1
            return c, sampler, out, total

        c, sampler, out, total = dr.while_loop(
            state=(c, sampler, out, total), cond=cond, body=body, labels=("c", "sampler", "out", "total"))

        if self._use_mis():  # the BSDF-sampled direction, added to the condition whose LED it hits
            cb, hit, val_b = self.bsdf_sample(scene, si, bsdf, sampler, nbin, cdf, active)
            cb = dr.select(hit, cb, 0)
            out.write(out.read(cb, hit) + val_b, cb, hit)
            total += val_b

        aovs = []
        for k in range(n):
            v = out[k]
            aovs.extend([v.x, v.y, v.z])
        return mi.Spectrum(total), active, aovs


def register() -> None:
    """Register ``vhr_olat`` for the current variant."""
    mi.register_integrator("vhr_olat", lambda props: OLATIntegrator(props))
