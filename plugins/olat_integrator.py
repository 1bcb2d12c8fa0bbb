"""``vhr_olat``: every lighting condition of a dome in one rendering pass.

Seed 5.2.1 records a reflectance field as one image per lighting condition (bank of
LEDs). Rendering each condition as its own Mitsuba scene re-traces the camera rays and
rebuilds the scene C times. This integrator traces each camera ray once and, inside a
``dr.while_loop`` over conditions (a symbolic loop, so the kernel's size does not grow
with C), does next-event estimation to one LED of each condition's bank, writing the
result into a Dr.Jit local-memory array (``dr.alloc_local``) that is read out as one
RGB AOV group per condition.

Estimator, per camera sample and condition c with bank B_c of |B_c| LEDs: pick an LED
j in B_c with probability p_j, sample a point on it (as the emitter's own
``sample_direction`` does; weight = L_e / pdf), evaluate the BSDF, and add
``weight * f(wi, wo) cos / p_j`` if the point is visible. With ``mis`` (default), one
BSDF-sampled ray per camera sample is shared by all conditions: if it hits an LED, its
light goes to that LED's condition, and both strategies get balance-heuristic weights
(light strategy pdf = p_j x the disk's solid-angle pdf), as in Mitsuba's ``direct``.
It is unbiased for the image under bank c with all its LEDs on whenever p_j > 0 for
every LED that can contribute; here p_j > 0 for every LED.

- ``led_sampling="cosine"`` (default): p_j is tabulated per condition and per bin of
  the surface normal (an octahedral map of ``normal_bins`` x ``normal_bins`` bins of the
  shading normal, flipped to the side the camera sees): proportional to the LED's
  solid angle from the subject's centre times the largest cosine between a normal of
  the bin (a cone about the bin's centre normal) and the LED's direction (widened by a
  margin for the subject's extent and the LED's size), mixed with a
  ``defensive`` fraction of the uniform choice, so that every LED keeps p_j >= defensive
  / |B_c| (bounded weights, unbiased for any BSDF, normal-mapped ones included). LEDs
  below the horizon are then rarely picked, and the bank's light is sampled by its
  cosine.
- ``led_sampling="uniform"``: p_j = 1 / |B_c| (the estimator of Mitsuba's ``direct``
  when the bank's LEDs are the scene's emitters).

Analytic disks (``analytic_disks``, default on, used when every LED is an ``area``
emitter of uniform radiance on a ``disk``, as vhr's domes build them): the LEDs' centre,
semi-axes, front normal, area and radiance are held in tables, and the loop samples a
uniform point on the picked LED's disk from them (the same point Mitsuba's disk draws
from the same random numbers: radiance x area x cos / d^2 for the front side, zero behind) instead of a call
to each of the scene's emitters; the MIS ray is a preliminary intersection, the LED
known from the shape it hits (solid-angle pdf t^2 / (area cos)). Otherwise the emitters'
own ``sample_direction``, ``pdf_direction`` and ``eval``. The tables come either from
:meth:`OLATIntegrator.set_led_tables` (the disks' ``to_world`` matrices and radiances as
the scene was built, given once: :func:`vhr.render.olat.render_olat` does so; bound to
that scene, kept with their device arrays across its renders) or, for any other scene,
are read from the emitters at every render (one symbolic call per emitter method over
all LEDs, which traces every emitter instance; ``benchmarks/olat_render.py`` prints
its cost). The ``cosine`` tables are kept, on the device, for the last few distinct inputs
(renders of the same dome and subject reuse them).

Shadow rays are traced only where they can matter: the BSDF is evaluated first and the
visibility test is made only where ``weight * f`` is non-zero, i.e. not for LEDs the
BSDF zeroes (below the horizon of the shading frame, or of the normal map's perturbed
frame, exactly as the BSDF decides), nor for zero-radiance LEDs or conditions; the ray
query sits in a symbolic branch, so a packet of lanes none of which needs a shadow ray
skips it, and camera rays that miss the subject leave the loop at once.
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
   * - analytic_disks
     - |bool| — sample uniform ``area`` disks from tables rather than through the
       emitters (default true; the emitters' calls where any LED is not such a disk).
   * - own_film
     - |bool| — splat each visible light sample by itself, 4 floats a packet
       (:mod:`vhr.plugins.olat_film`; default true, where it applies: an RGB variant, a
       perspective or orthographic camera, an ``hdrfilm``), or every sample's AOVs
       through Mitsuba's film (false). Same samples, same image to float rounding.
   * - hide_emitters
     - |bool| — ignored (always hidden), accepted for symmetry with ``direct``.

AOVs ``c<index>.R/G/B`` per condition; the main image is the sum over conditions.

Example::

    mi.load_dict({"type": "vhr_olat", "emitter_ids": "0,1,2,3", "bank_sizes": "2,2"})
"""

