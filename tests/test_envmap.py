"""Environment maps: lat-long directions, per-condition weights, rotation, Mitsuba's
convention, bad input, and relighting vs a direct ``envmap`` render (seed 5.2.1).

Measured numbers behind the tolerances (this machine, numpy float64):

- Constant map, ``voronoi``: a condition's weight is the solid angle of the map pixels
  whose centres are nearest its LEDs, so it differs from the exact spherical-Voronoi
  solid angle by the pixels cut by the region's boundary. For the 40-LED / 10-condition
  dome below, at map height 128 the largest relative error is 0.25 % (1.4 % at height
  32, 0.03 % at 512): it falls about as 1 / height (boundary pixels over area); the test allows 2x that.
- Constant map, ``barycentric``: each pixel is shared by the three LEDs of its Delaunay
  triangle, so a condition's weight is the integral of its LEDs' hat functions, not its
  Voronoi cell: near but not equal to the solid angle (3.4 % at most here, at every map
  height from 32 to 512); the test allows 2x that.
- Weights sum to the map's integral to float64 round-off (relative 1e-12) for both.
"""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.render import envmap as em
from vhr.stage.dome import Dome

# measured (see the module docstring): largest relative deviation from the conditions'
# solid angles of a constant map's weights, 10 conditions, map height 128
PIX_ERR_MEASURED = 0.0025  # 0.0144 at height 32, 0.0060 at 64, 0.00061 at 256, 0.00029 at 512
BARY_ERR_MEASURED = 0.034  # the same at every height from 32 to 512: not pixelization


@pytest.fixture(scope="module")
def dome10():
    return Dome.make("env-test", n_leds=40, diameter=2.0, n_conditions=10, led_radius=0.05)


