"""Refinement by photometric normals: the light-stage scan's normals carried onto the mesh
(issue 17, part 3's "mesh first"; Ma et al. 2007, Nehab et al. 2005).

The gradient ratios of a polarized spherical-gradient capture give a normal per pixel
(:mod:`vhr.recon.photometric`: the diffuse normal from the cross images, Ma et al. 2007
eq. 4, or the specular one from the parallel minus cross images, eq. 6-7). Each triangle
of the current mesh is sampled at a few points (:func:`triangle_samples`); in every view
that sees it squarely enough, a point counts where it lies on the mesh's own z-buffer
(:func:`vhr.recon.correspond.rasterize`, away from its silhouettes), and the normal of the
images there (bilinear) is added to the triangle's, weighted by the view's cosine to the
triangle raised to ``cos_power`` (for specular normals also by the specular signal under
the full sphere). The triangle's target normal is the normalized sum: the mean over its
footprint, the normal of its best-fitting plane for the pore-level detail within it.
Sample points rather than the z-buffer's pixels, so that triangles smaller than a few
pixels (a 5 mm triangle at 256 px covers about one pixel per view) still get a target.

The positions then follow Nehab et al. 2005 ("Efficiently combining positions and normals
for precise 3D geometry", sec. 3-4): each vertex moves along its normal by ``t_i`` (tangential
motion is not seen by normals, and the photometric refinement's ``normal_only`` reason holds
here too), chosen by linear least squares so that every edge of every triangle is
perpendicular to the triangle's target normal (the edge's slope against it, dimensionless,
weighted by the triangle's confidence), while a screening term ``mu t_i^2`` (Nehab's
position term, Bhat et al. 2008's screening) keeps the input mesh's long wavelengths:
``mu = (2 pi / cutoff)^2`` per incident edge row, so that wavelengths much shorter than
``cutoff_mm`` follow the normals and much longer ones the input. Triangles no view sees
well keep their own current normal with a small weight (a membrane that carries the
corrections smoothly into the unseen skin). The z-buffer and the normals are then taken
again on the moved mesh (``iterations``), the screening always anchored to the input.

Why not the differentiable renderer (:func:`vhr.recon.inverse.refine_gradients`): its
per-iteration gradient of the same cue is noisy (docs/recon.md), and the cue is linear
in the normals, so the normals can be read off the capture once and fitted exactly.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from vhr.errors import check, check_int
from vhr.mesh import face_normals, vertex_normals
from vhr.progress import progress as _progress
from vhr.stage.camera import Camera

SOURCES = ("specular", "diffuse")


def _unit_face_normals(V: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = face_normals(V, f)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


@dataclass(frozen=True)
class NormalFitConfig:
    """Settings of :func:`refine_normals`.

    source: which photometric normal the triangles follow: "specular" (parallel minus
        cross, Ma et al. 2007 eq. 7; needs the parallel images) or "diffuse" (the cross
        images alone, eq. 4: blurred by the subsurface light, and with the multi-view
        polarizers holding some specular light).
    cutoff_mm: wavelength (mm) about which the input positions and the normals weigh the
        same: shorter wavelengths follow the normals.
    iterations: z-buffer, normals and solve, this many times (each on the last mesh).
    cos_power: weight of a view by its cosine to the triangle, to this power.
    min_cos: views at a smaller cosine to the triangle give it nothing.
    erode_px_512: pixels within this many pixels (at 512 px, scaled with the width) of the
        mesh's silhouette in a view give nothing (their triangle may not be what they see).
    max_dev_deg: a triangle whose target normal is further than this from its current
        normal keeps its current one (eyelashes, hair, the mouth's inside).
    min_samples: a triangle with fewer counted sample points over all views keeps its
        current normal.
    membrane_weight: relative weight of the triangles without a target (their own current
        normal).
    samples: sample points per triangle edge (:func:`triangle_samples`: samples^2 points).
    depth_tol_m: a sample point counts in a view where its depth is within this of the
        z-buffer's at its pixel.

    The defaults were chosen on the development frames of ``vhr recon evaluate`` (seeds 8
    smile and 9 jaw-open, the ``--fast`` rig; docs/recon.md), never on scored frames.
    """

    source: str = "diffuse"
    cutoff_mm: float = 150.0
    iterations: int = 16
    cos_power: float = 2.0
    min_cos: float = 0.5
    erode_px_512: float = 3.0
    max_dev_deg: float = 30.0
    min_samples: int = 4
    membrane_weight: float = 0.1
    samples: int = 2
    depth_tol_m: float = 0.002

    def __post_init__(self) -> None:
        w = "NormalFitConfig()"
        check(self.source in SOURCES, w, "source", f"one of {SOURCES}", self.source)
        check(np.isfinite(self.cutoff_mm) and self.cutoff_mm > 0, w, "cutoff_mm", "> 0 mm", self.cutoff_mm)
        check_int(self.iterations, w, "iterations", 1)
        check(np.isfinite(self.cos_power) and self.cos_power >= 0, w, "cos_power", ">= 0", self.cos_power)
        check(0.0 <= self.min_cos < 1.0, w, "min_cos", "in [0, 1)", self.min_cos)
        check(np.isfinite(self.erode_px_512) and self.erode_px_512 >= 0, w, "erode_px_512", ">= 0",
              self.erode_px_512)
        check(0.0 < self.max_dev_deg <= 90.0, w, "max_dev_deg", "in (0, 90]", self.max_dev_deg)
        check_int(self.min_samples, w, "min_samples", 1)
        check(np.isfinite(self.membrane_weight) and self.membrane_weight > 0, w, "membrane_weight", "> 0",
              self.membrane_weight)
        check_int(self.samples, w, "samples", 1)
        check(np.isfinite(self.depth_tol_m) and self.depth_tol_m > 0, w, "depth_tol_m", "> 0 m", self.depth_tol_m)


@dataclass(frozen=True, eq=False)
class NormalFitResult:
    """What :func:`refine_normals` returns.

    vertices: (V, 3) float64 metres, the refined mesh (fixed vertices unchanged).
    offsets_m: (V,) float64 total motion along the input's vertex normals (approximately:
        each iteration moves along the last mesh's normals).
    target_normals: (F, 3) float64 unit normals the last iteration fitted (the current
        normal where a triangle had no target); target_weight: (F,) float64 their weights
        (0 for those without a target); samples: (F,) int sample points that fed each target.
    residual_deg: (iterations,) median angle between the targets and the mesh's triangle
        normals before each iteration's solve, over the triangles with a target.
    seconds: wall-clock time. config: the settings used.
    """

    vertices: np.ndarray
    offsets_m: np.ndarray
    target_normals: np.ndarray
    target_weight: np.ndarray
    samples: np.ndarray
    residual_deg: np.ndarray
    seconds: float
    config: NormalFitConfig = field(default_factory=NormalFitConfig)


def _view_stacks(pairs: Mapping, cam: Camera, source: str) -> np.ndarray:
    """(4, H, W) float64 x/y/z/full stack of ``source`` for ``cam`` (the separation of
    :func:`vhr.recon.photometric.separate` up to its constant factor, which the ratios cancel)."""
    from vhr.recon.photometric import AXES

    cross = np.stack([np.asarray(pairs[(a, "cross")][cam.name], np.float64) for a in AXES])
    if source == "diffuse":
        return cross
    par = np.stack([np.asarray(pairs[(a, "parallel")][cam.name], np.float64) for a in AXES])
    return par - cross


def triangle_samples(level: int) -> np.ndarray:
    """(level^2, 3) barycentric coordinates: the centroids of the triangle's regular
    subdivision into level^2 triangles (equal areas, so equal weights)."""
    out = []
    for i in range(level):
        for j in range(level - i):
            out.append(((i + 1 / 3) / level, (j + 1 / 3) / level))          # upright sub-triangles
            if i + j < level - 1:
                out.append(((i + 2 / 3) / level, (j + 2 / 3) / level))      # inverted ones
    a = np.asarray(out)
    return np.column_stack([1.0 - a.sum(1), a[:, 0], a[:, 1]])


def source_stacks(pairs: Mapping, cameras: Sequence[Camera], source: str) -> dict[str, np.ndarray]:
    """{camera name: (H, W, 4) float64 x/y/z/full stack of ``source``} ("diffuse": the cross
    images; "specular": parallel - cross), for :func:`face_targets`."""
    return {cam.name: np.ascontiguousarray(np.moveaxis(_view_stacks(pairs, cam, source), 0, -1)) for cam in cameras}


def face_targets(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], pairs: Mapping,
                 config: NormalFitConfig = NormalFitConfig(), region: np.ndarray | None = None,  # noqa: B008
                 stacks: Mapping[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per triangle of the mesh (vertices (V, 3) m, faces (F, 3)): (the summed photometric
    normal (F, 3), its summed weight (F,), the samples that fed it (F,) int) over the views.

    Each triangle is sampled at :func:`triangle_samples` (``config.samples``); a sample counts
    in a view where the triangle faces the camera at cosine >= ``min_cos``, the sample is on
    the view's z-buffer of the mesh (:func:`vhr.recon.correspond.rasterize`: within
    ``depth_tol_m`` of its nearest pixel's depth, away from the silhouettes), and the
    images there (bilinear) give a normal. ``region``: optional (F,) bool, triangles that
    may get a target; ``stacks``: :func:`source_stacks` of ``pairs``, if already made."""
    from vhr.io.images import sample_bilinear
    from vhr.recon.correspond import rasterize
    from vhr.recon.photometric import diffuse_normals, specular_normals

    V = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    nF = len(f)
    fn = _unit_face_normals(V, f)
    bary = triangle_samples(int(config.samples))
    acc = np.zeros((nF, 3))
    wsum = np.zeros(nF)
    nsm = np.zeros(nF, np.int64)
    cand_f = np.arange(nF) if region is None else np.flatnonzero(region)
    if stacks is None:
        stacks = source_stacks(pairs, cameras, config.source)
    for cam in cameras:
        cen = V[f[cand_f]].mean(1)
        to_c = cam.center[None] - cen
        cos_f = np.sum(fn[cand_f] * to_c, axis=1) / np.maximum(np.linalg.norm(to_c, axis=1), 1e-30)
        fs = cand_f[cos_f >= max(config.min_cos, 1e-6)]
        if len(fs) == 0:
            continue
        r = rasterize(cam, V, f)
        m = r.mask
        k = int(round(config.erode_px_512 * cam.width / 512.0))
        if k > 0:
            ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
            m = cv2.erode(m.astype(np.uint8), ker).astype(bool)
        P = np.einsum("sk,fkj->fsj", bary, V[f[fs]]).reshape(-1, 3)           # (n_f x S, 3)
        fid = np.repeat(fs, len(bary))
        px = cam.project(P)
        z = cam.world_to_camera(P)[:, 2]
        ix = np.rint(px[:, 0]).astype(np.int64)
        iy = np.rint(px[:, 1]).astype(np.int64)
        ok = (ix >= 0) & (iy >= 0) & (ix < cam.width) & (iy < cam.height) & (z > 0)
        ok[ok] = m[iy[ok], ix[ok]] & (np.abs(r.depth[iy[ok], ix[ok]] - z[ok]) <= config.depth_tol_m)
        P, fid, px = P[ok], fid[ok], px[ok]
        if len(fid) == 0:
            continue
        to_cam = cam.center[None] - P
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-30)
        cos = np.sum(fn[fid] * to_cam, axis=1)
        st = sample_bilinear(stacks[cam.name], px).T                         # (4, n)
        good = st[3] > 1e-9
        if config.source == "specular":
            n = specular_normals(st, to_cam)
            w = np.clip(cos, 0.0, 1.0) ** config.cos_power * np.maximum(st[3], 0.0)
        else:
            n = diffuse_normals(st)
            w = np.clip(cos, 0.0, 1.0) ** config.cos_power
        w = np.where(good & np.isfinite(n).all(1), w, 0.0)
        n = np.where(w[:, None] > 0, n, 0.0)
        np.add.at(acc, fid, w[:, None] * n)
        wsum += np.bincount(fid, weights=w, minlength=nF)
        nsm += np.bincount(fid, weights=(w > 0).astype(np.float64), minlength=nF).astype(np.int64)
    return acc, wsum, nsm


