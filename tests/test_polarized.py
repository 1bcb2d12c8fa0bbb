"""Polarized gradient capture (vhr.render.polarized, plugins/polarized_sphere.py): the LED
polarizer arrangement's property, the sum rule, the Stokes analyser in post against a
polarizer sheet in front of the camera, sheets vs the emitter plugin, the capture folder."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import BackendError, InputError
from vhr.render import polarized as P
from vhr.render.polarized_validate import SUM_RULE_BSDF, _sphere
from vhr.stage.camera import Camera
from vhr.stage.dome import fibonacci_sphere
from vhr.stage.patterns import gradient, olat
from vhr.stage.presets import load_rig, load_stage


@pytest.fixture(scope="module")
def dome():
    return load_stage("capture-sphere")


def _ring(el_deg: float, az_deg, width: int = 24) -> list[Camera]:
    out = []
    for az in az_deg:
        e, a = np.radians(el_deg), np.radians(az)
        eye = 1.2 * np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        out.append(Camera.look_at(f"az{az}", eye, [0, 0, 0], width=width, height=width, fov_deg=12.0))
    return out


# -- the arrangement (geometric optics, no rendering) ----------------------------------------------
def test_ghosh2011_leak_is_the_same_for_every_camera_on_a_ring():
    """Ghosh 2011: lines of longitude about +Y, so the mirror leak into the cross analyser
    depends on the camera's elevation only (view independence around the rig)."""
    L = fibonacci_sphere(20000)
    for el in (0.0, 25.0):
        means = [P.specular_leak(L, c).mean() for c in _ring(el, (0, 40, 90, 160))]
        assert np.ptp(means) < 2e-3, means
    # exact where the pattern is exact: lights on the camera's horizon and vertical plane
    cam = _ring(0.0, (30,))[0]
    t = np.linspace(0, 2 * np.pi, 181)
    v, up = P.camera_view_up(cam)
    x = np.cross(v, up)
    horizon = np.c_[np.cos(t)[:, None] * v + np.sin(t)[:, None] * x]
    vertical = np.c_[np.cos(t)[:, None] * v + np.sin(t)[:, None] * up]
    keep = lambda d: d[(d @ v) > -0.999]  # noqa: E731 - the light straight behind has no reflection
    assert P.specular_leak(keep(horizon), cam).max() < 1e-9
    assert P.specular_leak(keep(vertical[np.abs(vertical[:, 1]) < 0.999]), cam).max() < 1e-9
    # and approximate elsewhere: it is not Ma 2007's exact single-view pattern
    assert P.specular_leak(L, cam).mean() > 0.1


def test_ma2007_pattern_is_exact_for_its_camera_only():
    L = fibonacci_sphere(4000)
    L = L[(L @ P.camera_view_up(_ring(0.0, (0,))[0])[0]) > -0.99]
    a, b = _ring(10.0, (0, 60))
    assert P.specular_leak(L, a, "ma2007").max() < 1e-9
    assert P.specular_leak(L, b, "ma2007", reference=a).mean() > 0.05
    lon, lat = P.led_polarizer_axes(L), P.led_polarizer_axes(L, latitude=True)
    assert np.abs((lon * lat).sum(1)).max() < 1e-9 and np.abs(lat[:, 1]).max() < 1e-9
    assert np.allclose(P.specular_leak(L, b), P.specular_leak(L, b, latitude=True), atol=1e-9)
    axes = P.led_polarizer_axes(L, "ma2007", a)
    assert np.allclose(np.linalg.norm(axes, axis=1), 1.0) and np.abs((axes * L).sum(1)).max() < 1e-9


def test_rendered_mirror_matches_the_arrangement(dome):
    """A perfectly specular (ideal conductor) sphere: the cross image is black with Ma 2007's
    pattern for that camera; with Ghosh 2011's, its leak is the same for two cameras of one ring."""
    mirror = _sphere("mirror", "mirror")
    full = gradient(dome, "full")
    fr = []
    for cam in _ring(-5.0, (-45, 30)):
        im = P.render_polarized(mirror, dome, full, cam, P.PolarizedSettings(spp=4))
        fr.append(im.cross.sum() / im.parallel.sum())
        ma = P.render_polarized(mirror, dome, full, cam, P.PolarizedSettings(arrangement="ma2007", spp=4))
        assert ma.cross.sum() < 1e-3 * ma.parallel.sum()
        assert np.allclose(im.parallel + im.cross, im.stokes[..., 0], atol=1e-6)
    assert abs(fr[0] - fr[1]) < 0.02 * fr[0], fr
    # Ghosh 2011's pairing (fixed vertical analyser, longitude then latitude LED polarizers)
    # gives the same mirror images as turning the analyser: a mirror keeps them orthogonal
    lights = P.render_polarized(mirror, dome, full, cam, P.PolarizedSettings(pair_by="lights", spp=4))
    assert abs(lights.cross.sum() / lights.parallel.sum() - fr[1]) < 0.02 * fr[1]
    assert np.allclose(lights.parallel, im.parallel)