def _ring_dome(n_az=8):
    """LEDs on the equator every 360/n_az degrees (azimuth 0 = +Z, 90 = +X) plus both poles,
    one per condition: a rotation by a multiple of 360/n_az about Y maps LEDs onto LEDs."""
    a = np.radians(np.arange(n_az) * 360.0 / n_az)
    d = np.c_[np.sin(a), np.zeros(n_az), np.cos(a)]
    d = np.vstack([d, [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])
    return Dome("ring", 2.0, d, 0.05)


# -- latlong_directions ------------------------------------------------------------------
@pytest.mark.parametrize("h", [1, 4, 33, 128])
def test_latlong_solid_angles_sum_to_4pi_and_directions_are_unit(h):
    d, sa = em.latlong_directions(h)
    assert d.shape == (h, 2 * h, 3) and sa.shape == (h, 2 * h)
    assert (sa > 0).all()
    assert sa.sum() == pytest.approx(4 * np.pi, rel=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    d30, sa30 = em.latlong_directions(h, 30.0)
    np.testing.assert_array_equal(sa30, sa)
    np.testing.assert_allclose(np.linalg.norm(d30, axis=-1), 1.0, atol=1e-12)


def test_latlong_direction_convention():
    """Top row is up (+Y); the centre column (u = 0.5) looks at +Z, u = 0.25 at +X,
    u = 0.75 at -X, u = 0 at -Z (Mitsuba's u = atan2(x, -z) / 2 pi)."""
    h = 64
    d, _ = em.latlong_directions(h)
    assert d[0, :, 1].min() > 0.99 and d[-1, :, 1].max() < -0.99
    # the pixel right of u = 0.5 on the row just below the equator: about +Z
    assert d[h // 2, h, 2] > 0.99
    assert d[h // 2, h // 2, 0] > 0.99
    assert d[h // 2, 3 * h // 2, 0] < -0.99
    assert d[h // 2, 0, 2] < -0.99
    # the formula of the module docstring inverts it
    dd = d.reshape(-1, 3)
    u = (np.arctan2(dd[:, 0], -dd[:, 2]) / (2 * np.pi)) % 1.0
    v = np.arccos(np.clip(dd[:, 1], -1, 1)) / np.pi
    uu, vv = np.meshgrid((np.arange(2 * h) + 0.5) / (2 * h), (np.arange(h) + 0.5) / h)
    np.testing.assert_allclose(u, uu.ravel(), atol=1e-12)
    np.testing.assert_allclose(v, vv.ravel(), atol=1e-12)


@pytest.mark.parametrize("rotate_deg", [0.0, 30.0, -110.0])
def test_latlong_directions_agree_with_mitsuba_envmap_eval(rotate_deg):
    """Mitsuba's own ``envmap`` (built by ``mitsuba_envmap`` with the same rotation),
    evaluated in the direction of pixel (row, col), returns that pixel's value, the pole
    rows included (this caught Mitsuba's rows-at-the-poles convention, see
    ``envmap.mitsuba_rows``)."""
    from vhr import backend

    mi = backend.init()
    h = 16
    rng = np.random.default_rng(0)
    img = rng.uniform(0.1, 2.0, (h, 2 * h, 3)).astype(np.float32)
    emitter = mi.load_dict(em.mitsuba_envmap(img, rotate_deg))
    d, _ = em.latlong_directions(h, rotate_deg)
    rows, cols = np.meshgrid(np.arange(h), np.arange(2 * h), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    got = _mitsuba_eval(mi, emitter, d[rows, cols])
    np.testing.assert_allclose(got, img[rows, cols], rtol=1e-4, atol=1e-5)
    # between pixel centres Mitsuba interpolates bilinearly in (u, v) around vhr's centres:
    # a map linear in the row index reads back the continuous row v * H - 0.5
    ramp = np.repeat(np.arange(h, dtype=np.float32)[:, None, None], 2 * h, axis=1).repeat(3, axis=2)
    em2 = mi.load_dict(em.mitsuba_envmap(ramp, rotate_deg))
    v = np.linspace(0.5 / h, 1 - 0.5 / h, 41)
    u = np.full_like(v, 0.3)
    th, ph = np.pi * v, 2 * np.pi * u
    local = np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], axis=1)
    a = np.radians(rotate_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    np.testing.assert_allclose(_mitsuba_eval(mi, em2, local @ rot.T)[:, 0], v * h - 0.5, atol=1e-3)
    del emitter, em2


def _mitsuba_eval(mi, emitter, dirs):
    """(M, 3) radiance Mitsuba's emitter returns looking in world directions (M, 3)."""
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(*[mi.Float(np.ascontiguousarray(-dirs[:, k], np.float32)) for k in range(3)])
    return np.array(emitter.eval(si)).T


# -- env_weights -------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["voronoi", "barycentric"])
def test_weights_sum_to_integral(dome10, method):
    rng = np.random.default_rng(1)
    img = rng.uniform(0.0, 5.0, (64, 128, 3)).astype(np.float32)
    for rot in (0.0, 47.0):
        w = em.env_weights(dome10, img, rot, method=method)
        assert w.shape == (dome10.n_conditions, 3)
        assert (w >= 0).all()
        np.testing.assert_allclose(w.sum(axis=0), em.integral(img, rot), rtol=1e-12)


@pytest.mark.parametrize("method", ["voronoi", "barycentric"])
def test_constant_map_gives_solid_angle_weights(dome10, method):
    h = 128
    value = np.array([0.5, 1.0, 2.0])
    img = np.broadcast_to(value.astype(np.float32), (h, 2 * h, 3)).copy()
    w = em.env_weights(dome10, img, method=method)
    np.testing.assert_allclose(w.sum(axis=0), 4 * np.pi * value, rtol=1e-12)
    sa = dome10.condition_solid_angles
    assert sa.sum() == pytest.approx(4 * np.pi, rel=1e-9)
    for k in range(3):
        rel = np.abs(w[:, k] / value[k] - sa) / sa
        limit = 2 * (PIX_ERR_MEASURED if method == "voronoi" else BARY_ERR_MEASURED)
        assert rel.max() <= limit, (method, rel.max())
    # channels are proportional to the map's value
    np.testing.assert_allclose(w / w[:, :1], np.broadcast_to(value / value[0], w.shape), rtol=1e-12)


def test_voronoi_pixelization_error_falls_with_resolution(dome10):
    sa = dome10.condition_solid_angles
    errs = []
    for h in (32, 128, 512):
        w = em.env_weights(dome10, np.ones((h, 2 * h, 3), np.float32))[:, 0]
        errs.append(np.abs(w - sa).max() / sa.min())
    assert errs[2] < errs[1] < errs[0]
    assert errs[2] < 0.3 * errs[0]


@pytest.mark.parametrize("method", ["voronoi", "barycentric"])
def test_rotation_by_360_is_identity(dome10, method):
    img = np.random.default_rng(2).uniform(0.0, 1.0, (32, 64, 3)).astype(np.float32)
    np.testing.assert_allclose(em.env_weights(dome10, img, 360.0, method=method),
                               em.env_weights(dome10, img, 0.0, method=method), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("method", ["voronoi", "barycentric"])
def test_rotation_by_90_moves_a_bright_pixel_90_degrees_about_y(method):
    dome = _ring_dome(8)  # conditions 0..7 at azimuth 0, 45, ..., 315 deg; 8 = up, 9 = down
    h = 64
    img = np.zeros((h, 2 * h, 3), np.float32)
    img[h // 2, h] = [3.0, 2.0, 1.0]  # just off the +Z direction (azimuth 0)
    d, sa = em.latlong_directions(h)
    assert d[h // 2, h, 2] > 0.999
    energy = img[h // 2, h].astype(np.float64) * sa[h // 2, h]
    w0 = em.env_weights(dome, img, 0.0, method=method)
    w90 = em.env_weights(dome, img, 90.0, method=method)
    if method == "voronoi":
        np.testing.assert_allclose(w0[0], energy, rtol=1e-12)
        np.testing.assert_allclose(w90[2], energy, rtol=1e-12)  # +Z rotated by +90 deg about Y -> +X
        assert w0[1:].max() == 0 and np.delete(w90, 2, axis=0).max() == 0
    else:  # shared by the surrounding triangle, mostly to the nearest LED
        assert w0[0, 0] > 0.9 * energy[0] and w90[2, 0] > 0.9 * energy[0]  # measured 0.94
    np.testing.assert_allclose(w0.sum(0), energy, rtol=1e-12)
    np.testing.assert_allclose(w90.sum(0), energy, rtol=1e-12)
    # -90 deg goes the other way (+Z -> -X, condition 6), 180 deg to -Z (condition 4)
    assert np.argmax(em.env_weights(dome, img, -90.0, method=method)[:, 0]) == 6
    assert np.argmax(em.env_weights(dome, img, 180.0, method=method)[:, 0]) == 4


def test_rotation_is_a_roll_of_the_map():
    """Rotating by a multiple of the pixel pitch equals rolling the map's columns: a
    rotation by +a about Y moves world azimuth atan2(x, z) by +a, i.e. a pixel's world
    direction is the unrotated direction of the column a / 360 * W to its left."""
    h = 16
    dome = _ring_dome(8)
    img = np.random.default_rng(3).uniform(0.0, 1.0, (h, 2 * h, 3)).astype(np.float32)
    shift = 4  # 4 columns = 45 degrees
    rolled = np.roll(img, -shift, axis=1)
    np.testing.assert_allclose(em.env_weights(dome, img, 45.0), em.env_weights(dome, rolled, 0.0), rtol=1e-9)


# -- bad input ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(16, 16, 3), (16, 33, 3), (16, 32), (16, 32, 4), (32, 16, 3)])
def test_non_2to1_arrays_raise(dome10, shape):
    a = np.ones(shape, np.float32)
    with pytest.raises(InputError, match="hdri"):
        em.load_hdri(a)
    with pytest.raises(InputError, match="hdri"):
        em.env_weights(dome10, a)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_nan_inf_negative_arrays_raise(dome10, bad):
    a = np.ones((8, 16, 3), np.float32)
    a[3, 5, 1] = bad
    with pytest.raises(InputError, match="hdri"):
        em.env_weights(dome10, a)
    with pytest.raises(InputError, match="hdri"):
        em.integral(a)


def test_bad_files_raise(tmp_path):
    from vhr.io.images import write_exr

    write_exr(tmp_path / "square.exr", np.ones((8, 8, 3), np.float32))
    nan = np.ones((8, 16, 3), np.float32)
    nan[2, 2] = np.nan
    write_exr(tmp_path / "nan.exr", nan)
    (tmp_path / "map.png").write_bytes(b"not an image")
    for p in ("square.exr", "nan.exr", "map.png", "missing.exr"):
        with pytest.raises(InputError, match="hdri"):
            em.load_hdri(tmp_path / p)
    with pytest.raises(InputError, match="hdri"):
        em.load_hdri("no-such-builtin")


def test_bad_method_raises(dome10):
    with pytest.raises(InputError, match="method"):
        em.env_weights(dome10, np.ones((8, 16, 3), np.float32), method="nearest")


# -- relighting vs a direct envmap render ------------------------------------------------
def _smooth_map(h=32):
    """A low-frequency, asymmetric sky: brighter towards +X and up, blue-ish below."""
    d, _ = em.latlong_directions(h)
    base = 1.0 + 0.8 * d[..., 0] + 0.4 * d[..., 1] + 0.3 * d[..., 2]
    img = np.stack([base, 0.9 * base + 0.2, 1.2 - 0.5 * d[..., 1]], axis=-1)
    return np.clip(img, 0.05, None).astype(np.float32)


def test_relit_olat_set_approaches_direct_envmap_render():
    """Loose check: a 156-condition far-field dome (one LED each) relit with the map's
    voronoi weights matches Mitsuba's direct render under the same ``envmap`` (rotated
    by 40 degrees in both); a mirrored map (u -> 1 - u) is clearly worse."""
    import trimesh

    from vhr.mesh import Material, RenderPart
    from vhr.render.olat import render_envmap, render_olat
    from vhr.render.relighting import relight
    from vhr.render.validate import far_field, rel_l1
    from vhr.stage.camera import Camera

    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    parts = [RenderPart("ball", np.asarray(ball.vertices), np.asarray(ball.faces),
                        material=Material("skin", albedo=(0.6, 0.5, 0.4)))]
    cam = Camera.look_at("env", [0.0, 0.05, 0.6], [0, 0, 0], width=24, height=24, fov_deg=25)
    dome = far_field(Dome.make("env-156", n_leds=156, diameter=2.0, led_radius=0.03))
    img = _smooth_map(32)
    rot = 40.0
    olat = render_olat(parts, dome, cam, spp=16, seed=0, show_progress=False)
    relit = relight(olat, em.env_weights(dome, img, rot), dome.condition_power)
    ref = render_envmap(parts, cam, img, spp=256, rotate_deg=rot, seed=1)
    err = rel_l1(relit, ref)
    mirrored = relight(olat, em.env_weights(dome, img[:, ::-1].copy(), rot), dome.condition_power)
    err_bad = rel_l1(mirrored, ref)
    unrotated = relight(olat, em.env_weights(dome, img, 0.0), dome.condition_power)
    # measured: 0.020 (two 256-spp references differ by 0.018), mirrored 0.37, unrotated 0.18
    assert err < 0.06, err
    assert err_bad > 0.15 and rel_l1(unrotated, ref) > 0.1, (err, err_bad, rel_l1(unrotated, ref))


def test_validation_sampler_count_matches_mitsuba():
    from vhr import backend
    from vhr.render.validate import SAMPLER, sampler_count

    mi = backend.init()
    for n in (1, 2, 16, 32, 35, 64, 100, 1000, 29792, 32585):
        assert sampler_count(n) == mi.load_dict({"type": SAMPLER, "sample_count": n}).sample_count()
