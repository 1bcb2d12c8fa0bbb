"""vhr.render.texture: UV rasterization, visibility and the multi-view texture blend.

The end-to-end check: a Lambertian UV sphere with a known checker albedo under flat light
(a uniform white environment, and the capture-sphere LEDs driven flat), seen by six of
the mvs-12 cameras; the extracted texture must be the albedo times one constant.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from vhr.errors import InputError  # noqa: E402
from vhr.mesh import Material, RenderPart  # noqa: E402
from vhr.render import raycast  # noqa: E402
from vhr.render import texture as tx  # noqa: E402


def uv_sphere(radius=0.1, nu=48, nv=24):
    """A lat-long sphere, seam vertices duplicated, v = 1 at the north pole (+Y)."""
    u = np.linspace(0, 1, nu + 1)
    v = np.linspace(0, 1, nv + 1)
    U, V = np.meshgrid(u, v)
    phi, th = 2 * np.pi * U, np.pi * (1 - V)
    P = np.stack([radius * np.sin(th) * np.sin(phi), radius * np.cos(th), radius * np.sin(th) * np.cos(phi)], -1)
    a = (np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + nu + 2], 1), np.stack([a, a + nu + 2, a + nu + 1], 1)])
    P = P.reshape(-1, 3)
    n = np.cross(P[f[:, 1]] - P[f[:, 0]], P[f[:, 2]] - P[f[:, 0]])
    keep = np.linalg.norm(n, axis=1) > 1e-12          # drop the degenerate pole triangles
    f = f[keep]
    if np.mean(np.sum(n[keep] * P[f].mean(1), 1)) < 0:
        f = f[:, [0, 2, 1]]
    return P, f, np.stack([U, V], -1).reshape(-1, 2)


def checker(res, cells=4):
    r, c = np.mgrid[0:res, 0:res]
    chk = ((r // (res // cells) + c // (res // cells)) % 2).astype(np.float32)
    return np.stack([0.25 + 0.5 * chk, 0.35 + 0.3 * chk, 0.65 - 0.4 * chk], -1).astype(np.float32), chk


def test_rasterize_uv_covers_and_interpolates():
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    face, bary = tx.rasterize_uv(uv, 16)
    assert (face >= 0).all()
    assert np.allclose(bary.sum(-1), 1)
    # texel (row 0, col 15) is at u ~ 1, v ~ 1: the upper-right, triangle 0's corner 2 side
    assert face[15, 0] in (0, 1) and face[0, 15] in (0, 1)
    part = RenderPart("q", np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), np.array([[0, 1, 2], [0, 2, 3]]),
                      np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float))
    g = tx.texel_geometry(part, 8)
    # the quad's x = u and y = v: each texel's point is its UV centre
    r, c = np.mgrid[0:8, 0:8]
    assert np.allclose(g.points[..., 0], (c + 0.5) / 8, atol=1e-9)
    assert np.allclose(g.points[..., 1], 1 - (r + 0.5) / 8, atol=1e-9)


def test_visibility_occluder_blocks():
    from vhr.stage.camera import Camera

    cam = Camera.look_at("c", [0, 0, 1.0], [0, 0, 0], width=16, height=16, fov_deg=30)
    wall = RenderPart("wall", np.array([[-1, -1, 0.5], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, 0.5]], float),
                      np.array([[0, 1, 2], [0, 2, 3]]))
    floor = RenderPart("p", np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0]], float), np.array([[0, 1, 2]]))
    pts = np.array([[0.1, 0.0, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0]])
    assert raycast.visible([floor], pts, nrm, cam)[0]
    assert not raycast.visible([floor, wall], pts, nrm, cam)[0]


def test_renderer_follows_the_obj_row_convention():
    """vhr.render.scene shows row 0 of an OBJ-convention texture at v = 1 (the quad's top)."""
    from vhr.render.olat import render_envmap
    from vhr.stage.camera import Camera

    V = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]], float)
    alb = np.zeros((8, 8, 3), np.float32)
    alb[:4] = 0.9                                   # rows 0-3: v in [0.5, 1]: the quad's top half
    part = RenderPart("q", V, np.array([[0, 1, 2], [0, 2, 3]]), np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
                      material=Material(kind="diffuse", albedo=alb))
    cam = Camera.look_at("c", [0, 0, 1.0], [0, 0, 0], width=24, height=24, fov_deg=14)
    img = render_envmap([part], cam, np.ones((8, 16, 3), np.float32), spp=4)
    assert img[:8].mean() > 10 * img[-8:].mean() + 1e-3


