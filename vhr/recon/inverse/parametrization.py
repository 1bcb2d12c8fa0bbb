"""Vertex positions from the optimized latents: LargeSteps (Nicolet et al. 2021, "Large Steps
in Inverse Rendering of Geometry"), the motion kept along the initial normals, an optional
displacement, fixed vertices (Dr.Jit-differentiable)."""

from __future__ import annotations

import numpy as np

from vhr.errors import InputError
from vhr.mesh import vertex_normals


class MeshParametrization:
    """Vertex positions from the optimized latents (Dr.Jit-differentiable).

    ``v(u, d) = select(fixed, v0, v0 + P(LS^-1(u) - v0) + n0 * LS_d^-1(d)_x)`` where
    ``LS`` is ``mi.ad.LargeSteps`` with ``lambda_`` (u = (I + lambda L) v, Nicolet et
    al. 2021), ``P`` keeps the component along the initial unit normals ``n0`` when
    ``normal_only`` (else identity), and the optional displacement uses a second
    LargeSteps with ``lambda_ / 10`` whose first coordinate per vertex is the scalar
    offset along ``n0``; an optional per-vertex ``weight`` (V,) in [0, 1] scales the
    motion. All arrays flat (3V,) ``mi.Float``; vertices (V, 3) metres.
    """

    def __init__(self, v0: np.ndarray, faces: np.ndarray, lambda_: float, normal_only: bool = True,
                 displacement: bool = False, fixed: np.ndarray | None = None,
                 weight: np.ndarray | None = None) -> None:
        import mitsuba as mi  # lazy (every method): keeps ``import vhr.recon.inverse`` light

        self.V = len(v0)
        self.normal_only = bool(normal_only)
        v0f = mi.Float(np.asarray(v0, np.float32).ravel())
        fu = mi.UInt(np.asarray(faces, np.uint32).ravel())
        self.ls = mi.ad.LargeSteps(v0f, fu, float(lambda_))
        if self.ls.n_verts != self.V:
            raise InputError(f"refine(): 'vertices' must not hold duplicate positions (LargeSteps welds them), "
                             f"got {self.V - self.ls.n_verts} duplicates")
        self.ls_d = mi.ad.LargeSteps(v0f, fu, float(lambda_) / 10.0) if displacement else None
        self.v0 = v0f
        self.n0 = mi.Float(vertex_normals(np.asarray(v0, np.float64), np.asarray(faces, np.int64),
                                          default=(0.0, 0.0, 0.0)).astype(np.float32).ravel())
        self.fixed = None if fixed is None or not np.any(fixed) else np.asarray(fixed, bool)
        self.keep = None if self.fixed is None else mi.Bool(np.repeat(self.fixed, 3))
        self.weight = None if weight is None else mi.Float(np.repeat(np.clip(np.asarray(weight, np.float64), 0, 1),
                                                                   3).astype(np.float32))
        self.idx3 = mi.UInt(np.repeat(np.arange(self.V, dtype=np.uint32), 3))
        self.idxV = mi.UInt(np.arange(self.V, dtype=np.uint32) * 3)

    def initial(self) -> dict:
        """{"u": LS(v0), "d": LS_d(0) or None}: latents that reproduce v0."""
        import mitsuba as mi

        d = None
        if self.ls_d is not None:
            d = self.ls_d.to_differential(mi.Float(np.zeros(3 * self.V, np.float32)))
        return {"u": self.ls.to_differential(self.v0), "d": d}

    def _along_n0(self, s):
        import drjit as dr
        import mitsuba as mi

        return dr.gather(mi.Float, s, self.idx3) * self.n0

    def positions(self, u, d=None):
        """(3V,) ``mi.Float`` vertex positions of the latents ``u`` (and ``d``)."""
        import drjit as dr
        import mitsuba as mi

        v = self.ls.from_differential(u)
        if self.normal_only:
            w = (v - self.v0) * self.n0
            dn = dr.gather(mi.Float, w, self.idxV) + dr.gather(mi.Float, w, self.idxV + 1) \
                + dr.gather(mi.Float, w, self.idxV + 2)
            v = self.v0 + self._along_n0(dn)
        if self.ls_d is not None and d is not None:
            dv = self.ls_d.from_differential(d)
            v = v + self._along_n0(dr.gather(mi.Float, dv, self.idxV))
        if self.weight is not None:
            v = self.v0 + self.weight * (v - self.v0)
        if self.keep is not None:
            v = dr.select(self.keep, self.v0, v)
        return v

    def displacement(self, d) -> np.ndarray:
        """(V,) float64 metres: the displacement latent's offsets along n0 (0 where fixed)."""
        if self.ls_d is None or d is None:
            return np.zeros(self.V)
        out = np.asarray(self.ls_d.from_differential(d), dtype=np.float64).reshape(self.V, 3)[:, 0].copy()
        if self.fixed is not None:
            out[self.fixed] = 0.0
        return out
