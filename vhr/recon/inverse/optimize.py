"""The refinement loop: Adam on the LargeSteps latent of the vertices and on the per-vertex
albedo, against Mitsuba renders of the known light (design card: inverse rendering with
Dr.Jit autodiff; the mesh is the output of seed 3.4's appearance-driven deformation).

Each iteration renders the chosen views of the current mesh with the current albedo, takes
the L2 (or L1) loss between renders and targets (both divided by the mean target; black
background in both, so silhouettes count, unless ``masks`` weight the pixels),
backpropagates through Mitsuba and :class:`vhr.recon.inverse.MeshParametrization`, and
steps Adam; it stops after ``config.iterations`` steps or ``config.time_budget_s`` seconds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from vhr import backend
from vhr.errors import check
from vhr.mesh import vertex_normals
from vhr.progress import progress as _progress
from vhr.recon.inverse.albedo import estimate_albedo
from vhr.recon.inverse.config import RefineConfig, RefineResult
from vhr.recon.inverse.inputs import check_inputs, check_masks, downscale
from vhr.recon.inverse.parametrization import MeshParametrization
from vhr.recon.inverse.scene import build_refine_scene
from vhr.recon.inverse.subdivision import midpoint_subdivision
from vhr.recon.inverse.visibility import visible_vertices
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def refine(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], images: Sequence[np.ndarray],
           dome: Dome, pattern: Pattern, config: RefineConfig = RefineConfig(), fixed: np.ndarray | None = None,  # noqa: B008
           progress: bool = True, masks: Sequence[np.ndarray] | None = None) -> RefineResult:
    """Refine ``vertices`` so that Mitsuba renders of the mesh match ``images``.

    vertices: (V, 3) float64 metres, the initial mesh (e.g. the warped template, seed
        3.4); faces: (F, 3) int vertex ids; cameras: K calibrated cameras (OpenCV
        convention, :meth:`Camera.to_mitsuba`); images: K linear float32 images, all
        (H_k, W_k) (monochrome: one scalar albedo per vertex) or all (H_k, W_k, 3), each
        of its camera's size; dome + pattern: the known light (e.g.
        ``load_stage("capture-sphere")`` and ``patterns.flat(dome, "blue")``, seed 3.6);
        fixed: optional (V,) bool, vertices held where they are (e.g. eyes, the neck cut);
        masks: optional per-view (H_k, W_k) weights in [0, 1] of the loss's pixels (e.g.
        :func:`vhr.recon.inverse.region_masks` of the well-seen face), None: every pixel.

    Raises :class:`vhr.errors.InputError` on bad input (one line naming the parameter).
    """
    import drjit as dr  # lazy: keeps ``import vhr.recon.inverse`` light

    t0 = time.perf_counter()
    where = "refine()"
    check(isinstance(config, RefineConfig), where, "config", "a RefineConfig", type(config).__name__)
    v0, f, cameras, imgs, fixed = check_inputs(vertices, faces, cameras, images, dome, pattern, fixed, where)
    if masks is not None:
        masks = check_masks(masks, cameras, where)
    mi = backend.init()
    if config.max_width is not None:
        full = cameras
        cameras, imgs = downscale(cameras, imgs, int(config.max_width))
        if masks is not None:
            masks = downscale(full, masks, int(config.max_width))[1]
    mono = imgs[0].ndim == 2
    C = 1 if mono else 3
    targets = [im[..., None] if mono else im for im in imgs]
    scale = float(np.mean([t.mean() for t in targets]))
    K = len(cameras)
    V = len(v0)

    f_s, sub_idx, sub_w = midpoint_subdivision(f, V, config.albedo_subdiv)
    v0_s = np.einsum("jm,jmk->jk", sub_w, v0[sub_idx])
    Vs = len(v0_s)
    scene, params = build_refine_scene(v0_s, f_s, cameras, dome, pattern, config, np.ones((Vs, 3)), mono)
    alb0 = estimate_albedo(scene, params, cameras, targets, v0_s, f_s, spp=max(4, config.spp), seed=config.seed + 17)
    alb_scale = float(max(np.median(alb0[alb0 > 0]) if (alb0 > 0).any() else 1.0, 1e-6))
    tgt = [mi.TensorXf(np.ascontiguousarray(t / scale)) for t in targets]
    wts = None
    if masks is not None:   # per view: mean over the masked pixels (weights sum to H W)
        wts = [mi.TensorXf(np.ascontiguousarray((m * (m.size / max(float(m.sum()), 1e-12)))[..., None]
                                                .astype(np.float32))) for m in masks]

    # LargeSteps on the positions; Adam(uniform) on the latent u
    weight = None
    if config.visibility_weight:
        n_in = vertex_normals(v0, f, default=(0.0, 0.0, 0.0))
        best = np.zeros(V)
        for cam in cameras:
            vis, _, w2 = visible_vertices(scene, cam, v0, n_in)
            best = np.maximum(best, np.sqrt(w2))  # cos of the viewing angle where visible
        weight = np.clip((best - 0.2) / 0.4, 0.0, 1.0)
    par = MeshParametrization(v0, f, config.lambda_, normal_only=config.normal_only,
                              displacement=config.displacement, fixed=fixed, weight=weight)
    init = par.initial()
    opt = mi.ad.Adam(lr=float(config.lr), uniform=bool(config.adam_uniform))
    opt["u"] = init["u"]
    opt_a = mi.ad.Adam(lr=float(config.albedo_lr))
    opt_a["a"] = mi.Float((alb0 / alb_scale).astype(np.float32).ravel())
    opt_d = None
    if config.displacement:
        opt_d = mi.ad.Adam(lr=float(config.lr))
        opt_d["d"] = init["d"]
    idx3 = mi.UInt(np.repeat(np.arange(Vs, dtype=np.uint32), 3))
    sub_terms = [(mi.UInt((3 * np.repeat(sub_idx[:, m], 3) + np.tile([0, 1, 2], Vs)).astype(np.uint32)),
                  mi.Float(np.repeat(sub_w[:, m], 3).astype(np.float32))) for m in range(sub_idx.shape[1])]

    def positions():
        return par.positions(opt["u"], opt_d["d"] if opt_d is not None else None)

    def render_positions():
        v = positions()
        if config.albedo_subdiv == 0:
            return v
        out = dr.gather(mi.Float, v, sub_terms[0][0]) * sub_terms[0][1]
        for ii, ww in sub_terms[1:]:
            out += dr.gather(mi.Float, v, ii) * ww
        return out

    def albedo3():
        a = dr.maximum(opt_a["a"], 0.0) * alb_scale
        if mono:
            return dr.gather(mi.Float, a, idx3)
        return a

    rng = np.random.default_rng(config.seed)
    losses: list[float] = []
    elapsed: list[float] = []
    stopped = "iterations"
    it_range = range(int(config.iterations))
    bar = _progress(it_range, desc="inverse render", total=int(config.iterations), disable=not progress)
    n_views = K if config.views_per_iter is None else min(K, int(config.views_per_iter))
    for it in bar:
        if config.time_budget_s is not None and time.perf_counter() - t0 >= config.time_budget_s:
            stopped = "time_budget"
            break
        geom_step = it >= config.albedo_warmup or not config.optimize_albedo
        params["mesh.vertex_positions"] = render_positions() if geom_step else dr.detach(render_positions())
        params["mesh.vertex_albedo"] = albedo3() if config.optimize_albedo else dr.detach(albedo3())
        params.update()
        views = np.arange(K) if n_views == K else np.sort(rng.choice(K, n_views, replace=False))
        loss = mi.Float(0.0)
        for k in views:
            img = mi.render(scene, params, sensor=int(k), spp=config.spp,
                            seed=config.seed + 7919 * it + 104729 * int(k))
            diff = img[..., :C] / scale - tgt[k]
            err = dr.abs(diff) if config.loss == "l1" else dr.square(diff)
            if wts is not None:
                err = err * wts[k]
            loss += dr.mean(err, axis=None) / len(views)
        dr.backward(loss)
        losses.append(float(np.asarray(loss).ravel()[0]))
        elapsed.append(time.perf_counter() - t0)
        if geom_step:
            opt.step()
            if opt_d is not None:
                opt_d.step()
        if config.optimize_albedo:
            opt_a.step()
    v_out = positions()
    v_final = np.asarray(dr.detach(v_out), dtype=np.float64).reshape(V, 3)
    if fixed is not None:
        v_final[fixed] = v0[fixed]
    disp = np.zeros(V)
    if opt_d is not None:
        disp = par.displacement(opt_d["d"])
    a = np.asarray(dr.detach(dr.maximum(opt_a["a"], 0.0)), dtype=np.float64) * alb_scale
    a = a.reshape(Vs)[:V] if mono else a.reshape(Vs, 3)[:V]
    del scene, params
    return RefineResult(vertices=v_final, losses=np.asarray(losses, dtype=np.float64),
                        seconds=float(time.perf_counter() - t0), iterations=len(losses), albedo=a,
                        displacement_m=disp, stopped=stopped,
                        elapsed=np.asarray(elapsed, dtype=np.float64), config=config)