@pytest.mark.parametrize("light", ["uniform", "dome"])
def test_checker_sphere_extraction(light):
    from vhr.render.olat import render_envmap, render_patterns
    from vhr.stage.patterns import flat
    from vhr.stage.presets import load_rig, load_stage

    P, f, uv = uv_sphere()
    res = 32
    alb, chk = checker(res)
    part = RenderPart("ball", P, f, uv, None, Material(kind="diffuse", albedo=alb))
    cams = [c for i, c in enumerate(load_rig("mvs-12", width=96)) if i in (1, 2, 3, 4, 8, 9)]
    rparts = [part]
    if light == "uniform":
        imgs = [render_envmap(rparts, c, np.ones((8, 16, 3), np.float32), spp=16) for c in cams]
        expected = 1.0                              # a white unit environment: radiance = albedo
    else:
        dome = load_stage("capture-sphere")
        imgs = [render_patterns(rparts, dome, c, [flat(dome)], spp=24, show_progress=False)[0] for c in cams]
        # radiance = albedo * L * (fraction of the sphere of directions covered by the LED disks)
        expected = dome.led_radiance * dome.n_leds * np.pi * dome.led_radius ** 2 / (np.pi * dome.diameter ** 2)
    ex = tx.extract_texture(imgs, cams, part, res)
    assert ex.texture.shape == (res, res, 3) and np.isfinite(ex.texture).all()
    assert 0.3 < ex.seen.mean() < 0.9             # the back of the sphere is unseen, filled
    from scipy.ndimage import binary_erosion

    interior = binary_erosion(chk == 0, iterations=1) | binary_erosion(chk == 1, iterations=1)
    m = ex.seen & (ex.best_cos > 0.5) & interior
    a, t = alb[m].astype(np.float64), ex.texture[m].astype(np.float64)
    s = float(np.sum(a * t) / np.sum(a * a))
    rel = np.abs(t / s - a) / a
    # measured (96 px views, 32^2 texels): uniform median 1.3 %, p95 4 %, scale 1.00;
    # dome (spp 32, LED noise) median 4 %, p95 13 %, scale within 2 % of the disk coverage
    print(f"{light}: scale {s:.5f} (expected {expected:.5f}) median rel {np.median(rel):.4f} "
          f"p95 {np.percentile(rel, 95):.4f} texels {m.sum()}")
    assert abs(s / expected - 1) < 0.06
    assert np.median(rel) < (0.03 if light == "uniform" else 0.08)
    assert np.percentile(rel, 95) < (0.10 if light == "uniform" else 0.25)
    # the checker's contrast survives: cells differ as the albedo does
    assert np.corrcoef(a[:, 0], t[:, 0])[0, 1] > 0.9


def test_extract_input_errors():
    from vhr.stage.camera import Camera

    P, f, uv = uv_sphere(nu=8, nv=4)
    part = RenderPart("ball", P, f, uv)
    cam = Camera.look_at("c", [0, 0, 1.0], [0, 0, 0], width=16, height=16, fov_deg=30)
    with pytest.raises(InputError):
        tx.extract_texture([np.zeros((8, 8, 3))], [cam], part, 16)
    with pytest.raises(InputError):
        tx.extract_texture([np.zeros((16, 16, 3))], [cam, cam], part, 16)