def _solve(V: np.ndarray, f: np.ndarray, free: np.ndarray, targets: np.ndarray, weights: np.ndarray,
           anchor_m: np.ndarray, mu_per_row: float) -> np.ndarray:
    """Offsets t (V,) m along the vertex normals of V (0 where not ``free``) that minimise
    ``sum_f w_f sum_(i,j) edge of f (n_f . (p_j - p_i) / |e|)^2 + sum_i mu_i (t_i + a_i)^2``
    with ``p = V + t n`` and ``mu_i = mu_per_row x`` (the edge rows at i), in mm."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    n0 = vertex_normals(V, f)
    idx = np.full(len(V), -1, np.int64)
    fv = np.flatnonzero(free)
    idx[fv] = np.arange(len(fv))
    use = np.flatnonzero((weights > 0) & free[f].any(1))
    E = np.concatenate([f[use][:, [0, 1]], f[use][:, [1, 2]], f[use][:, [2, 0]]])     # (3 U, 2): i -> j
    fe = np.concatenate([use, use, use])
    nf = targets[fe]
    Vmm = V * 1e3
    e = Vmm[E[:, 1]] - Vmm[E[:, 0]]
    ln = np.maximum(np.linalg.norm(e, axis=1), 1e-9)
    sw = np.sqrt(weights[fe]) / ln
    rhs = -sw * np.sum(nf * e, axis=1)
    rows, cols, vals = [], [], []
    R = np.arange(len(E))
    for end, sign in ((1, 1.0), (0, -1.0)):
        vi = E[:, end]
        ok = idx[vi] >= 0
        rows.append(R[ok])
        cols.append(idx[vi[ok]])
        vals.append(sign * sw[ok] * np.sum(nf[ok] * n0[vi[ok]], axis=1))
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), (len(E), len(fv)))
    deg = np.bincount(np.concatenate(cols), minlength=len(fv)).astype(np.float64)
    mu = mu_per_row * np.maximum(deg, 1.0)
    M = (A.T @ A + sp.diags(mu)).tocsc()
    b = A.T @ rhs - mu * (anchor_m[fv] * 1e3)
    t = np.zeros(len(V))
    t[fv] = sla.spsolve(M, b) * 1e-3
    return t[:, None] * n0


def refine_normals(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], pairs: Mapping,
                   config: NormalFitConfig = NormalFitConfig(), fixed: np.ndarray | None = None,  # noqa: B008
                   region: np.ndarray | None = None, progress: bool = True) -> NormalFitResult:
    """Move ``vertices`` along their normals until the mesh's triangles follow the capture's
    photometric normals (module docstring).

    vertices: (V, 3) float64 metres (e.g. the warped template, seed 3.4); faces: (F, 3);
    cameras: the capture's calibrated views; pairs: {(axis, "cross"|"parallel"): {camera
    name: (H, W) image}} of :func:`vhr.render.polarized.read_polarized_pairs` (x, y, z and
    full; "diffuse" needs only the cross images); fixed: optional (V,) bool, vertices that
    stay (eyes, teeth); region: optional (V,) bool, the vertices whose triangles (all three
    in it) may take a target normal (e.g. the skin), default all.

    Raises :class:`vhr.errors.InputError` on bad input (one line naming the parameter).
    """
    t0 = time.perf_counter()
    where = "refine_normals()"
    check(isinstance(config, NormalFitConfig), where, "config", "a NormalFitConfig", type(config).__name__)
    V0 = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    check(V0.ndim == 2 and V0.shape[1] == 3 and len(V0) >= 3, where, "vertices", "a (V, 3) array", V0.shape)
    check(np.isfinite(V0).all(), where, "vertices", "finite coordinates", "non-finite values")
    check(f.ndim == 2 and f.shape[1] == 3 and len(f) >= 1, where, "faces", "an (F, 3) array", f.shape)
    check(int(f.min()) >= 0 and int(f.max()) < len(V0), where, "faces", f"vertex ids in [0, {len(V0)})",
          f"[{int(f.min())}, {int(f.max())}]")
    cams = list(cameras)
    check(len(cams) >= 1, where, "cameras", "at least one camera", len(cams))
    from vhr.recon.scan_fusion import check_pairs

    check_pairs(pairs, cams, where, ("cross",) if config.source == "diffuse" else ("cross", "parallel"))
    still = np.zeros(len(V0), bool) if fixed is None else np.asarray(fixed, bool)
    check(still.shape == (len(V0),), where, "fixed", f"a ({len(V0)},) bool mask", still.shape)
    reg_v = np.ones(len(V0), bool) if region is None else np.asarray(region, bool)
    check(reg_v.shape == (len(V0),), where, "region", f"a ({len(V0)},) bool mask", reg_v.shape)
    reg_f = reg_v[f].all(1)
    free = ~still
    mu_row = (2.0 * np.pi / float(config.cutoff_mm)) ** 2
    cos_dev = np.cos(np.deg2rad(config.max_dev_deg))
    stacks = source_stacks(pairs, cams, config.source)      # read once: the images do not change
    V = V0.copy()
    resid = []
    tn = _unit_face_normals(V, f)
    tw = np.zeros(len(f))
    npx = np.zeros(len(f), np.int64)
    for _ in _progress(range(int(config.iterations)), desc="normal fit", disable=not progress):
        acc, wsum, npx = face_targets(V, f, cams, pairs, config, reg_f, stacks)
        cur = _unit_face_normals(V, f)
        nrm = np.linalg.norm(acc, axis=1)
        tgt = acc / np.maximum(nrm, 1e-30)[:, None]
        has = (npx >= config.min_samples) & (nrm > 0) & (np.sum(tgt * cur, axis=1) >= cos_dev)
        if has.any():
            ang = np.degrees(np.arccos(np.clip(np.sum(tgt[has] * cur[has], axis=1), -1.0, 1.0)))
            resid.append(float(np.median(ang)))
        else:
            resid.append(float("nan"))
        # confidence: the weight relative to the median triangle's, saturating at 1
        ref = float(np.median(wsum[has])) if has.any() else 1.0
        conf = np.where(has, np.minimum(wsum / max(ref, 1e-30), 1.0), 0.0)
        tn = np.where(has[:, None], tgt, cur)
        anchor = np.sum((V - V0) * vertex_normals(V, f), axis=1)
        V = V + _solve(V, f, free, tn, np.where(has, conf, config.membrane_weight), anchor, mu_row)
        V[still] = V0[still]
        tw = conf                                           # 0 where a triangle had no target
    off = np.sum((V - V0) * vertex_normals(V0, f), axis=1)
    return NormalFitResult(vertices=V, offsets_m=off, target_normals=tn, target_weight=tw, samples=npx,
                           residual_deg=np.asarray(resid), seconds=time.perf_counter() - t0, config=config)
