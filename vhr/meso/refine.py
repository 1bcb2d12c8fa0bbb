"""Photometric refinement of an inferred displacement map in Mitsuba (seed ch. 4 with the
design card's "displacement maps as differentiable Mitsuba parameters").

The network's output (a torch tensor, mm) is turned into the subject's tangent-space
normal map by torch (:func:`normal_map_torch`, the same formula as
:func:`vhr.subject.skin.normal_map`: per-texel tangent lengths and handedness of the
template's UV atlas) and handed to Dr.Jit through ``@dr.wrap(source="torch",
target="drjit")``: inside, the map becomes the ``normalmap`` BSDF's texture of the head
(``part_head.bsdf.normalmap.data``), Mitsuba renders a view with ``prb`` (direct light
only) under the flat-lit stage (:func:`vhr.meso.dataset.stage_environment`, the light of
the dataset), and the L2 loss against the captured view goes back to torch, where Adam
updates the displacement texels of the evaluated window (the rest stays as given).

Known: the subject's base mesh, albedo, roughness and the light (the refinement asks
whether multi-view shading can correct the inferred geometry, not whether it can also
separate albedo from shading). Unknown: the displacement.

Known to fall short: on the rendered subjects the loss barely separates the exact map from
the network's (the shading the stage light gives the displacement's slopes is below the
albedo's and the renders' Monte Carlo noise), so Adam's steps follow the noise and the
refinement does not lower the error; :func:`measure` (``vhr meso refine``) scores it before
and after. ``reference`` reports the exact map's loss with the same samples for that reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

import vhr.subject as vs
from vhr import backend
from vhr.errors import check, check_int
from vhr.meso.dataset import load_split, stage_environment
from vhr.meso.emboss import _neighbours
from vhr.meso.metrics import metrics, pool
from vhr.meso.model import load_model
from vhr.meso.texture2disp import _torch
from vhr.progress import progress
from vhr.render.envmap import mitsuba_envmap
from vhr.render.olat import render_envmap
from vhr.render.scene import build_scene
from vhr.stage.presets import load_rig
from vhr.subject.skin import skin_raster, surface_maps, tangent_frame


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_displacement`.

    iterations: Adam steps; lr: Adam's step (mm per step, about); spp: samples per pixel of
    each differentiable render; views_per_iter: views rendered per step (a random subset;
    None = all); prior: weight of ``mean((D - D0)^2) / (0.01 mm)^2`` that keeps the map near
    the network's (0 = none); coarse: the correction is optimized on a grid ``coarse`` times
    coarser than the texels and upsampled bilinearly (pools the noisy per-texel gradients;
    1 = per texel); seed: sampler and view-subset seed.
    """

    iterations: int = 20
    lr: float = 0.005
    spp: int = 4
    views_per_iter: int | None = 4
    prior: float = 0.0
    coarse: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        w = "meso RefineConfig()"
        check_int(self.iterations, w, "iterations", 0)
        check(np.isfinite(self.lr) and self.lr > 0, w, "lr", "> 0", self.lr)
        check_int(self.spp, w, "spp", 1)
        check(self.views_per_iter is None or self.views_per_iter >= 1, w, "views_per_iter", "None or >= 1",
              self.views_per_iter)
        check(np.isfinite(self.prior) and self.prior >= 0, w, "prior", ">= 0", self.prior)
        check_int(self.coarse, w, "coarse", 1)


@dataclass(frozen=True, eq=False)
class RefineResult:
    """displacement_mm: (H, W) the refined map; losses: (N,) per step; seconds: wall time;
    loss_start / loss_reference: the loss over every view of the initial map and of
    ``reference`` (e.g. the exact map) with the same samples (NaN without a reference)."""

    displacement_mm: np.ndarray
    losses: np.ndarray
    seconds: float
    loss_start: float = float("nan")
    loss_reference: float = float("nan")


class _AtlasFrame:
    """The constants of :func:`vhr.subject.skin.normal_map` at one atlas resolution."""

    def __init__(self, res: int):
        self.lu, self.lv, self.hand = tangent_frame(res)
        self.mask = surface_maps(res).mask
        near = skin_raster(res).nearest
        self.nearest = (near[0] * res + near[1]).ravel()
        self.res = res