def test_circular_polarizers_cancel_a_mirror_for_every_view(dome):
    """Circular polarizers and analysers: an ideal mirror reverses the handedness at any
    angle, so the cross image is black for cameras at any azimuth and elevation."""
    mirror = _sphere("mirror", "mirror")
    for cam in _ring(-5.0, (-60,)) + _ring(40.0, (20,)):
        im = P.render_polarized(mirror, dome, gradient(dome, "full"), cam, P.PolarizedSettings(arrangement="circular", spp=4))
        assert im.cross.sum() < 1e-3 * im.parallel.sum()
    with pytest.raises(InputError, match="method"):
        P.PolarizedSettings(arrangement="circular", method="sheets")


# -- the sum rule ------------------------------------------------------------------------------------
def test_sum_rule_against_the_unpolarized_renderer(dome):
    """parallel + cross = 1/2 x the unpolarized render for a diffuse + ideal conductor BSDF."""
    ball = _sphere("ball", "diffuse")
    cam = load_rig("mvs-12", width=32)[2]
    bs = {"ball": SUM_RULE_BSDF}
    s = P.PolarizedSettings(spp=16)
    for axis in ("full", "x"):
        im = P.render_polarized(ball, dome, gradient(dome, axis), cam, s, bsdfs=bs)
        un, _ = P.render_unpolarized(ball, dome, gradient(dome, axis), cam, s, bsdfs=bs)
        assert abs(im.total.sum() / (0.5 * un.sum()) - 1.0) < 3e-3
    s8 = P.PolarizedSettings(spp=16, transmittance=0.8)  # a polarizer passing 0.8 of its axis' light
    im = P.render_polarized(ball, dome, gradient(dome, "full"), cam, s8, bsdfs=bs)
    un, _ = P.render_unpolarized(ball, dome, gradient(dome, "full"), cam, s8, bsdfs=bs)
    assert abs(im.total.sum() / (s8.led_transmission * un.sum()) - 1.0) < 3e-3
    import mitsuba as mi

    assert not mi.variant().endswith("polarized")  # the unpolarized variant is restored


def test_gradient_patterns_map_to_the_continuous_sphere(dome):
    assert abs(P.continuum_scale(dome) - 1.0) < 1e-9
    c0, c = P.pattern_linear_fit(dome, gradient(dome, "y"))
    assert abs(c0 - 0.5) < 1e-9 and np.allclose(c, [0.0, 0.5, 0.0], atol=1e-9)
    c0, c = P.pattern_linear_fit(dome, gradient(dome, "full"))
    assert abs(c0 - 1.0) < 1e-9 and np.allclose(c, 0.0, atol=1e-9)


