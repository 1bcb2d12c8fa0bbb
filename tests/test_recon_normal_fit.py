"""The mesh fitted to a gradient capture's photometric normals (vhr.recon.inverse.refine_normals)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vhr.errors import InputError
from vhr.mesh import Material, RenderPart, vertex_normals
from vhr.recon import inverse as inv
from vhr.recon.correspond import rasterize
from vhr.recon.inverse.normal_fit import triangle_samples
from vhr.stage.camera import Camera
from vhr.stage.patterns import GRADIENT_AXES, gradient
from vhr.stage.presets import load_stage


def _cameras(res: int) -> list[Camera]:
    return [Camera.look_at(f"c{i}", [0.6 * np.sin(np.radians(a)), 0.1 * i, 0.6 * np.cos(np.radians(a))], [0, 0, 0],
                           width=res, height=res, fov_deg=26.0, mono=True) for i, a in enumerate([-35, 0, 35])]


def _sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _analytic_pairs(v, f, cams, specular: float = 1.0) -> dict:
    """Noise-free gradient pairs of the mesh (v, f) by its smooth normals: the cross images
    hold half of a Lambertian surface's ``1/2 + n_i/3`` (Ma et al. 2007 eq. 3), the parallel
    ones add a mirror lobe ``specular (1 + r_i) / 2`` about the reflection vector r."""
    n_v = vertex_normals(v, f)
    out: dict = {}
    for cam in cams:
        r = rasterize(cam, v, f)
        n = r.interpolate(n_v, f)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        P = r.interpolate(v, f)
        to_cam = cam.center[None, None] - P
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=-1, keepdims=True), 1e-12)
        refl = 2.0 * np.sum(n * to_cam, -1, keepdims=True) * n - to_cam
        for k, a in enumerate(GRADIENT_AXES):
            d = np.ones(r.face.shape) if a == "full" else 0.5 + n[..., k] / 3.0
            s = np.ones(r.face.shape) if a == "full" else (1.0 + refl[..., k]) / 2.0
            cross = np.where(r.mask, 0.5 * d, 0.0).astype(np.float32)
            out.setdefault((a, "cross"), {})[cam.name] = cross
            out.setdefault((a, "parallel"), {})[cam.name] = (cross + np.where(r.mask, specular * s, 0.0)
                                                             ).astype(np.float32)
    return out


def test_triangle_samples_cover_the_triangle_evenly():
    for level in (1, 2, 3):
        b = triangle_samples(level)
        assert b.shape == (level * level, 3) and np.allclose(b.sum(1), 1.0) and (b > 0).all()
        assert np.allclose(b.mean(0), 1 / 3)


@pytest.mark.parametrize("source", ["diffuse", "specular"])
def test_refine_normals_recovers_a_smooth_bump(source):
    v_gt, f = _sphere()
    cams = _cameras(96)
    pairs = _analytic_pairs(v_gt, f, cams)
    start = v_gt + inv.smooth_offsets(v_gt, f, 3e-3, seed=2, wavelength_m=0.06)
    seen = v_gt[:, 2] > 0.04
    cfg = inv.NormalFitConfig(source=source, cutoff_mm=2000.0, iterations=6)
    r = inv.refine_normals(start, f, cams, pairs, cfg, progress=False)
    e0 = inv.geometry_errors_mm(start, v_gt, f, seen)["median_mm"]
    e1 = inv.geometry_errors_mm(r.vertices, v_gt, f, seen)["median_mm"]
    assert e1 < 0.4 * e0, (e0, e1)   # 2.05 -> 0.64 mm when written (what is left: the offsets' local mean)
    assert r.residual_deg.shape == (6,) and r.residual_deg[-1] < 1.0 < r.residual_deg[0]
    assert (r.target_weight > 0).sum() > 100 and r.samples.shape == (len(f),)
    # it moves along the normals only: no vertex slides by more than a fraction of its motion
    n0 = vertex_normals(start, f)
    dv = r.vertices - start
    tang = np.linalg.norm(dv - np.sum(dv * n0, 1, keepdims=True) * n0, axis=1)
    assert np.median(tang) < 0.2 * np.median(np.linalg.norm(dv, axis=1))


def test_refine_normals_keeps_the_truth_and_fixed_vertices():
    v_gt, f = _sphere()
    cams = _cameras(96)
    pairs = _analytic_pairs(v_gt, f, cams)
    fixed = v_gt[:, 1] > 0.05
    r = inv.refine_normals(v_gt, f, cams, pairs, inv.NormalFitConfig(iterations=3), fixed=fixed, progress=False)
    assert np.array_equal(r.vertices[fixed], v_gt[fixed])
    assert inv.geometry_errors_mm(r.vertices, v_gt, f, v_gt[:, 2] > 0.04)["median_mm"] < 0.1


def test_refine_normals_on_a_rendered_capture():
    """A real polarized render (vhr.render.polarized: diffuse sphere, 3 views at 64 px) gives
    the diffuse normals that bring a bumped start back towards the sphere."""
    from vhr.render.polarized import PolarizedSettings, render_polarized

    v_gt, f = _sphere()
    d = v_gt / 0.1
    uv = np.c_[np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi) + 0.5, np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi]
    part = RenderPart("sphere", v_gt, f, uv, None, Material(kind="diffuse", albedo=np.full((8, 8, 3), 0.5,
                                                                                             np.float32)))
    dome = load_stage("capture-sphere")
    cams = _cameras(64)
    s = PolarizedSettings(spp=16, seed=3, sampler="multijitter")
    pairs = {(a, "cross"): {c.name: render_polarized([part], dome, gradient(dome, a), c, s).cross for c in cams}
             for a in GRADIENT_AXES}
    start = v_gt + inv.smooth_offsets(v_gt, f, 3e-3, seed=2, wavelength_m=0.06)
    seen = v_gt[:, 2] > 0.04
    r = inv.refine_normals(start, f, cams, pairs, inv.NormalFitConfig(cutoff_mm=2000.0, iterations=6),
                           progress=False)
    e0 = inv.geometry_errors_mm(start, v_gt, f, seen)["median_mm"]
    e1 = inv.geometry_errors_mm(r.vertices, v_gt, f, seen)["median_mm"]
    assert e1 < 0.6 * e0, (e0, e1)


def test_refine_normals_bad_input():
    v, f = _sphere()
    cams = _cameras(32)
    pairs = _analytic_pairs(v, f, cams)
    cross_only = {k: x for k, x in pairs.items() if k[1] == "cross"}
    inv.refine_normals(v, f, cams, cross_only, inv.NormalFitConfig(iterations=1), progress=False)   # diffuse: enough
    with pytest.raises(InputError, match=r"lacks the polarized pair \(x, parallel\)"):
        inv.refine_normals(v, f, cams, cross_only, inv.NormalFitConfig(source="specular"), progress=False)
    small = {k: {c: x[:16, :16] for c, x in d.items()} for k, d in pairs.items()}
    with pytest.raises(InputError, match=r"x_cross/c0 is \(16, 16\), its camera \(32, 32\)"):
        inv.refine_normals(v, f, cams, small, progress=False)
    with pytest.raises(InputError, match="camera 'c0' has no x_cross image"):
        inv.refine_normals(v, f, cams, {k: {c: x for c, x in d.items() if c != "c0"} for k, d in pairs.items()},
                           progress=False)
    with pytest.raises(InputError, match="'source'"):
        inv.NormalFitConfig(source="both")
    with pytest.raises(InputError, match="'cutoff_mm'"):
        inv.NormalFitConfig(cutoff_mm=0)
    with pytest.raises(InputError, match="'fixed'"):
        inv.refine_normals(v, f, cams, pairs, fixed=np.zeros(3, bool), progress=False)
