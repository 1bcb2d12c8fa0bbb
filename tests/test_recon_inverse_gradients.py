"""The refinement against the cross-polarized gradient capture (vhr.recon.inverse.refine_gradients)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vhr.errors import InputError
from vhr.mesh import Material, RenderPart
from vhr.recon import inverse as inv
from vhr.stage.camera import Camera
from vhr.stage.patterns import GRADIENT_AXES, gradient
from vhr.stage.presets import load_stage


def _cameras(res: int = 48) -> list[Camera]:
    return [Camera.look_at(f"c{i}", [0.6 * np.sin(np.radians(a)), 0.1 * i, 0.6 * np.cos(np.radians(a))], [0, 0, 0],
                           width=res, height=res, fov_deg=26.0, mono=True) for i, a in enumerate([-35, 0, 35])]


@pytest.fixture(scope="module")
def gradient_case():
    """A 10 cm diffuse sphere with a two-tone albedo in the capture sphere, its polarized gradient
    capture (cross images, vhr.render.polarized, 3 mono views at 48 px), and a start with a smooth
    4 mm normal offset of 20 cm wavelength."""
    from vhr.render.polarized import PolarizedSettings, render_polarized

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    v_gt, f = np.asarray(m.vertices), np.asarray(m.faces)
    d = v_gt / 0.1
    uv = np.c_[np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi) + 0.5, np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi]
    yy, xx = np.mgrid[0:64, 0:64] / 64
    tex = 0.35 + 0.25 * (np.sin(2 * np.pi * 3 * xx) > 0) + 0.0 * yy
    part = RenderPart("sphere", v_gt, f, uv, None, Material(kind="diffuse",
                                                             albedo=np.repeat(tex[..., None], 3, 2).astype(np.float32)))
    dome = load_stage("capture-sphere")
    cams = _cameras()
    s = PolarizedSettings(spp=36, seed=3, sampler="multijitter")
    pairs = {(a, "cross"): {c.name: render_polarized([part], dome, gradient(dome, a), c, s).cross for c in cams}
             for a in GRADIENT_AXES}
    start = v_gt + inv.smooth_offsets(v_gt, f, 4e-3, seed=1, wavelength_m=0.2)
    seen = v_gt[:, 2] > 0.02
    return dict(v_gt=v_gt, f=f, dome=dome, cams=cams, pairs=pairs, start=start, seen=seen)


def test_refine_gradients_lowers_error_without_recompiling(gradient_case):
    c = gradient_case
    log: list = []
    cfg = inv.RefineConfig(iterations=24, lr=5e-4, lambda_=5.0, spp=8, adam_uniform=True, views_per_iter=None,
                           integrator="prb", gradient_loss="ratio")
    r = inv.refine_gradients(c["start"], c["f"], c["cams"], c["pairs"], c["dome"], cfg, progress=False,
                             kernel_log=log)
    assert r.iterations == 24 and r.stopped == "iterations" and r.vertices.shape == c["v_gt"].shape
    assert r.albedo.shape == (len(c["v_gt"]),) and np.all(r.albedo >= 0)
    e0 = inv.geometry_errors_mm(c["start"], c["v_gt"], c["f"], c["seen"])
    e1 = inv.geometry_errors_mm(r.vertices, c["v_gt"], c["f"], c["seen"])
    assert e1["median_mm"] < 0.95 * e0["median_mm"], (e0, e1)   # 2.33 -> 2.00 mm when written
    # Dr.Jit kernel history: after the first iteration every kernel comes from the cache
    assert len(log) == 24 and all(n == 0 for n in log[1:]), log


def test_pyramid_and_displacement_last(gradient_case):
    c = gradient_case
    cfg = inv.RefineConfig(iterations=4, spp=2, views_per_iter=2, integrator="prb", pyramid=(24, 48),
                           displacement=True, gradient_loss="images")
    r = inv.refine_gradients(c["start"], c["f"], c["cams"], c["pairs"], c["dome"], cfg, progress=False)
    assert r.iterations == 4 and np.isfinite(r.losses).all()
    assert np.abs(r.displacement_m).max() > 0          # optimized at the last level
    assert np.abs(r.vertices - c["start"]).max() > 0


def test_bad_input(gradient_case):
    c = gradient_case
    no_z = {k: v for k, v in c["pairs"].items() if k[0] != "z"}
    with pytest.raises(InputError, match="'pairs'.*missing \\['z'\\]"):
        inv.refine_gradients(c["start"], c["f"], c["cams"], no_z, c["dome"], progress=False)
    small = dict(c["pairs"])
    small[("x", "cross")] = {k: v[:10] for k, v in small[("x", "cross")].items()}
    with pytest.raises(InputError, match="monochrome image"):
        inv.refine_gradients(c["start"], c["f"], c["cams"], small, c["dome"], progress=False)
    other = [Camera.look_at("other", [0, 0, 0.6], [0, 0, 0], width=48, height=48, fov_deg=26.0, mono=True)]
    with pytest.raises(InputError, match="lacks camera 'other'"):
        inv.refine_gradients(c["start"], c["f"], other, c["pairs"], c["dome"], progress=False)
    with pytest.raises(InputError, match="gradient_loss"):
        inv.RefineConfig(gradient_loss="normals")
    with pytest.raises(InputError, match="pyramid"):
        inv.RefineConfig(pyramid=(4, 64))


def test_evaluate_rejects_bad_capture_settings(tmp_path):
    from vhr.recon.evaluate import run

    with pytest.raises(InputError, match="capture"):
        run(tmp_path, fast=True, capture="sheets", printer=lambda *_: None)
    with pytest.raises(InputError, match="refine_budget"):
        run(tmp_path, fast=True, capture="gradients", refine_budget_s=0.0, printer=lambda *_: None)
    with pytest.raises(InputError, match="refine_budget"):
        run(tmp_path, fast=True, final_stage="refined", refine_budget_s=0.0, printer=lambda *_: None)
    with pytest.raises(InputError, match="gradient_refine"):
        run(tmp_path, fast=True, capture="gradients", gradient_method="lbfgs", printer=lambda *_: None)
    with pytest.raises(InputError, match="gradient_refine"):
        run(tmp_path, fast=True, gradient_method="render", printer=lambda *_: None)
    with pytest.raises(InputError, match="refine_unmasked"):
        run(tmp_path, fast=True, capture="gradients", refine_mask=False, printer=lambda *_: None)