def normal_map_torch(disp, frame: _AtlasFrame):
    """(H, W) torch displacement (mm) -> (H, W, 3) encoded normal map in [0, 1], the torch
    twin of :func:`vhr.subject.skin.normal_map` (differentiable)."""
    torch = _torch()
    H, W = disp.shape
    check((H, W) == (frame.res, frame.res), "normal_map_torch()", "disp", f"a ({frame.res}, {frame.res}) map",
          tuple(disp.shape))
    dt, dev = disp.dtype, disp.device
    t = lambda a: torch.as_tensor(a, dtype=dt, device=dev)  # noqa: E731

    def grad(h, axis):   # numpy.gradient's scheme (central inside, one-sided at the borders)
        lo, hi, d = _neighbours(h.shape[axis])
        lo, hi, d = torch.as_tensor(lo, device=dev), torch.as_tensor(hi, device=dev), t(d)
        if axis == 1:
            return (h[:, hi] - h[:, lo]) / d[None, :]
        return (h[hi, :] - h[lo, :]) / d[:, None]

    su = grad(disp, 1) / t(frame.lu)
    sv = -grad(disp, 0) / t(frame.lv)
    n = torch.stack([-su, -sv * t(frame.hand), torch.ones_like(disp)], dim=-1)
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=dt, device=dev)
    n = torch.where(t(frame.mask)[..., None] > 0, n, up)
    n = n.reshape(-1, 3)[torch.as_tensor(frame.nearest, device=dev)].reshape(H, W, 3)
    return (n + 1) * 0.5


