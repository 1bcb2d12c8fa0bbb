"""Camera projection against OpenCV and against Mitsuba renders (seed 3.6, 5.2.1)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vhr.errors import InputError
from vhr.stage.camera import Camera
from vhr.stage.presets import list_rigs, load_rig


@pytest.fixture
def np_rng():
    return np.random.default_rng(20261214)


def _random_camera(rng, distorted: bool) -> Camera:
    rvec = rng.normal(size=3)
    R, _ = cv2.Rodrigues(rvec)
    W, H = int(rng.integers(64, 4096)), int(rng.integers(64, 4096))
    f = rng.uniform(0.5, 3.0) * W
    K = np.array([[f, 0.0, rng.uniform(0.3, 0.7) * W], [0.0, f * rng.uniform(0.9, 1.1), rng.uniform(0.3, 0.7) * H],
                  [0.0, 0.0, 1.0]])
    dist = rng.normal(scale=[0.1, 0.05, 0.001, 0.001, 0.01]) if distorted else np.zeros(5)
    return Camera("rand", K=K, R=R, t=rng.normal(size=3), width=W, height=H, dist=dist)


def _points_in_front(rng, cam: Camera, n: int) -> np.ndarray:
    """World points that land roughly inside the image (camera-space depth 0.5..10)."""
    px = np.c_[rng.uniform(0, cam.width, n), rng.uniform(0, cam.height, n)]
    xn = np.c_[px, np.ones(n)] @ np.linalg.inv(cam.K).T
    Xc = xn * rng.uniform(0.5, 10.0, (n, 1))
    return (Xc - cam.t) @ cam.R  # R^T (Xc - t)


def _cv_project(cam: Camera, X: np.ndarray) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(cam.R)
    out, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, cam.t.reshape(3, 1), cam.K, cam.dist)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("distorted", [False, True])
def test_project_matches_cv2_and_rays_invert_it(np_rng, distorted):
    """project() agrees with cv2.projectPoints; a pixel's ray, projected back, lands on
    that pixel, lens distortion included."""
    worst = worst_ray = 0.0
    for _ in range(50):
        cam = _random_camera(np_rng, distorted)
        X = _points_in_front(np_rng, cam, 200)
        px = cam.project(X)
        worst = max(worst, np.abs(px - _cv_project(cam, X)).max())
        # rays of points within the distortion's invertible range
        xy = cam.world_to_camera(X)[:, :2] / cam.world_to_camera(X)[:, 2:]
        inner = np.abs(xy).max(1) < 0.5
        o, d = cam.rays(px[inner])
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0) and np.allclose(o, cam.center)
        if inner.any():
            worst_ray = max(worst_ray, np.abs(cam.project(o + 2.0 * d) - px[inner]).max())
    print(f"max |project - cv2.projectPoints| = {worst:.3e} px, ray round trip {worst_ray:.3e} px "
          f"(distorted={distorted})")
    assert worst < 1e-6
    assert worst_ray < 1e-6


@pytest.mark.parametrize("rig", list_rigs())
def test_preset_project_matches_cv2(np_rng, rig):
    for cam in load_rig(rig):
        cam = replace(cam, dist=np_rng.normal(scale=[0.1, 0.05, 0.001, 0.001, 0.01]))
        X = np_rng.uniform(-0.5, 0.5, (100, 3))
        assert np.abs(cam.project(X) - _cv_project(cam, X)).max() < 1e-6


def test_look_at_conventions():
    cam = Camera.look_at("c", eye=[0, 0, 3], target=[0, 0, 0], width=101, height=51, fov_deg=40)
    # looking down -Z from +Z: the principal point is the image centre, +X appears on the right
    # (facing the subject, its +X, i.e. its left, is on our right) and +Y up (smaller v)
    c = cam.project(np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]))
    np.testing.assert_allclose(c[0], [50.0, 25.0], atol=1e-12)
    assert c[1, 0] > 50.0 and c[2, 1] < 25.0
    assert cam.depth(np.zeros((1, 3)))[0] == pytest.approx(3.0)
    o, d = cam.rays(c)
    np.testing.assert_allclose(o[0], [0, 0, 3])
    np.testing.assert_allclose(d[0], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize("rig,width", [("ndt-50", 540), ("ndt-50", 270), ("mvs-12", 512), ("mvs-12", 100)])
def test_scaled_keeps_projection(np_rng, rig, width):
    for cam in load_rig(rig)[:5]:
        small = cam.scaled(width)
        s = width / cam.width
        assert small.width == width and small.height == round(cam.height * s)
        X = np_rng.uniform(-0.5, 0.5, (50, 3))
        # a pixel's continuous footprint scales about the image corner (-0.5, -0.5)
        np.testing.assert_allclose(small.project(X), (cam.project(X) + 0.5) * s - 0.5, atol=1e-9)
    with pytest.raises(InputError, match="width"):
        cam.scaled(0)


# -- Mitsuba ---------------------------------------------------------------------------------
def _coverage_reference(cam: Camera, center, radius: float, window, sub: int = 32) -> np.ndarray:
    """(h, w) per-pixel coverage of a sphere, ray traced in numpy through Camera.rays."""
    u0, v0, w, h = window
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    us = u0 + np.arange(w)[:, None] + offs[None, :]
    vs = v0 + np.arange(h)[:, None] + offs[None, :]
    U, V = np.meshgrid(us.ravel(), vs.ravel())
    o, d = cam.rays(np.c_[U.ravel(), V.ravel()])
    oc = o - np.asarray(center)
    b = np.sum(oc * d, axis=1)
    disc = b * b - (np.sum(oc * oc, axis=1) - radius**2)
    hit = ((disc >= 0) & (-b > 0)).reshape(h * sub, w * sub)
    return hit.reshape(h, sub, w, sub).mean(axis=(1, 3))


def _centroid(img: np.ndarray, u0: int = 0, v0: int = 0) -> np.ndarray:
    v, u = np.mgrid[: img.shape[0], : img.shape[1]]
    s = img.sum()
    return np.array([(img * u).sum() / s + u0, (img * v).sum() / s + v0])


def _render_spheres(cam: Camera, centers, radius: float, spp: int = 1024) -> np.ndarray:
    import vhr.backend

    mi = vhr.backend.init()
    scene = {"type": "scene", "integrator": {"type": "direct"},
             "sensor": cam.to_mitsuba(spp=spp, rfilter="box", sampler="multijitter", seed=3)}
    for i, c in enumerate(centers):
        scene[f"ball{i}"] = {"type": "sphere", "center": [float(x) for x in c], "radius": float(radius),
                             "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}
    img = np.asarray(mi.render(mi.load_dict(scene)), dtype=np.float64)
    return img[..., 0]


def _mitsuba_cameras() -> list[Camera]:
    sq = Camera.look_at("square", eye=[0.3, 0.2, 2.0], target=[0, 0, 0], width=48, height=48, fov_deg=30)
    K = sq.K.copy()
    K[0, 2], K[1, 2] = 27.3, 14.6  # shifted principal point on a non-square image
    shifted = Camera("shifted", K=K, R=sq.R, t=sq.t, width=64, height=40)
    preset = load_rig("ndt-50", width=54)[13]  # a portrait preset camera, 54 x 96
    wide = load_rig("mvs-12", width=40)[8]
    return [sq, shifted, preset, wide]


@pytest.mark.parametrize("cam", _mitsuba_cameras(), ids=lambda c: f"{c.name}-{c.width}x{c.height}")
def test_mitsuba_render_lands_on_projection(cam):
    rng = np.random.default_rng(7)
    dist = float(np.linalg.norm(cam.center))
    radius = 1.6 * dist / cam.K[0, 0]  # about 3 px across
    # three targets spread over the image (keep 4 px from the border), as world points
    targets = np.array([[0.25, 0.3], [0.7, 0.45], [0.4, 0.8]]) * [cam.width, cam.height]
    targets += rng.uniform(-0.5, 0.5, targets.shape)
    o, d = cam.rays(targets)
    centers = o + d * dist
    img = _render_spheres(cam, centers, radius)
    proj = cam.project(centers)
    np.testing.assert_allclose(proj, targets, atol=1e-9)
    errs, bias = [], []
    for p, c in zip(proj, centers):
        u0, v0 = int(np.floor(p[0])) - 4, int(np.floor(p[1])) - 4
        win = img[v0:v0 + 10, u0:u0 + 10]
        assert win.sum() > 1.0  # the sphere is there
        ref = _coverage_reference(cam, c, radius, (u0, v0, 10, 10))
        got = _centroid(win, u0, v0)
        want = _centroid(ref, u0, v0)
        errs.append(np.abs(got - want).max())
        bias.append(np.abs(want - p).max())
    # everything outside the windows is black (nothing lands elsewhere)
    assert img.sum() == pytest.approx(sum(_coverage_reference(cam, c, radius, (int(np.floor(p[0])) - 4,
                                      int(np.floor(p[1])) - 4, 10, 10)).sum() for p, c in zip(proj, centers)), rel=0.02)
    print(f"{cam.name}: max |Mitsuba centroid - ray-traced centroid| = {max(errs):.4f} px, "
          f"|ray-traced centroid - project()| = {max(bias):.4f} px")
    assert max(errs) < 0.05
    assert max(bias) < 0.05  # the perspective shift of a 3 px sphere's centroid is tiny
