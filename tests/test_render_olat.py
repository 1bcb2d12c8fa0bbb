"""The one-pass OLAT integrator (``vhr_olat``) and the rendering layer around it.

Tiny renders (24-32 px, 16 spp) of a 10 cm skin-material icosphere:

- agreement: per-condition image means of ``render_olat`` equal those of separate
  Mitsuba ``direct`` renders (``hide_emitters``), within K_SIGMA standard errors. The
  standard error of each condition's image mean is measured in the test from two
  independent seeds of each method (the seed-to-seed difference image summed over 4x4
  pixel blocks, wider than the Gaussian filter); pixel-wise, the difference of the two
  methods is no larger than seed-to-seed noise;
- linearity: a random pattern over 30 LEDs (one per condition), direct render at the
  same total number of light samples vs the weighted OLAT sum: relative L1 after 2x2
  pooling below LIN_TOL, which shuffled or 15 %-too-strong weights fail;
- chunking: ``max_per_pass`` < C gives the same images as one pass, in distribution;
- ``OLATSet.save``/``load`` round trip is exact; bad input raises ``InputError``;
- the LED tables render_olat gives the integrator (from the build) equal those it would
  read back from the scene's emitters.

Measured (this machine, 32x32, 16 spp, 8 banks of 6 LEDs): the relative standard error
of one OLAT image mean is 0.6 % for the brightest conditions and up to 11 % for the
dimmest (lit from behind: few lit pixels); |z| of the one-pass vs direct means at most
1.6, chunked vs one pass at most 2.9 (K_SIGMA = 5; with 8 seeds per method no mean
differed by more than 2.1 standard errors). Linearity (30 LEDs, 16 spp OLATs vs a
480 spp direct render): relative L1 0.037-0.039 over two seed pairs, total-flux error
0.2 %; the same weights shuffled over the LEDs give 0.13-0.24. The whole file runs in
about 10 s here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhr.errors import InputError

K_SIGMA = 5.0  # |mean difference| allowed, in standard errors
LIN_TOL = 0.06  # measured 0.037-0.039 (two seeds); shuffled weights 0.13-0.24


@pytest.fixture(scope="module")
def mi():
    from vhr import backend

    return backend.init()


@pytest.fixture(scope="module")
def parts():
    import trimesh

    from vhr.mesh import Material, RenderPart

    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    return [RenderPart("ball", np.asarray(s.vertices), np.asarray(s.faces),
                       material=Material("skin", albedo=(0.6, 0.45, 0.38), roughness=0.4, specular=0.35))]


@pytest.fixture(scope="module")
def cam():
    from vhr.stage.camera import Camera

    return Camera.look_at("t", [0.0, 0.03, 0.6], [0.0, 0.0, 0.0], width=32, height=32, fov_deg=25.0)


@pytest.fixture(scope="module")
def dome8():
    from vhr.stage.dome import Dome

    return Dome.make("olat-test", n_leds=48, diameter=2.0, n_conditions=8, led_radius=0.05)


def _means(stack):
    return np.asarray(stack, np.float64).mean(axis=(1, 2, 3))


def _mean_se(a, b, block=4):
    """(C,) standard error of one render's image mean per condition, from two renders
    with independent seeds: the difference image summed over blocks of block x block
    pixels (wider than the Gaussian filter's 2 px radius, so blocks are nearly
    independent), var(mean) = sum_blocks D_b^2 / 2 / (number of values)^2."""
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)).sum(axis=-1)
    C, H, W = d.shape
    H, W = H - H % block, W - W % block
    db = d[:, :H, :W].reshape(C, H // block, block, W // block, block).sum(axis=(2, 4))
    return np.sqrt((db ** 2).sum(axis=(1, 2)) / 2.0) / (3.0 * H * W)


def _z_scores(a1, a2, b1, b2):
    """Per-condition (mean(a) - mean(b)) / its standard error, seeds averaged per method."""
    ma = 0.5 * (_means(a1) + _means(a2))
    mb = 0.5 * (_means(b1) + _means(b2))
    se = np.sqrt(_mean_se(a1, a2) ** 2 / 2 + _mean_se(b1, b2) ** 2 / 2)
    return (ma - mb) / se


def _pix_rel_l1(a, b):
    from vhr.render.validate import rel_l1

    return float(np.mean([rel_l1(x, y) for x, y in zip(a, b)]))


@pytest.fixture(scope="module")
def olat_pair(mi, parts, dome8, cam):
    from vhr.render.olat import render_olat

    return tuple(render_olat(parts, dome8, cam, spp=16, seed=s, show_progress=False) for s in (0, 1))


@pytest.fixture(scope="module")
def direct_pair(mi, parts, dome8, cam):
    from vhr.render.olat import render_patterns
    from vhr.stage.patterns import olat_sequence

    seq = olat_sequence(dome8)
    return tuple(render_patterns(parts, dome8, cam, seq, spp=16, seed=s, show_progress=False) for s in (2, 3))


# -- agreement with per-condition direct renders ------------------------------------------
def test_one_pass_agrees_with_direct_renders(olat_pair, direct_pair, dome8):
    a1, a2 = olat_pair
    d1, d2 = direct_pair
    assert a1.shape == (dome8.n_conditions, 32, 32, 3) and a1.dtype == np.float32
    assert np.isfinite(a1).all() and (a1 >= 0).all()
    means = _means(d1)
    assert means.max() > 10 * means.min() > 0  # lit from the front vs from behind: a real spread
    rel_se = _mean_se(a1, a2) / _means(a1)
    assert np.median(rel_se) < 0.03, rel_se  # the test resolves a bias of a few per cent
    z = _z_scores(a1, a2, d1, d2)
    assert np.abs(z).max() < K_SIGMA, z
    # a wrong estimator (the bank size factor |B_c| dropped) fails the same test
    zb = _z_scores(a1 / dome8.bank_sizes[:, None, None, None], a2 / dome8.bank_sizes[:, None, None, None], d1, d2)
    assert np.median(np.abs(zb)) > 10 * K_SIGMA
    # pixel-wise the two methods differ no more than two seeds of one method
    avg_a, avg_d = 0.5 * (a1 + a2), 0.5 * (d1 + d2)
    noise = max(_pix_rel_l1(a1, a2), _pix_rel_l1(d1, d2))
    assert _pix_rel_l1(avg_a, avg_d) < 1.2 * noise, (_pix_rel_l1(avg_a, avg_d), noise)


def test_background_is_black_and_seeds_differ(olat_pair):
    a1, a2 = olat_pair
    assert float(a1[:, 0, 0].max()) == 0.0  # corner pixels see no subject (LEDs are hidden)
    assert not np.array_equal(a1, a2)


# -- linearity -----------------------------------------------------------------------------
def test_linearity_random_pattern(mi, parts, cam):
    from vhr.render.olat import render_olat, render_patterns
    from vhr.render.relighting import relight
    from vhr.render.validate import rel_l1
    from vhr.stage.dome import Dome
    from vhr.stage.patterns import from_weights

    dome = Dome.make("lin-30", n_leds=30, diameter=2.0, led_radius=0.05)  # one LED per condition
    assert dome.n_conditions == 30
    rng = np.random.default_rng(5)
    w = rng.uniform(0.1, 1.0, dome.n_leds)
    spp = 16
    olat = render_olat(parts, dome, cam, spp=spp, seed=0, show_progress=False)
    by_olat = relight(olat, w)
    direct = render_patterns(parts, dome, cam, [from_weights(dome, w, "random")], spp=spp * dome.n_leds,
                             seed=1, show_progress=False)[0]
    err = rel_l1(by_olat, direct)
    assert err < LIN_TOL, err
    flux = abs(by_olat.sum() / direct.sum() - 1.0)
    assert flux < 0.02, flux
    # deliberately wrong weights fail the threshold: the same values on the wrong LEDs,
    # and the right ones 15 % too strong
    for wrong in (rng.permutation(w), 1.15 * w):
        e = rel_l1(relight(olat, wrong), direct)
        assert e > 1.5 * LIN_TOL, e


# -- chunking ------------------------------------------------------------------------------
def test_chunked_passes_match_one_pass(mi, parts, dome8, cam, olat_pair):
    from vhr.render.olat import render_olat

    c1 = render_olat(parts, dome8, cam, spp=16, seed=10, max_per_pass=3, show_progress=False)  # 3 + 3 + 2
    c2 = render_olat(parts, dome8, cam, spp=16, seed=11, max_per_pass=3, show_progress=False)
    a1, a2 = olat_pair
    assert c1.shape == a1.shape
    z = _z_scores(c1, c2, a1, a2)
    assert np.abs(z).max() < K_SIGMA, z
    noise = _pix_rel_l1(a1, a2)
    assert _pix_rel_l1(0.5 * (c1 + c2), 0.5 * (a1 + a2)) < 1.2 * noise
    # chunk boundaries keep each condition in its place: a swap of two conditions fails
    sw = c1.copy()
    sw[[2, 3]] = sw[[3, 2]]
    sw2 = c2.copy()
    sw2[[2, 3]] = sw2[[3, 2]]
    assert np.abs(_z_scores(sw, sw2, a1, a2)).max() > K_SIGMA


def test_one_condition_per_pass(mi, parts, cam):
    from vhr.render.olat import render_olat
    from vhr.stage.dome import Dome

    dome = Dome.make("tiny", n_leds=6, diameter=2.0, n_conditions=3, led_radius=0.05)
    a = render_olat(parts, dome, cam, spp=4, seed=0, max_per_pass=1, show_progress=False)
    assert a.shape == (3, 32, 32, 3) and np.isfinite(a).all() and a.max() > 0


# -- OLATSet -------------------------------------------------------------------------------
def test_olat_set_save_load_round_trip(mi, parts, tmp_path):
    from vhr.render.olat import OLATSet, render_olat_set
    from vhr.stage.camera import Camera
    from vhr.stage.dome import Dome

    dome = Dome.make("tiny", n_leds=8, diameter=2.0, n_conditions=4, led_radius=0.05)
    cams = [Camera.look_at(f"cam{k}", [0.6 * np.sin(a), 0.0, 0.6 * np.cos(a)], [0, 0, 0], width=24, height=20,
                           fov_deg=25.0) for k, a in enumerate((0.0, 0.7))]
    s = render_olat_set(parts, dome, cams, spp=2, seed=3, show_progress=False)
    assert s.images.shape == (2, 4, 20, 24, 3)
    out = s.save(tmp_path / "olat")
    back = OLATSet.load(out)
    np.testing.assert_array_equal(back.images, s.images)
    assert back.images.dtype == np.float32
    man = dict(back.manifest)
    assert len(man.pop("files")) == 8
    assert json.loads(json.dumps(s.manifest)) == man
    np.testing.assert_array_equal(back.condition_power, dome.condition_power)
    one = OLATSet.load(out, cameras=[1])
    np.testing.assert_array_equal(one.images[0], s.images[1])
    assert one.manifest["cameras"][0]["name"] == "cam1"
    # saving again over the directory replaces it atomically
    s.save(out)
    np.testing.assert_array_equal(OLATSet.load(out).images, s.images)


def test_olat_set_load_bad_input(tmp_path):
    from vhr.render.olat import OLATSet

    with pytest.raises(InputError, match="OLATSet.load"):
        OLATSet.load(tmp_path / "nothing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="OLATSet.load"):
        OLATSet.load(bad)
    (bad / "manifest.json").write_text(json.dumps({"cameras": []}))
    with pytest.raises(InputError, match="OLATSet.load"):
        OLATSet.load(bad)


# -- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize("spp", [0, -3])
def test_render_olat_bad_spp(mi, parts, dome8, cam, spp):
    from vhr.render.olat import render_olat

    with pytest.raises(InputError, match="spp"):
        render_olat(parts, dome8, cam, spp=spp, show_progress=False)


def test_render_olat_bad_max_per_pass(mi, parts, dome8, cam):
    from vhr.render.olat import render_olat

    with pytest.raises(InputError, match="max_per_pass"):
        render_olat(parts, dome8, cam, spp=1, max_per_pass=0, show_progress=False)


@pytest.mark.parametrize("bad_parts", [[], ["not a part"]])
def test_render_bad_parts(mi, dome8, cam, bad_parts):
    from vhr.render.olat import render_envmap, render_olat, render_patterns
    from vhr.stage.patterns import olat

    with pytest.raises(InputError, match="parts"):
        render_olat(bad_parts, dome8, cam, spp=1, show_progress=False)
    with pytest.raises(InputError, match="parts"):
        render_patterns(bad_parts, dome8, cam, [olat(dome8, 0)], spp=1, show_progress=False)
    with pytest.raises(InputError, match="parts"):
        render_envmap(bad_parts, cam, np.ones((4, 8, 3), np.float32), spp=1)


def test_render_duplicate_part_names(mi, parts, dome8, cam):
    from vhr.render.olat import render_olat

    with pytest.raises(InputError, match="unique"):
        render_olat([parts[0], parts[0]], dome8, cam, spp=1, show_progress=False)


def test_render_patterns_bad_input(mi, parts, dome8, cam):
    from vhr.render.olat import render_patterns
    from vhr.stage.dome import Dome
    from vhr.stage.patterns import olat

    other = Dome.make("other", n_leds=12, diameter=2.0, led_radius=0.05)
    with pytest.raises(InputError, match="LEDs"):  # a pattern of the wrong LED count
        render_patterns(parts, dome8, cam, [olat(other, 0)], spp=1, show_progress=False)
    with pytest.raises(InputError, match="patterns"):
        render_patterns(parts, dome8, cam, [], spp=1, show_progress=False)
    with pytest.raises(InputError, match="patterns"):
        render_patterns(parts, dome8, cam, [np.ones((dome8.n_leds, 3))], spp=1, show_progress=False)
    with pytest.raises(InputError, match="spp"):
        render_patterns(parts, dome8, cam, [olat(dome8, 0)], spp=0, show_progress=False)


def test_render_patterns_all_off_is_black_and_duplicates_reuse(mi, parts, dome8, cam):
    from vhr.render.olat import render_patterns
    from vhr.stage.patterns import Pattern, olat

    off = Pattern(np.zeros((dome8.n_leds, 3)), "off")
    p = olat(dome8, 0)
    out = render_patterns(parts, dome8, cam, [off, p, p], spp=2, show_progress=False)
    assert out[0].max() == 0.0 and out[1].max() > 0
    np.testing.assert_array_equal(out[1], out[2])


def test_integrator_rejects_bad_banks(mi):
    with pytest.raises(Exception, match="bank_sizes"):
        mi.load_dict({"type": "vhr_olat", "emitter_ids": "0,1,2", "bank_sizes": "2,2"})
    with pytest.raises(Exception, match="bank_sizes"):
        mi.load_dict({"type": "vhr_olat", "emitter_ids": "0", "bank_sizes": "1,0"})


# -- the LED build ----------------------------------------------------------------------
@pytest.mark.parametrize("n_on", [10, 200])  # below and above scene._SERIAL_LOAD_LEDS (parallel / serial load)
def test_build_scene_maps_every_emitter_to_its_led(mi, parts, cam, n_on):
    import drjit as dr

    from vhr.render import scene as S
    from vhr.stage.dome import Dome

    assert 10 < S._SERIAL_LOAD_LEDS <= 200
    dome = Dome.make("many", n_leds=300, diameter=2.0, n_conditions=10, led_radius=0.02)
    rng = np.random.default_rng(5)
    on = np.sort(rng.choice(dome.n_leds, n_on, replace=False))
    w = np.zeros((dome.n_leds, 3))
    w[on] = rng.uniform(0.2, 1.0, (n_on, 1))
    scene, led_of_emitter = S.build_scene(parts, cam, dome=dome, led_weights=w, spp=1)
    ems = scene.emitters()
    assert len(ems) == n_on and sorted(led_of_emitter.tolist()) == on.tolist()  # each LED once
    for k, em in enumerate(ems):
        c = np.array(em.get_shape().bbox().center(), dtype=np.float64).reshape(3)
        assert np.linalg.norm(c - dome.led_positions[led_of_emitter[k]]) < 1e-4
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0.0, 0.0, 1.0)  # the disk's front side
        rad = np.asarray(em.eval(si, True)).ravel()
        np.testing.assert_allclose(rad, w[led_of_emitter[k]] * dome.led_radiance, rtol=1e-5)


def test_render_olat_gives_the_built_disks(mi, parts, dome8, cam):
    """render_olat's set_led_tables (the disks as build_scene made them) equals what the
    integrator reads back from the scene's emitters."""
    from vhr.render.olat import set_led_tables
    from vhr.render.scene import build_scene

    w = np.zeros((dome8.n_leds, 3))
    w[np.concatenate(dome8.banks)] = 1.0
    w[dome8.banks[1]] = 0.5
    scene, led_of_emitter = build_scene(parts, cam, dome=dome8, led_weights=w, spp=1)
    emitter_of_led = {int(led): k for k, led in enumerate(led_of_emitter) if led >= 0}
    leds = [int(led) for b in dome8.banks for led in b]
    integ = mi.load_dict({"type": "vhr_olat", "emitter_ids": ",".join(str(emitter_of_led[i]) for i in leds),
                          "bank_sizes": ",".join(str(len(b)) for b in dome8.banks)})
    read = integ._led_geometry(scene)
    set_led_tables(integ, scene, dome8, leds, w)
    g = integ._given_geometry(scene)
    assert g is not None and read["disks"]
    for k in ("pos", "nrm", "area", "power", "axis_u", "axis_v", "disk_area", "radiance"):
        np.testing.assert_allclose(g[k], read[k], rtol=1e-5, atol=1e-6, err_msg=k)