def refine_displacement(subject, disp0_mm: np.ndarray, cameras: Sequence, images: Sequence[np.ndarray],
                        window: tuple[int, int, int] | None = None, config: RefineConfig = RefineConfig(),
                        reference: np.ndarray | None = None, show_progress: bool = True) -> RefineResult:
    """Refine ``disp0_mm`` ((H, W) mm, the subject's atlas) so that Mitsuba renders of the
    subject (its own albedo and base mesh, the stage light) match ``images`` ((H_k, W_k, 3)
    linear renders of ``cameras``). Only the texels of ``window`` = (row0, col0, side)
    change (None: all). ``reference``: a map whose loss is reported next to the initial
    one's, with the same Monte Carlo samples (how far the loss can see the difference).
    See the module docstring."""
    import drjit as dr  # lazy with Mitsuba: vhr.backend picks the variant first


    torch = _torch()
    mi = backend.init()
    where = "refine_displacement()"
    t0 = time.perf_counter()
    d0 = np.asarray(disp0_mm, np.float32)
    res = subject.skin.res
    check(d0.shape == (res, res) and np.isfinite(d0).all(), where, "disp0_mm",
          f"a finite ({res}, {res}) map (the subject's texture resolution)", d0.shape)
    cams = list(cameras)
    imgs = [np.asarray(im, np.float32) for im in images]
    check(len(cams) >= 1 and len(imgs) == len(cams), where, "images", f"one image per camera ({len(cams)})",
          len(imgs))
    for k, (im, c) in enumerate(zip(imgs, cams)):
        check(im.shape == (c.height, c.width, 3), where, f"images[{k}]", f"an ({c.height}, {c.width}, 3) image",
              im.shape)
    r0, c0, side = window if window is not None else (0, 0, res)

    extra = {f"sensor_{k:02d}": c.to_mitsuba(spp=config.spp, seed=config.seed) for k, c in enumerate(cams) if k}
    scene, _ = build_scene(subject.render_parts(), cams[0], envmap=mitsuba_envmap(stage_environment()),
                           integrator={"type": "prb", "max_depth": 2, "hide_emitters": True}, spp=config.spp,
                           seed=config.seed, extra=extra)
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith("bsdf.normalmap.data") and k.startswith(("part_head", "part_mouth"))]
    check(len(keys) >= 1, where, "subject", "a subject rendered with a normal map (render_parts())", list(params.keys())[:4])
    params.keep(keys)
    targets = [mi.TensorXf(im) for im in imgs]
    scale = float(np.mean([im.mean() for im in imgs]))
    frame = _AtlasFrame(res)

    @dr.wrap(source="torch", target="drjit")
    def render_loss(nm, k, seed):
        for key in keys:
            params[key] = nm
        params.update()
        img = mi.render(scene, params, sensor=int(k), spp=int(config.spp), seed=int(seed))
        return dr.mean(dr.square((img[..., :3] - targets[int(k)]) / scale), axis=None)

    D0 = torch.as_tensor(d0, dtype=torch.float32)
    nc = max(1, -(-side // int(config.coarse)))
    coarse = torch.zeros((1, 1, nc, nc), dtype=torch.float32, requires_grad=True)
    opt = torch.optim.Adam([coarse], lr=float(config.lr))

    def correction():
        if nc == side:
            return coarse[0, 0]
        return torch.nn.functional.interpolate(coarse, size=(side, side), mode="bilinear", align_corners=False)[0, 0]

    rng = np.random.default_rng(config.seed)
    K = len(cams)
    nv = K if config.views_per_iter is None else min(K, int(config.views_per_iter))
    def full_loss(d):   # every view, fixed seeds: common random numbers between maps
        with torch.no_grad():
            nm = normal_map_torch(torch.as_tensor(np.asarray(d, np.float32)), frame).flip(0).contiguous()
            return float(sum(render_loss(nm, k, config.seed + 31 * k) for k in range(K)) / K)

    l_start = full_loss(d0) if reference is not None else float("nan")
    l_ref = full_loss(reference) if reference is not None else float("nan")
    losses = []
    for it in progress(range(int(config.iterations)), desc="refine displacement", disable=not show_progress):
        opt.zero_grad()
        D = D0.clone()
        delta = correction()
        D[r0:r0 + side, c0:c0 + side] = D0[r0:r0 + side, c0:c0 + side] + delta
        nm = normal_map_torch(D, frame).flip(0).contiguous()   # Mitsuba's bitmap rows start at v = 0
        views = np.arange(K) if nv == K else np.sort(rng.choice(K, nv, replace=False))
        loss = sum(render_loss(nm, int(k), config.seed + 7919 * it + 104729 * int(k)) for k in views) / len(views)
        if config.prior > 0:
            loss = loss + config.prior * torch.mean(delta ** 2) / 1e-4
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    out = d0.copy()
    with torch.no_grad():
        out[r0:r0 + side, c0:c0 + side] += correction().numpy()
    return RefineResult(out, np.asarray(losses), time.perf_counter() - t0, l_start, l_ref)


def render_targets(subject, cameras: Sequence, spp: int = 16, seed: int = 1000) -> list[np.ndarray]:
    """(H, W, 3) renders of ``subject`` (its exact normal-mapped detail) under the stage light:
    the multi-view images a refinement is scored against (the dataset's own renders)."""
    parts, env = subject.render_parts(), stage_environment()
    return [render_envmap(parts, c, env, spp=spp, seed=seed + k, sampler="multijitter")
            for k, c in enumerate(cameras)]


def measure(ds, model_path, sample: str, *, views: Sequence[int] | None = None, width: int | None = None,
            target_spp: int | None = None, config: RefineConfig = RefineConfig(), show_progress: bool = True) -> dict:
    """Refine a trained model's prediction of one dataset sample and score both against the
    exact displacement (the evaluation's window and :mod:`vhr.meso.metrics`).

    views, width, target_spp: the rig's cameras, image width and the targets' samples per
    pixel (default: the dataset's own settings). Returns ``{"before": pooled metrics,
    "after": ..., "zero": ..., "refined": (side, side) map, "losses": (N,), "seconds": s,
    "loss_start", "loss_exact": the loss of the prediction and of the exact map}``."""
    where = "meso refine"
    entries = {e["name"]: e for e in ds.entries("train") + ds.entries("test")}
    check(sample in entries, where, "--sample", f"one of {sorted(entries)}", sample)
    model = load_model(model_path)
    window = tuple(int(x) for x in model.meta["window"]) if "window" in model.meta else None
    split = "test" if sample in ds.names("test") else "train"
    data = load_split(ds, split, int(model.output_size // model.input_size), window=window)
    i = data["name"].index(sample)
    r0, c0, side = data["window"]
    pred = model.predict(data["tex_in"][i])
    e = entries[sample]
    subj = vs.make(int(e["seed"]), e["expression"], ds.res)
    st = ds.manifest["settings"]
    cams = load_rig(st["rig"], width=int(width or st["width"]))
    views = st.get("cameras") if views is None else views
    if views is not None:
        check(all(0 <= v < len(cams) for v in views), where, "--views", f"indices below {len(cams)}", list(views))
        cams = [cams[v] for v in views]
    imgs = render_targets(subj, cams, spp=int(target_spp or st["spp"]))
    d0 = np.zeros_like(subj.skin.displacement_mm)
    d0[r0:r0 + side, c0:c0 + side] = pred
    res = refine_displacement(subj, d0, cams, imgs, window=(r0, c0, side), config=config,
                              reference=subj.skin.displacement_mm, show_progress=show_progress)
    after = res.displacement_mm[r0:r0 + side, c0:c0 + side]
    tm, ares = data["mm_per_texel"], data["atlas_res"]
    return {"before": pool([metrics(pred, data, i, ares, tm)]),
            "after": pool([metrics(after, data, i, ares, tm)]),
            "zero": pool([metrics(np.zeros_like(pred), data, i, ares, tm)]),
            "refined": after, "losses": res.losses, "seconds": res.seconds, "loss_start": res.loss_start,
            "loss_exact": res.loss_reference}