from __future__ import annotations

import hashlib

import drjit as dr
import mitsuba as mi
import numpy as np
from vhr.plugins import olat_film

_SAMPLINGS = ("cosine", "uniform")
_CDF_CACHE: dict[bytes, mi.Float] = {}  # insertion-ordered: the oldest entry goes first
_CDF_CACHE_SIZE = 4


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


def _octahedral_bin_cones(m: int) -> tuple[np.ndarray, np.ndarray]:
    """(m * m, 3) unit centre normals of the m x m octahedral bins and (m * m,) each
    bin's angular radius about it (the largest angle to a 5 x 5 grid over the bin, edges
    included, plus the grid spacing's half-diagonal as a margin)."""
    k = 5
    n = _octahedral_normals(m, k)  # (m*m, k*k, 3)
    centre = n[:, (k * k) // 2]
    cos = np.clip((n * centre[:, None, :]).sum(-1), -1.0, 1.0)
    step = np.arccos(np.clip((n[:, 0] * n[:, 1]).sum(-1), -1.0, 1.0))  # one grid step along a row
    return centre, (np.arccos(cos).max(axis=1) + np.sqrt(2.0) * step).astype(np.float32)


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
        self.analytic = bool(props.get("analytic_disks", True))
        self.own_film = bool(props.get("own_film", True))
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

    def render(self, scene: mi.Scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """The image; with ``own_film`` (default) and where :func:`vhr.plugins.olat_film.supported`
        allows (an RGB variant, a perspective or orthographic camera, an ``hdrfilm``), each
        visible light sample is splatted by itself (:mod:`vhr.plugins.olat_film`), else
        Mitsuba's film splats every sample's AOVs. Same samples, same image."""
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        spp_n = int(spp) or int(sensor.sampler().sample_count())
        if self.own_film and olat_film.supported(sensor, spp_n) is None:
            return olat_film.render(self, scene, sensor, int(seed), spp_n, develop, evaluate)
        return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp, develop, evaluate)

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

    def _cdf(self, scene: mi.Scene, leds: dict | None = None) -> mi.Float:
        """The ``cosine`` tables' CDFs, flat float32; kept for the last few distinct
        inputs (LED geometry and weights, subject sphere, bins, banks, ``defensive``), so
        renders of the same dome and subject (other cameras, other seeds) reuse them."""
        g = leds if leds is not None else self._led_geometry(scene)
        sphere = self._subject_sphere(scene)
        h = hashlib.sha1()
        for a in (g["pos"], g["nrm"], g["area"], g["power"], g["has_shape"], sphere, self._sizes):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.normal_bins, self._width, self.defensive, mi.variant())).encode())
        key = h.digest()
        cdf = _CDF_CACHE.pop(key, None)
        if cdf is None:
            cdf = np.cumsum(self._build_pmf(scene, g, sphere), axis=-1)
            for c, s in enumerate(self._sizes):  # exactly 1 at (and after) each bank's last LED
                cdf[c, :, s - 1:] = 1.0
            cdf = mi.Float(cdf.astype(np.float32).ravel())
        _CDF_CACHE[key] = cdf
        while len(_CDF_CACHE) > _CDF_CACHE_SIZE:
            _CDF_CACHE.pop(next(iter(_CDF_CACHE)))
        return cdf

    @staticmethod
    def _subject_sphere(scene: mi.Scene) -> np.ndarray:
        """(centre x, y, z, radius): the bounding sphere of every non-emitter shape's box."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for sh in scene.shapes():
            if sh.is_emitter():
                continue
            bb = sh.bbox()
            lo = np.minimum(lo, np.asarray(bb.min, dtype=np.float64).reshape(3))
            hi = np.maximum(hi, np.asarray(bb.max, dtype=np.float64).reshape(3))
        if not np.isfinite(lo).all():
            lo = hi = np.zeros(3)
        return np.append(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)))

    def _led_geometry(self, scene: mi.Scene) -> dict:
        """Every LED at once (bank order; one kernel per emitter method): its shape's
        centre, normal and area (from ``sample_position``; area 0 without a shape),
        sampling weight, and, for the analytic disk path, the disk's two semi-axes (the
        images of the concentric map's (1, 0) and (0, 1)) and front-side radiance."""
        n_led = len(self._ids)
        em = dr.gather(mi.EmitterPtr, scene.emitters_dr(), mi.UInt32(self._ids))
        shape_reg = np.asarray(dr.reinterpret_array(mi.UInt32, em.get_shape()), dtype=np.int64)
        has_shape = shape_reg != 0
        u = mi.Point2f(np.tile([0.5, 1.0, 0.5], n_led).astype(np.float32),
                       np.tile([0.5, 0.5, 1.0], n_led).astype(np.float32))
        em3 = dr.gather(mi.EmitterPtr, scene.emitters_dr(), mi.UInt32(np.repeat(self._ids, 3)))
        ps, _ = em3.sample_position(0.0, u, mi.Bool(True))
        p3 = np.asarray(ps.p, dtype=np.float64).reshape(3, n_led, 3)  # (xyz, LED, sample)
        pos = p3[:, :, 0].T
        nrm = np.asarray(ps.n, dtype=np.float64).reshape(3, n_led, 3)[:, :, 0].T
        pdf = np.asarray(ps.pdf, dtype=np.float64).reshape(n_led, 3)[:, 0]
        power = np.asarray(em.sampling_weight(), dtype=np.float64).reshape(n_led)
        has_shape &= np.isfinite(pos).all(1) & np.isfinite(nrm).all(1) & (pdf > 0) & np.isfinite(pdf)
        area = np.where(has_shape, 1.0 / np.where(pdf > 0, pdf, 1.0), 0.0)
        out = {"pos": pos, "nrm": nrm, "area": area, "power": power, "has_shape": has_shape, "disks": False,
               "shape_reg": shape_reg}
        if self.analytic and self._all_uniform_disks(scene):
            a, b = p3[:, :, 1].T - pos, p3[:, :, 2].T - pos
            ab = np.cross(a, b)
            out.update(axis_u=a, axis_v=b, disk_area=np.pi * np.linalg.norm(ab, axis=1), disks=True)
            si = dr.zeros(mi.SurfaceInteraction3f, n_led)
            si.wi = mi.Vector3f(0.0, 0.0, 1.0)
            out["radiance"] = np.asarray(em.eval(si, mi.Bool(True)), dtype=np.float64).reshape(3, n_led).T
        return out

    def set_led_tables(self, scene: mi.Scene, to_world, radiance) -> None:
        """Give the LEDs' disks as they were built, so that renders of ``scene`` do not read
        them back from the emitters (a symbolic call over every LED per render).

        ``to_world``: (N, 4, 4) each LED's disk ``to_world`` matrix and ``radiance``: (N, 3)
        its uniform radiance, in ``emitter_ids`` order (bank after bank). The tables are
        bound to ``scene`` (the object and its emitters); a render of any other scene, or
        one whose LEDs are not all uniform ``area`` disks (or ``analytic_disks=False``),
        reads the LEDs from the emitters as before. Only the shapes' and emitters' ids,
        sampling weights and bounding boxes are read here (getters, no trace); a disk whose
        box is not centred where its ``to_world`` puts it raises ``ValueError``."""
        n = len(self._ids)
        m = np.asarray(to_world, dtype=np.float64)
        rad = np.asarray(radiance, dtype=np.float64)
        if m.shape != (n, 4, 4) or rad.shape != (n, 3):
            raise ValueError(f"vhr_olat.set_led_tables: 'to_world' must be ({n}, 4, 4) and 'radiance' ({n}, 3), "
                             f"got {m.shape} and {rad.shape}")
        self._bound = None
        if not (self.analytic and mi.is_rgb and not mi.is_polarized and self._all_uniform_disks(scene)):
            return
        em = dr.gather(mi.EmitterPtr, scene.emitters_dr(), mi.UInt32(self._ids))
        shape_reg = np.asarray(dr.reinterpret_array(mi.UInt32, em.get_shape()), dtype=np.int64)
        power = np.asarray(em.sampling_weight(), dtype=np.float64).reshape(n)
        # float32 like the disk's own transform: point (0, 0, 0), vectors (1, 0, 0), (0, 1, 0)
        m32 = m.astype(np.float32).astype(np.float64)
        pos, a, b = m32[:, :3, 3], m32[:, :3, 0], m32[:, :3, 1]
        inv_t = np.linalg.inv(m32[:, :3, :3]).transpose(0, 2, 1)
        nrm = inv_t[:, :, 2]  # the normal (0, 0, 1) by the inverse transpose, as Mitsuba's frame
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
        disk_area = np.pi * np.linalg.norm(np.cross(a, b), axis=1)
        has_shape = shape_reg != 0
        # the tables must be this scene's disks: each centre at its shape's box centre (host getters)
        ems = scene.emitters()
        ctr = np.array([np.asarray(ems[int(i)].get_shape().bbox().center(), dtype=np.float64).reshape(3)
                        for i in self._ids])
        tol = 1e-4 * max(1.0, float(np.abs(pos).max(initial=0.0)))
        bad = np.flatnonzero(np.linalg.norm(ctr - pos, axis=1) > tol)
        if len(bad):
            raise ValueError(f"vhr_olat.set_led_tables: LED {int(bad[0])} (emitter {int(self._ids[bad[0]])}) is "
                             f"centred at {ctr[bad[0]].round(5).tolist()} in the scene, not at "
                             f"{pos[bad[0]].round(5).tolist()} as given ({len(bad)} LEDs differ)")
        g = {"pos": pos, "nrm": nrm, "area": np.where(has_shape, disk_area, 0.0), "power": power,
             "has_shape": has_shape, "disks": True, "shape_reg": shape_reg, "axis_u": a, "axis_v": b,
             "disk_area": disk_area, "radiance": rad}
        self._bound = (id(scene), self._scene_key(scene), g)
        self._bound_tables = {}

    def _scene_key(self, scene: mi.Scene) -> bytes:
        """The registry ids of ``scene``'s emitters and of the LEDs' shapes (getters only)."""
        em = dr.gather(mi.EmitterPtr, scene.emitters_dr(), mi.UInt32(self._ids))
        return (np.asarray(dr.reinterpret_array(mi.UInt32, scene.emitters_dr())).tobytes() + b"|"
                + np.asarray(dr.reinterpret_array(mi.UInt32, em.get_shape())).tobytes())

    def _given_geometry(self, scene: mi.Scene) -> dict | None:
        """The tables of :meth:`set_led_tables` if they were given for ``scene``, else None."""
        b = getattr(self, "_bound", None)
        if b is None or b[0] != id(scene) or b[1] != self._scene_key(scene):
            return None
        return b[2]

    def _all_uniform_disks(self, scene: mi.Scene) -> bool:
        """Whether every LED is an ``area`` emitter of uniform radiance on a ``disk``."""
        ems = scene.emitters()
        for i in np.unique(self._ids):
            e = ems[int(i)]
            sh = e.get_shape()
            if (sh is None or e.class_name() != "AreaLight" or sh.class_name() != "Disk"
                    or mi.has_flag(e.flags(), mi.EmitterFlags.SpatiallyVarying)):
                return False
        return True

    def _build_pmf(self, scene: mi.Scene, leds: dict | None = None,
                   sphere: np.ndarray | None = None) -> np.ndarray:
        m, w = self.normal_bins, self._width
        C = self.n_conditions
        g = leds if leds is not None else self._led_geometry(scene)
        pos, nrm, area, power, has_shape = g["pos"], g["nrm"], g["area"], g["power"], g["has_shape"]
        sphere = self._subject_sphere(scene) if sphere is None else sphere
        centre, radius = sphere[:3], float(sphere[3])
        d = pos - centre
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        u = d / dist[:, None]
        solid = area * np.abs((nrm * u).sum(1)) / dist**2 * np.maximum(power, 0.0)
        # margin: directions from any point of the subject to any point of the LED
        margin = np.arcsin(np.clip(radius / dist, 0.0, 1.0)) + np.arcsin(np.clip(np.sqrt(area / np.pi) / dist, 0.0, 1.0))
        # largest cosine between a normal of the bin (within its angular radius of the
        # bin's centre normal) and a direction within the margin of the LED's
        ctr_n, rad_b = _octahedral_bin_cones(m)
        ang = np.arccos(np.clip(ctr_n.astype(np.float32) @ u.T.astype(np.float32), -1.0, 1.0))  # (m*m, LEDs)
        gap = ang - rad_b[:, None] - margin[None, :].astype(np.float32)
        cmax_all = np.maximum(np.cos(np.clip(gap, 0.0, np.pi / 2)), 0.0)
        # every bank at once: LED k of bank cond[k] in slot k - offset[cond[k]]
        cond = np.repeat(np.arange(C), self._sizes)
        slot = np.arange(len(cond)) - self._offsets[cond]
        uniform = 1.0 / self._sizes[cond]  # (LEDs,)
        wt = solid.astype(np.float32)[None, :] * cmax_all  # (m*m, LEDs)
        tot = np.add.reduceat(wt.astype(np.float64), self._offsets, axis=1)  # (m*m, C)
        shaped = np.logical_and.reduceat(has_shape, self._offsets)  # banks whose LEDs all have a shape
        good = (tot > 0) & shaped[None, :]
        p = np.where(good[:, cond], wt / np.where(good, tot, 1.0)[:, cond], uniform[None, :])
        pmf = np.zeros((m * m, C, w))
        pmf[:, cond, slot] = (1.0 - self.defensive) * p + self.defensive * uniform[None, :]
        return np.ascontiguousarray(pmf.transpose(1, 0, 2))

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

    def _disk(self, tab: "_Tables", k, si: mi.SurfaceInteraction3f, u2, active):
        """A uniform point on LED ``k``'s disk (analytic path): (point, unit direction,
        radiance / solid-angle pdf, solid-angle pdf, mask of the disk's front side)."""
        ctr = dr.gather(mi.Point3f, tab.ctr, k, active)
        q = mi.warp.square_to_uniform_disk_concentric(u2)
        pt = dr.fma(dr.gather(mi.Vector3f, tab.axis_u, k, active), q.x,
                    dr.fma(dr.gather(mi.Vector3f, tab.axis_v, k, active), q.y, ctr))
        d = pt - si.p
        dist2 = dr.squared_norm(d)
        wdir = d * dr.rsqrt(dist2)
        cos_l = -dr.dot(dr.gather(mi.Vector3f, tab.nrm, k, active), wdir)
        ok = active & (cos_l > 0.0) & (dist2 > 0.0)
        g = cos_l * dr.gather(mi.Float, tab.area, k, active) / dist2  # = 1 / pdf
        weight = dr.select(ok, dr.gather(mi.Color3f, tab.radiance, k, active) * g, mi.Color3f(0.0))
        return pt, wdir, weight, dr.select(ok, dr.rcp(g), 0.0), ok

    def bsdf_sample(self, scene, si, bsdf, sampler, nbin, tab, active):
        """The BSDF-sampled half of the MIS estimator, shared by all conditions:
        (condition hit, mask, contribution). Traces one ray per camera sample (on the
        analytic disk path a preliminary intersection: the LED is known from the shape hit)."""
        ctx = mi.BSDFContext()
        bs, bw = bsdf.sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
        ok = active & (bs.pdf > 0.0) & dr.any(mi.Color3f(bw) != 0.0)
        ray = si.spawn_ray(si.to_world(bs.wo))
        if tab.disks:  # the disk's front side: radiance, solid-angle pdf t^2 / (A cos)
            pi = scene.ray_intersect_preliminary(ray, ok)
            reg = dr.reinterpret_array(mi.UInt32, pi.shape)
            ok &= pi.is_valid() & (reg < tab.n_shape_ids)
            k = dr.gather(mi.UInt32, tab.led_of_shape, reg, ok)
            ok &= k != 0xFFFFFFFF
            cb = dr.gather(mi.UInt32, tab.cond_of_led, k, ok)
            slot = k - dr.gather(mi.UInt32, self.bank_offsets, cb, ok)
            cos_l = -dr.dot(dr.gather(mi.Vector3f, tab.nrm, k, ok), ray.d)
            ok &= cos_l > 0.0
            size = dr.gather(mi.UInt32, self.bank_sizes, cb, ok)
            p_l = self._pmf(cb, slot, size, nbin, tab.cdf, ok) * dr.square(pi.t) \
                / (dr.gather(mi.Float, tab.area, k, ok) * cos_l)
            le = dr.gather(mi.Color3f, tab.radiance, k, ok)
        else:
            si_b = scene.ray_intersect(ray, ok)
            em = si_b.emitter(scene, ok)
            ok &= si_b.is_valid() & (dr.reinterpret_array(mi.UInt32, em) != 0)
            cond_of, slot_of = self._emitter_maps(scene)
            reg = dr.reinterpret_array(mi.UInt32, em)
            cb = dr.gather(mi.UInt32, cond_of, reg, ok)
            ok &= cb != 0xFFFFFFFF
            slot = dr.gather(mi.UInt32, slot_of, reg, ok)
            size = dr.gather(mi.UInt32, self.bank_sizes, cb, ok)
            ds = mi.DirectionSample3f(scene, si_b, si)
            p_l = self._pmf(cb, slot, size, nbin, tab.cdf, ok) * em.pdf_direction(si, ds, ok)
            le = em.eval(si_b, ok)
        delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        w = dr.select(delta, 1.0, bs.pdf / (bs.pdf + p_l))
        val = dr.select(ok, mi.Color3f(bw * le) * w, mi.Color3f(0.0))
        ok &= dr.any(val != 0.0)
        return cb, ok, val

    def light_sample(self, scene: mi.Scene, si: mi.SurfaceInteraction3f, bsdf, sampler: mi.Sampler, c,
                     nbin, tab, active):
        """(shadow ray, trace mask, contribution if visible) of condition ``c``: the shadow
        ray is needed only where the mask is set (non-zero BSDF x emitted light)."""
        offset = dr.gather(mi.UInt32, self.bank_offsets, c, active)
        pick, size, p = self._pick(c, sampler.next_1d(active), nbin, tab.cdf, active)
        if tab.disks:
            pt, wdir, weight, pdf, ok = self._disk(tab, offset + pick, si, sampler.next_2d(active), active)
            ok &= p > 0.0
            delta = False
        else:
            eid = dr.gather(mi.UInt32, self.emitter_ids, offset + pick, active)
            emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), eid, active)
            ds, weight = emitter.sample_direction(si, sampler.next_2d(active), active)
            ok = active & (ds.pdf > 0.0) & (p > 0.0)
            pt, wdir, pdf, delta = ds.p, ds.d, ds.pdf, ds.delta
        wo = si.to_local(wdir)
        if self._use_mis():
            f, pdf_b = bsdf.eval_pdf(mi.BSDFContext(), si, wo, ok)
            p_l = p * pdf
            mis = dr.select(delta, 1.0, p_l / (p_l + pdf_b))
        else:
            f, mis = bsdf.eval(mi.BSDFContext(), si, wo, ok), mi.Float(1.0)
        val = mi.Color3f(weight * f) * dr.select(ok, mis / p, 0.0)
        ok &= dr.any(val != 0.0)
        return si.spawn_ray_to(pt), ok, val

    def visible_light_sample(self, scene: mi.Scene, si: mi.SurfaceInteraction3f, bsdf, sampler: mi.Sampler, c,
                             nbin, tab, active):
        """(mask, contribution) of condition ``c``'s light sample: the mask is set where it is
        non-zero and its shadow ray unoccluded. The ray query sits in a symbolic branch, so a
        packet of lanes none of which needs a shadow ray makes none."""
        sray, ok, val = self.light_sample(scene, si, bsdf, sampler, c, nbin, tab, active)

        def occluded(sray, ok):
            return scene.ray_test(sray, ok)

        def unoccluded(sray, ok):
            return mi.Bool(False)

        return ok & ~dr.if_stmt(args=(sray, ok), cond=ok, true_fn=occluded, false_fn=unoccluded), val

    def prepare(self, scene: mi.Scene, si: mi.SurfaceInteraction3f):
        """(normal bin, per-render tables) for :meth:`light_sample`: the CDF tables
        (placeholders when unused) and, where every LED is a uniform ``area`` disk (and
        ``analytic_disks``), the LEDs' geometry and radiance, sampled without a call to
        each emitter."""
        given = self._given_geometry(scene)
        if given is not None:
            leds = given
        else:
            leds = self._led_geometry(scene) if (self._uses_table() or self.analytic) else None
        if not self._uses_table():
            if getattr(self, "_no_cdf", None) is None:
                self._no_cdf = mi.Float(0.0)
            return mi.UInt32(0), self._tables(self._no_cdf, leds, given is not None)
        n = si.sh_frame.n
        n = dr.select(mi.Frame3f.cos_theta(si.wi) < 0.0, -n, n)
        return _octahedral_bin(n, self.normal_bins), self._tables(self._cdf(scene, leds), leds, given is not None)

    def _tables(self, cdf: mi.Float, leds: dict | None, given: bool) -> "_Tables":
        """:class:`_Tables` of this render; those of given LED tables are kept (per CDF)."""
        if not given:
            return _Tables(cdf, leds, self._sizes)
        key = id(cdf)
        t = self._bound_tables.get(key)
        if t is None or t.cdf is not cdf:
            t = self._bound_tables[key] = _Tables(cdf, leds, self._sizes)
            while len(self._bound_tables) > 2:
                self._bound_tables.pop(next(iter(self._bound_tables)))
        return t

    def sample(self, scene: mi.Scene, sampler: mi.Sampler, ray: mi.RayDifferential3f,
               medium=None, active=True):
        n = self.n_conditions
        si = scene.ray_intersect(ray, active)
        active = mi.Bool(active) & si.is_valid()
        bsdf = si.bsdf(ray)
        nbin, tab = self.prepare(scene, si)

        out = dr.alloc_local(mi.Color3f, n, mi.Color3f(0.0))
        c = mi.UInt32(0)
        total = mi.Color3f(0.0)

        def cond(c, sampler, out, total):
            return (c < n) & active  # camera rays that miss the subject: no iteration

        def body(c, sampler, out, total):
            ok, val = self.visible_light_sample(scene, si, bsdf, sampler, c, nbin, tab, active)
            val = dr.select(ok, val, mi.Color3f(0.0))
            out[c] = val
            total += val
            c += 1
            return c, sampler, out, total

        c, sampler, out, total = dr.while_loop(
            state=(c, sampler, out, total), cond=cond, body=body, labels=("c", "sampler", "out", "total"))

        if self._use_mis():  # the BSDF-sampled direction, added to the condition whose LED it hits
            cb, hit, val_b = self.bsdf_sample(scene, si, bsdf, sampler, nbin, tab, active)
            cb = dr.select(hit, cb, 0)
            out.write(out.read(cb, hit) + val_b, cb, hit)
            total += val_b

        aovs = []
        for k in range(n):
            v = out[k]
            aovs.extend([v.x, v.y, v.z])
        return mi.Spectrum(total), active, aovs


