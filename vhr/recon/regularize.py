"""Laplacian regularisation of the whole head (seed 3.4.4, eq 3.3).

The flow-updated vertices x-hat_i are constraints of weight ``a_i = sigma * (summed cue
weight)`` (sigma = 15) on a Laplacian deformation of the reference shape (the template,
similarity-registered to the landmarks) with surface (cotangent) and volumetric
(tetrahedral) Laplacians, whose rest coordinates are rotated per vertex by 10 ARAP
iterations (:class:`vhr.recon.laplacian.LaplacianDeformer`; factorisations are cached and
reused while the weights do not change).

vhr's tetrahedra (:mod:`vhr.subject.volume`) share the skin vertices (skin and mouth
interior) and add interior grid points. The volumetric Laplacian (linear FEM stiffness)
has units of length, so vhr divides it by the mean tetrahedron edge length to make beta
dimensionless (beta = 1 weighs both Laplacians alike). Teeth and tongue, which have no
flow constraints and are not in the volume, follow the displacement of their nearest skin
vertices; the eyeballs are placed by :mod:`vhr.recon.eyefit`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vhr.errors import check
from vhr.recon.laplacian import ARAP_ITERATIONS, SIGMA, LaplacianDeformer, LaplacianSettings


@dataclass(frozen=True)
class RegularizeConfig:
    """Settings of :class:`Regularizer`.

    sigma: constraint weight (15); beta: weight of the (length-normalised) volumetric term;
    arap_iterations: 10; volumetric: use the tetrahedra; solver: LaplacianSettings.solver;
    follow_k: skin neighbours whose displacement teeth and tongue vertices follow.
    """

    sigma: float = SIGMA
    beta: float = 1.0
    arap_iterations: int = ARAP_ITERATIONS
    volumetric: bool = True
    solver: str = "auto"
    follow_k: int = 4

    def __post_init__(self) -> None:
        check(self.sigma > 0, "RegularizeConfig()", "sigma", "> 0", self.sigma)
        check(self.beta >= 0, "RegularizeConfig()", "beta", ">= 0", self.beta)
        check(self.follow_k >= 1, "RegularizeConfig()", "follow_k", ">= 1", self.follow_k)


class Regularizer:
    """Eq 3.3 on the template topology.

    rest: (V, 3) reference shape (the registered template); faces: (F, 3) all faces;
    vertex_part: (V,) part ids (:data:`vhr.subject.PARTS`); skin_faces: (Fs, 3) the skin and
    mouth faces. ``solve`` returns full (V, 3) meshes; eye vertices are returned unchanged
    from ``initial`` (see :mod:`vhr.recon.eyefit`).
    """

    def __init__(self, rest: np.ndarray, faces: np.ndarray, vertex_part: np.ndarray, skin_faces: np.ndarray,
                 config: RegularizeConfig | None = None) -> None:
        from vhr.subject.template import PARTS
        from vhr.subject.volume import tetrahedralize

        self.config = RegularizeConfig() if config is None else config
        self.rest = np.asarray(rest, np.float64)
        part = np.asarray(vertex_part)
        self.skin_ids = np.flatnonzero(part <= PARTS.index("mouth"))
        self.eye_ids = np.flatnonzero((part == PARTS.index("eye-l")) | (part == PARTS.index("eye-r")))
        self.follow_ids = np.flatnonzero((part > PARTS.index("mouth")) & ~np.isin(np.arange(len(part)), self.eye_ids))
        lut = np.full(len(self.rest), -1, np.int64)
        lut[self.skin_ids] = np.arange(len(self.skin_ids))
        f = lut[np.asarray(skin_faces)]
        check(bool((f >= 0).all()), "Regularizer()", "skin_faces", "faces over skin/mouth vertices only", "others")
        cfg = self.config
        if cfg.volumetric:
            vol = tetrahedralize(self.rest, np.asarray(skin_faces), self.skin_ids)
            self.vol_vertices = vol.vertices
            tets = vol.tets
            e = np.concatenate([vol.vertices[tets[:, a]] - vol.vertices[tets[:, b]]
                                for a in range(4) for b in range(a + 1, 4)])
            h = float(np.linalg.norm(e, axis=1).mean())
            beta = cfg.beta / h ** 2
        else:
            self.vol_vertices = self.rest[self.skin_ids]
            tets = None
            beta = 0.0
        self.n_volume = len(self.vol_vertices)
        self.deformer = LaplacianDeformer(self.vol_vertices, f, tets,
                                          LaplacianSettings(sigma=cfg.sigma, beta=beta,
                                                            arap_iterations=cfg.arap_iterations, solver=cfg.solver))
        # teeth/tongue follow their nearest skin (mouth) vertices
        if len(self.follow_ids):
            d, nn = cKDTree(self.rest[self.skin_ids]).query(self.rest[self.follow_ids], k=cfg.follow_k)
            w = 1.0 / np.maximum(d, 1e-4)
            self._follow_nn = self.skin_ids[nn]
            self._follow_w = w / w.sum(1, keepdims=True)

    def solve(self, targets: np.ndarray, confidence: np.ndarray, initial: np.ndarray) -> np.ndarray:
        """(V, 3): deform the rest shape towards ``targets`` (V, 3, NaN: none) with ``confidence`` (V,).

        initial: (V, 3) the current estimate (first ARAP rotations; eyes copied from it).
        """
        T = np.asarray(targets, np.float64)
        c = np.asarray(confidence, np.float64)
        X0 = np.asarray(initial, np.float64)
        n = self.n_volume
        Tv = np.full((n, 3), np.nan)
        cv = np.zeros(n)
        ns = len(self.skin_ids)
        Tv[:ns] = T[self.skin_ids]
        cv[:ns] = np.where(np.isfinite(c[self.skin_ids]), c[self.skin_ids], 0.0)
        init = None
        if ns == n:
            init = X0[self.skin_ids]
        else:
            # interior vertices of the initial estimate: carried by the skin's ARAP fit later;
            # for the first rotations use the rest interior moved by the skin's mean shift
            init = np.vstack([X0[self.skin_ids], self.vol_vertices[ns:] + (X0[self.skin_ids] - self.rest[self.skin_ids]).mean(0)])
        res = self.deformer.solve(Tv, cv, initial=init)
        X = X0.copy()
        X[self.skin_ids] = res.vertices[:ns]
        if len(self.follow_ids):
            disp = X[self._follow_nn] - self.rest[self._follow_nn]          # (n, k, 3)
            X[self.follow_ids] = self.rest[self.follow_ids] + (self._follow_w[..., None] * disp).sum(1)
        return X
