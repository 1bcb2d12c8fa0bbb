"""Embossing displacement onto a mesh and displacement -> normal maps (seed 4.2, 4.7)."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.io.images import sample_uv
from vhr.mesh import vertex_normals
from vhr.meso import emboss as em


@pytest.fixture
def np_rng():
    return np.random.default_rng(3)


def _quad(size=0.1):
    """A square in the z = 0 plane, normal +z, UVs over [0, 1]^2 (x with u, y with v)."""
    v = np.array([[0, 0, 0], [size, 0, 0], [size, size, 0], [0, size, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return v, f, uv


def test_bilinear_sampling_and_uv_origin():
    H, W = 8, 10
    r, c = np.mgrid[0:H, 0:W].astype(float)
    img = 3.0 * c - 2.0 * r + 1.0                       # bilinear functions are reproduced exactly
    uv = np.array([[(c0 + 0.5) / W, 1 - (r0 + 0.5) / H] for r0, c0 in [(0, 0), (3.25, 4.5), (6.9, 8.1)]])
    want = np.array([1.0, 3 * 4.5 - 2 * 3.25 + 1, 3 * 8.1 - 2 * 6.9 + 1])
    np.testing.assert_allclose(sample_uv(img, uv), want, atol=1e-12)
    # v = 1 is the top row (OBJ's bottom-left origin), clamped outside
    np.testing.assert_allclose(sample_uv(img, np.array([[0.0, 1.0], [1.0, 0.0]])), [img[0, 0], img[-1, -1]])
    rgb = np.stack([img, 2 * img, -img], -1)
    np.testing.assert_allclose(sample_uv(rgb, uv), np.stack([want, 2 * want, -want], -1), atol=1e-12)


def test_subdivide_to_texel_size():
    v, f, uv = _quad()
    vs, fs, uvs, lv = em.subdivide(v, f, uv, res=8)
    assert lv == 4 and len(fs) == 2 * 4 ** 4          # diagonal sqrt(2) * 8 texels -> 4 halvings
    assert em.uv_texel_edge(fs, uvs, 8) <= 1.0 < em.uv_texel_edge(*em.subdivide(v, f, uv, levels=3)[1:3], 8)
    # UVs stay linear in position on the plane
    np.testing.assert_allclose(uvs, vs[:, :2] / 0.1, atol=1e-12)
    with pytest.raises(InputError, match="'max_faces' must be >= "):
        em.subdivide(v, f, uv, res=4096, max_faces=1000)


def test_emboss_moves_vertices_along_normals():
    v, f, uv = _quad()
    H = W = 16
    r, c = np.mgrid[0:H, 0:W].astype(float)
    d = 0.5 + 0.1 * c - 0.05 * r                        # mm, bilinear in the texel grid
    out = em.emboss(v, f, uv, d)
    assert out.levels == 5
    # the plane's normal is +z: x, y unchanged, z = sampled displacement in metres
    np.testing.assert_allclose(out.vertices[:, :2], em.subdivide(v, f, uv, levels=5)[0][:, :2], atol=1e-15)
    np.testing.assert_allclose(out.vertices[:, 2], out.displacement_mm * 1e-3, atol=1e-15)
    u, vv = out.uvs[:, 0], out.uvs[:, 1]
    cc = np.clip(u * W - 0.5, 0, W - 1)
    rr = np.clip((1 - vv) * H - 0.5, 0, H - 1)
    np.testing.assert_allclose(out.displacement_mm, 0.5 + 0.1 * cc - 0.05 * rr, atol=1e-12)
    # a cube's corners: welded normals at split (seam) vertices agree
    n = vertex_normals(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0.0]]), np.array([[0, 1, 2], [3, 2, 1]]),
                       default=(0.0, 0.0, 0.0), weld_decimals=9)
    np.testing.assert_allclose(n[0], n[3])
    with pytest.raises(InputError, match="'disp_mm' must be an \\(H, W\\) map"):
        em.emboss(v, f, uv, np.zeros(5))


def test_normal_map_matches_surface_geometry(np_rng):
    texel = 0.25
    H, W = 12, 9
    r, c = np.mgrid[0:H, 0:W].astype(float)
    d = 0.3 * c - 0.2 * r + 0.05 * np.sin(c) * np.cos(0.7 * r)
    n = em.normal_map(d, texel, encoded=False)
    # the surface p(u, v) = (u, v, D) in mm with u = col * texel, v = -row * texel
    p = np.stack([c * texel, -r * texel, d], -1)
    du = np.gradient(p, axis=1)             # along +u (columns)
    dv = -np.gradient(p, axis=0)            # along +v (rows upward)
    want = np.cross(du, dv)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    np.testing.assert_allclose(n, want, atol=1e-6)
    enc = em.normal_map(d, texel)
    np.testing.assert_allclose(enc, (want + 1) / 2, atol=1e-6)
    assert np.all(em.normal_map(np.zeros((4, 4)), 1.0) == np.float32([0.5, 0.5, 1.0]))


def test_angular_error():
    th = np.radians(10.0)
    a = np.zeros((2, 3, 3))
    a[..., 2] = 1
    b = np.zeros((2, 3, 3))
    b[..., 0], b[..., 2] = np.sin(th), np.cos(th)
    np.testing.assert_allclose(em.angular_error_deg(a, b, encoded=False), 10.0, atol=1e-9)
    np.testing.assert_allclose(em.angular_error_deg((a + 1) / 2, (a + 1) / 2), 0.0, atol=1e-12)
    np.testing.assert_allclose(em.angular_error_deg(a, -a, encoded=False), 180.0, atol=1e-9)
    m = np.zeros((2, 3), bool)
    m[0, 0] = True
    e = em.angular_error_deg(a, b, encoded=False, mask=m)
    assert e[0, 0] == pytest.approx(10.0) and np.isnan(e[1, 1])
    # small angles stay accurate (atan2, not arccos)
    tiny = np.radians(1e-4)
    c = np.zeros((1, 1, 3))
    c[..., 0], c[..., 2] = np.sin(tiny), np.cos(tiny)
    assert em.angular_error_deg(a[:1, :1], c, encoded=False)[0, 0] == pytest.approx(1e-4, rel=1e-6)
