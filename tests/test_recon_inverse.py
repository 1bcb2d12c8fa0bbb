"""Inverse-rendering refinement (vhr.recon.inverse) on a small synthetic case."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vhr.errors import InputError
from vhr.mesh import Material, RenderPart, surface_distance, vertex_normals
from vhr.recon import inverse as inv
from vhr.stage import patterns as P
from vhr.stage.camera import Camera
from vhr.stage.presets import load_stage


def _cameras(res: int = 64) -> list[Camera]:
    return [Camera.look_at(f"c{i}", [0.6 * np.sin(np.radians(a)), 0.1 * i, 0.6 * np.cos(np.radians(a))], [0, 0, 0],
                           width=res, height=res, fov_deg=26.0, mono=True) for i, a in enumerate([-35, 0, 35])]


@pytest.fixture(scope="module")
def sphere_case():
    """A 10 cm textured sphere in the ch. 3 capture sphere under flat blue light, 3 mono views at 64 px,
    rendered by vhr.render (disk LEDs, principled-free diffuse), and a perturbed start: 5 % smaller
    plus a smooth 2 mm normal offset."""
    import vhr.render as R

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    v_gt, f = np.asarray(m.vertices), np.asarray(m.faces)
    d = v_gt / 0.1
    uv = np.c_[np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi) + 0.5, np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi]
    yy, xx = np.mgrid[0:128, 0:128] / 128
    tex = 0.35 + 0.25 * (np.sin(2 * np.pi * 6 * xx) * np.sin(2 * np.pi * 4 * yy) > 0)
    tex = np.repeat(tex[..., None], 3, axis=2).astype(np.float32)
    part = RenderPart("sphere", v_gt, f, uv, None, Material(kind="diffuse", albedo=tex))
    dome = load_stage("capture-sphere")
    pat = P.flat(dome, "blue")
    cams = _cameras()
    imgs = [R.render_patterns([part], dome, c, [pat], spp=16, show_progress=False)[0][..., 2] for c in cams]
    start = v_gt * 0.95 + inv.smooth_offsets(v_gt, f, 2e-3, seed=1, wavelength_m=0.15)
    seen = v_gt[:, 2] > 0.02  # the cameras look at the front (+Z) half
    return dict(v_gt=v_gt, f=f, dome=dome, pat=pat, cams=cams, imgs=imgs, start=start, seen=seen)


def test_refine_lowers_loss_and_geometric_error(sphere_case):
    c = sphere_case
    cfg = inv.RefineConfig(iterations=16, lr=2e-3, spp=4, albedo_warmup=3, albedo_subdiv=0)
    r = inv.refine(c["start"], c["f"], c["cams"], c["imgs"], c["dome"], c["pat"], cfg, progress=False)
    assert r.vertices.shape == c["v_gt"].shape and r.vertices.dtype == np.float64
    assert r.iterations == 16 and r.losses.shape == (16,) and r.stopped == "iterations"
    assert r.albedo.shape == (len(c["v_gt"]),) and np.all(r.albedo >= 0)
    assert r.elapsed.shape == (16,) and r.seconds >= r.elapsed[-1] > 0
    assert r.losses[-3:].mean() < 0.75 * r.losses[:3].mean(), r.losses
    e0 = inv.geometry_errors_mm(c["start"], c["v_gt"], c["f"], c["seen"])
    e1 = inv.geometry_errors_mm(r.vertices, c["v_gt"], c["f"], c["seen"])
    assert e1["median_mm"] < 0.6 * e0["median_mm"], (e0, e1)
    assert e1["corr_median_mm"] < 0.6 * e0["corr_median_mm"], (e0, e1)


def test_baseline_time_budget_fixed_vertices_displacement(sphere_case):
    c = sphere_case
    fixed = c["v_gt"][:, 1] > 0.05
    cfg = inv.RefineConfig(iterations=5, lr=2e-3, spp=2, albedo_warmup=0, displacement=True, albedo_subdiv=1)
    r = inv.largesteps_baseline(c["start"], c["f"], c["cams"][:2], c["imgs"][:2], c["dome"], c["pat"], seconds=3.0,
                                config=cfg, fixed=fixed, progress=False)
    assert r.stopped == "time_budget" and 1 <= r.iterations < 100000
    assert r.config.time_budget_s == 3.0 and r.seconds >= 3.0
    assert r.displacement_m.shape == (len(fixed),) and np.all(r.displacement_m[fixed] == 0)
    np.testing.assert_array_equal(r.vertices[fixed], c["start"][fixed])
    assert np.abs(r.vertices[~fixed] - c["start"][~fixed]).max() > 0


def test_rgb_images_under_blue_light(sphere_case):
    c = sphere_case
    rgb = [np.stack([np.zeros_like(im), np.zeros_like(im), im], axis=-1) for im in c["imgs"][:1]]
    cfg = inv.RefineConfig(iterations=2, spp=2, albedo_warmup=1, max_width=32)  # 64 -> 32 px
    r = inv.refine(c["start"], c["f"], c["cams"][:1], rgb, c["dome"], c["pat"], cfg, progress=False)
    assert r.albedo.shape == (len(c["start"]), 3) and np.all(r.albedo[:, :2] == 0)
    assert 0.05 < np.median(r.albedo[:, 2]) < 5 and np.isfinite(r.losses).all()


def test_parametrization_matches_finite_differences():
    """The custom part of the gradient path (LargeSteps solve, projection on the normals,
    displacement, fixed mask) against central differences of a linear functional."""
    import drjit as dr
    import mitsuba as mi

    from vhr import backend

    backend.init()
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    v0, f = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(0)
    fixed = rng.random(len(v0)) < 0.2
    weight = rng.uniform(0.0, 1.0, len(v0))
    par = inv.MeshParametrization(v0, f, lambda_=10.0, normal_only=True, displacement=True, fixed=fixed,
                                  weight=weight)
    init = par.initial()
    np.testing.assert_allclose(np.asarray(par.positions(init["u"], init["d"])).reshape(-1, 3), v0, atol=1e-5)
    w = mi.Float(rng.normal(size=3 * len(v0)).astype(np.float32))
    for key in ("u", "d"):
        base = {k: mi.Float(np.asarray(x)) for k, x in init.items()}
        x = base[key]
        dr.enable_grad(x)
        J = dr.sum(par.positions(base["u"], base["d"]) * w)
        dr.backward(J)
        g = np.asarray(dr.grad(x), dtype=np.float64)
        dirn = rng.normal(size=len(g)).astype(np.float32)
        eps = 1e-2

        def J_at(s, key=key, dirn=dirn, base=base):
            lat = dict(base)
            lat[key] = mi.Float(np.asarray(dr.detach(base[key])) + s * dirn)
            return float(np.asarray(dr.sum(par.positions(lat["u"], lat["d"]) * w))[0])

        fd = (J_at(eps) - J_at(-eps)) / (2 * eps)
        an = float(g @ dirn)
        assert abs(fd - an) <= 2e-3 * max(1.0, abs(an)), (key, fd, an)
    # motion only along the initial normals, none at fixed vertices
    u = mi.Float(np.asarray(init["u"]) + rng.normal(size=3 * len(v0)).astype(np.float32) * 1e-2)
    v = np.asarray(par.positions(u, init["d"]), dtype=np.float64).reshape(-1, 3)
    dv = v - v0
    n0 = vertex_normals(v0, f, default=(0.0, 0.0, 0.0))
    tang = dv - n0 * np.einsum("ij,ij->i", dv, n0)[:, None]
    assert np.abs(tang).max() < 1e-5 and np.abs(dv[~fixed]).max() > 1e-4
    np.testing.assert_allclose(dv[fixed], 0.0, atol=1e-7)


def test_midpoint_subdivision_keeps_the_surface():
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    fs, idx, w = inv.midpoint_subdivision(f, len(v), 2)
    vs = np.einsum("jm,jmk->jk", w, v[idx])
    assert fs.shape == (16 * len(f), 3) and idx.shape[1] == 3  # a midpoint of midpoints mixes 3 vertices
    np.testing.assert_allclose(w.sum(1), 1.0)
    np.testing.assert_allclose(vs[: len(v)], v)
    assert surface_distance(vs, v, f).max() < 1e-9  # on the input's triangles
    assert len(vs) == len(trimesh.Trimesh(vs, fs, process=True).vertices)  # no duplicates


def test_pattern_envmap_keeps_led_power():
    from vhr.render.envmap import integral

    dome = load_stage("capture-sphere")
    pat = P.flat(dome, "blue")
    env = inv.pattern_envmap(dome, pat, 64)
    want = pat.weights[dome.active_leds].sum(0) * dome.led_radiance * dome.led_solid_angle
    np.testing.assert_allclose(integral(env), want, rtol=1e-3, atol=1e-9)
    assert env[..., :2].max() == 0.0


def test_geometry_errors_and_surface_distance():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    e = inv.geometry_errors_mm(v * 1.01, v, f)
    assert abs(e["corr_median_mm"] - 1.0) < 1e-6 and 0.9 < e["median_mm"] <= 1.0 + 1e-6
    # sliding along the surface: correspondence error, no surface error
    n = vertex_normals(v, f, default=(0.0, 0.0, 0.0))
    t = np.cross(n, [0.0, 1.0, 0.0])
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    vs = v + 1e-3 * t
    vs = vs / np.linalg.norm(vs, axis=1, keepdims=True) * 0.1
    e = inv.geometry_errors_mm(vs, v, f)
    assert e["median_mm"] < 0.2 and e["corr_median_mm"] > 0.8


def test_bad_input_raises_input_error(sphere_case):
    c = sphere_case
    args = (c["start"], c["f"], c["cams"], c["imgs"], c["dome"], c["pat"])

    def call(i, value, **kw):
        a = list(args)
        a[i] = value
        return inv.refine(*a, progress=False, **kw)

    with pytest.raises(InputError, match="'images'"):
        call(3, c["imgs"][:2])  # 2 images for 3 cameras
    with pytest.raises(InputError, match=r"'images\[1\]'"):
        call(3, [c["imgs"][0], c["imgs"][1][:32], c["imgs"][2]])
    with pytest.raises(InputError, match="'images'"):
        call(3, [c["imgs"][0], np.zeros((64, 64, 3), np.float32), c["imgs"][2]])
    with pytest.raises(InputError, match="'vertices'"):
        call(0, c["start"][:, :2])
    with pytest.raises(InputError, match="'faces'"):
        call(1, c["f"] + len(c["start"]))
    with pytest.raises(InputError, match="'cameras'"):
        call(2, [])
    with pytest.raises(InputError, match="'pattern'"):
        call(5, P.flat(load_stage("ndt-931"), "blue"))
    with pytest.raises(InputError, match="'fixed'"):
        call(0, c["start"], fixed=np.zeros(3, bool))
    with pytest.raises(InputError, match="'spp'"):
        inv.RefineConfig(spp=0)
    with pytest.raises(InputError, match="'integrator'"):
        inv.RefineConfig(integrator="path_tracer")
    with pytest.raises(InputError, match="'seconds'"):
        inv.largesteps_baseline(*args, seconds=0.0)
    msg = ""
    try:
        call(3, c["imgs"][:2])
    except InputError as e:
        msg = str(e)
    assert "\n" not in msg and msg.startswith("refine():")


def test_region_masks_cover_region_away_from_silhouettes(sphere_case):
    c = sphere_case
    region = c["v_gt"][:, 2] > 0.03
    ms = inv.region_masks(c["v_gt"], c["f"], c["cams"], region, erode_px_512=16.0)  # 2 px at 64 px
    from vhr.recon.correspond import rasterize

    for cam, m in zip(c["cams"], ms):
        assert m.shape == (cam.height, cam.width) and m.dtype == np.float32 and set(np.unique(m)) <= {0.0, 1.0}
        r = rasterize(cam, c["v_gt"], c["f"])
        on = m > 0
        assert on.sum() > 50
        # every masked pixel shows a region triangle, and no masked pixel touches the background
        assert region[c["f"][r.face[on]]].all()
        bg = ~r.mask
        near_bg = np.zeros_like(bg)
        for dy in (-2, -1, 0, 1, 2):
            for dx in (-2, -1, 0, 1, 2):
                if dx * dx + dy * dy <= 4:   # the erosion's disk of radius 2
                    near_bg |= np.roll(np.roll(bg, dy, 0), dx, 1)
        assert not (on & near_bg).any()


def test_refine_masks_all_ones_is_unmasked_and_bad_masks_fail(sphere_case):
    c = sphere_case
    cfg = inv.RefineConfig(iterations=3, spp=2, albedo_warmup=1)
    args = (c["start"], c["f"], c["cams"], c["imgs"], c["dome"], c["pat"], cfg)
    r0 = inv.refine(*args, progress=False)
    r1 = inv.refine(*args, progress=False, masks=[np.ones_like(im) for im in c["imgs"]])
    np.testing.assert_allclose(r1.losses, r0.losses, rtol=1e-5)
    half = [np.ones_like(im) for im in c["imgs"]]
    for h in half:
        h[:, :32] = 0
    r2 = inv.refine(*args, progress=False, masks=half)
    assert not np.allclose(r2.losses, r0.losses)
    with pytest.raises(InputError, match="'masks'"):
        inv.refine(*args, progress=False, masks=half[:2])
    with pytest.raises(InputError, match=r"'masks\[0\]'"):
        inv.refine(*args, progress=False, masks=[np.ones((8, 8), np.float32)] + half[1:])
    with pytest.raises(InputError, match="'masks'"):
        inv.refine(*args, progress=False, masks=[np.zeros_like(h) for h in half])