class _Tables:
    """Per-render arrays of :class:`OLATIntegrator`: ``cdf`` (the ``cosine`` tables) and,
    for the analytic disk path (``disks``), per LED in bank order its centre, semi-axes,
    unit front normal, area and radiance, its condition, and the LED of each shape
    (by registry id; 0xFFFFFFFF: none)."""

    def __init__(self, cdf: mi.Float, leds: dict | None, sizes: np.ndarray):
        self.cdf = cdf
        self.disks = bool(leds is not None and leds["disks"])
        if self.disks:
            n = np.where(((leds["nrm"] * np.cross(leds["axis_u"], leds["axis_v"])).sum(1) < 0)[:, None], -1.0, 1.0) \
                * np.cross(leds["axis_u"], leds["axis_v"])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)

            def flat(a):
                return mi.Float(np.asarray(a, dtype=np.float32).ravel())

            self.ctr, self.axis_u, self.axis_v = flat(leds["pos"]), flat(leds["axis_u"]), flat(leds["axis_v"])
            self.nrm = flat(n)
            self.area = flat(leds["disk_area"])
            self.radiance = flat(leds["radiance"])
            reg = leds["shape_reg"]
            led_of_shape = np.full(int(reg.max(initial=0)) + 1, 0xFFFFFFFF, dtype=np.uint32)
            led_of_shape[reg] = np.arange(len(reg), dtype=np.uint32)  # an LED listed twice: MIS is off
            self.n_shape_ids = len(led_of_shape)
            self.led_of_shape = mi.UInt32(led_of_shape)
            self.cond_of_led = mi.UInt32(np.repeat(np.arange(len(sizes), dtype=np.uint32), sizes))


def register() -> None:
    """Register ``vhr_olat`` for the current variant."""
    mi.register_integrator("vhr_olat", lambda props: OLATIntegrator(props))