# -- the camera side in post ---------------------------------------------------------------------------
def test_stokes_analyser_in_post_equals_a_polarizer_sheet_in_front_of_the_camera():
    """analyse(S, theta) vs Mitsuba's ``polarizer`` rectangle in front of the camera with its
    transmission axis at theta from the image x axis towards the image's up, on a mirror
    sphere whose reflection is polarized 30 degrees off the vertical (so S2 matters)."""
    cam = _ring(0.0, (0,), width=24)[0]
    v, up = P.camera_view_up(cam)
    x = np.cross(up, v)  # the image's x axis (right) in the world
    beta = np.radians(30.0)
    up_rot = np.cos(beta) * up + np.sin(beta) * x
    with P.use_variant(P.polarized_variant_name()) as mi:
        def render(sheet_theta):
            d = {"type": "scene", "mirror": {"type": "sphere", "radius": 0.1,
                                             "bsdf": {"type": "conductor", "eta": P.PEC_ETA, "k": 0.0}},
                 "light": {"type": "vhr_polarized_sphere", "arrangement": "view",
                           "view": mi.ScalarVector3f(*v), "up": mi.ScalarVector3f(*up_rot)},
                 "integrator": {"type": "stokes", "integrator": {"type": "volpath", "max_depth": 4,
                                                                 "hide_emitters": True}},
                 "sensor": cam.to_mitsuba(spp=8, rfilter="box", pixel_format="luminance")}
            if sheet_theta is not None:
                t = np.radians(sheet_theta)
                a = np.cos(t) * x + np.sin(t) * up
                d["sheet"] = {"type": "rectangle", "bsdf": {"type": "polarizer"},
                              "to_world": mi.ScalarTransform4f(P._sheet_frame(cam.center - 0.05 * v, -v, a, 0.2))}
            img = np.asarray(mi.render(mi.load_dict(d)))
            return P._stokes_from_render(img)

        base = render(None)
        vals = []
        for theta in (0.0, 45.0, 90.0, 135.0):
            post = P.analyse(base, theta).sum()
            sheet = render(theta)[..., 0].sum()
            vals.append(post)
            assert abs(sheet - post) <= 0.01 * base[..., 0].sum(), (theta, sheet, post)
    # the reflection is polarized along up_rot: 90 deg (vertical) passes cos^2 30, 45 more than 135
    tot = base[..., 0].sum()
    assert abs(vals[2] / tot - np.cos(beta) ** 2) < 0.01 and vals[1] > vals[3]


def test_analyse_formula():
    s = np.array([[2.0, 1.0, 0.5, 0.0]])
    assert np.allclose(P.analyse(s, 0.0), 1.5) and np.allclose(P.analyse(s, 90.0), 0.5)
    assert np.allclose(P.analyse(s, 45.0), 1.25)
    with pytest.raises(InputError, match="analyse"):
        P.analyse(np.zeros((3, 3)), 0.0)


# -- the LED side: polarizer sheets vs the emitter plugin ------------------------------------------------
def test_sheets_agree_with_the_emitter_plugin(dome):
    skin = _sphere("skin", "skin")
    cam = load_rig("mvs-12", width=24)[2]
    pat = gradient(dome, "full")
    a = P.render_polarized(skin, dome, pat, cam, P.PolarizedSettings(spp=64))
    b = P.render_polarized(skin, dome, pat, cam, P.PolarizedSettings(method="sheets", spp=64))
    for x, y in ((a.total, b.total), (a.cross, b.cross), (a.parallel, b.parallel)):
        assert abs(y.sum() / x.sum() - 1.0) < 0.03


# -- errors and the capture folder ---------------------------------------------------------------------------
def test_bad_input(dome):
    cam = load_rig("mvs-12", width=16)[2]
    with pytest.raises(InputError, match="not linear in the LED direction"):
        P.render_polarized(_sphere("s", "skin"), dome, olat(dome, 3), cam)
    with pytest.raises(InputError, match="arrangement"):
        P.PolarizedSettings(arrangement="ma2008")
    with pytest.raises(InputError, match="pair_by"):
        P.PolarizedSettings(arrangement="ma2007", pair_by="lights")
    with pytest.raises(BackendError, match="pip install mitsuba"):
        with P.use_variant("llvm_ad_rgb_polarized"):
            raise AssertionError("a variant that is not compiled in must not be entered")


def test_capture_folder_roundtrip(tmp_path, dome):
    from vhr.recon.captures import read_captures  # the flat-lit reader still reads the folder

    cams = load_rig("mvs-12", width=16)[2:4]
    P.write_polarized_captures(tmp_path / "cap", _sphere("skin", "skin"), dome, cams, P.PolarizedSettings(spp=2),
                               show_progress=False)
    pairs = P.read_polarized_pairs(tmp_path / "cap")
    assert set(pairs) == {(a, p) for a in ("x", "y", "z", "full") for p in ("cross", "parallel")}
    assert pairs[("full", "cross")]["cam02"].shape == (16, 16)
    caps = read_captures(tmp_path / "cap")
    assert caps.n_views == 2
    assert np.allclose(caps.images[0], pairs[("full", "cross")]["cam02"] + pairs[("full", "parallel")]["cam02"],
                       rtol=1e-5, atol=1e-7)
    (tmp_path / "cap" / "gradients" / "y_cross" / "cam03.exr").unlink()
    with pytest.raises(InputError, match="y, cross"):
        P.read_polarized_pairs(tmp_path / "cap")
