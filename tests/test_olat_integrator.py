"""The ``vhr_olat`` estimator itself (plugins/olat_integrator.py): known answers, the LED
selection tables, and the shadow-ray mask.

- known answer: a diffuse plane seen from above, lit by a bank of 12 small disks from
  -30 to 80 degrees elevation (a third of them below the horizon), a single disk, and a
  bank entirely below the horizon. The radiance is rho / pi * sum_j L A cos_s cos_l / d^2
  (disks 2 m away, 5 cm radius: the small-source approximation is good to 1e-3); every
  sampler configuration (uniform or cosine LED choice, with or without MIS) must match it
  within KNOWN_TOL, and the bank below the horizon must be exactly black;
- chi-square: picks drawn by the cosine tables follow the probabilities the estimator
  divides by (the estimator is unbiased only if they agree), and every LED keeps at
  least ``defensive / |B|``;
- the mask: no shadow ray for a bank below the horizon, and rays only where the BSDF x
  emitted light is non-zero;
- MIS on a glossy sphere: same mean as without MIS, lower variance;
- the analytic disk path (LEDs sampled from tables, the MIS ray a preliminary
  intersection) gives the images of the emitters' own calls from the same random
  numbers; the LED tables hold the disks' known geometry; a scene with a non-disk LED
  (or ``analytic_disks=False``) takes the emitters' calls; the ``cosine`` tables are
  reused for equal inputs and rebuilt for others;
- given LED tables (``set_led_tables``, as render_olat passes them): the same geometry
  as read from the emitters and the same image from the same samples, bound to their
  scene (another scene reads its own emitters); wrong shapes, a disk not where its
  ``to_world`` says, and non-disk LEDs are refused or fall back.

Measured (this machine, 16x16 px, 64 spp): known-answer errors 0.03-0.46 % (uniform and
cosine, with and without MIS); the cosine tables' pixel variance on bank 0 is 0.35 x
the uniform choice's. The whole file runs in about 5 s.
"""

from __future__ import annotations

import numpy as np
import pytest

KNOWN_TOL = 0.02  # relative; measured 0.03-0.46 %
R_DOME = 2.0
R_LED = 0.05
L_LED = 3.0
RHO = 0.5


@pytest.fixture(scope="module")
def mi():
    from vhr import backend

    return backend.init()


def _led_dirs():
    el = np.radians(np.linspace(-30.0, 80.0, 12))
    az = np.radians(np.arange(12) * 137.5)
    bank0 = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    bank1 = np.array([[0.3, 0.2, 0.9]]) / np.linalg.norm([0.3, 0.2, 0.9])
    el2 = np.radians([-20.0, -45.0, -70.0])
    bank2 = np.stack([np.cos(el2), np.zeros(3), np.sin(el2)], 1)
    return [bank0, bank1, bank2]


def _plane_scene(mi, res=16, spp=64):
    banks = _led_dirs()
    d = {"type": "scene",
         "plane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([0.5, 0.5, 1.0]),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": RHO}}},
         "sensor": {"type": "perspective", "fov": 1.0,
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 1], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "gaussian"}},
                    "sampler": {"type": "independent", "sample_count": spp}}}
    pos = []
    for b, dirs in enumerate(banks):
        for k, u in enumerate(dirs):
            p = (R_DOME * u).tolist()
            up = [0.0, 0.0, 1.0] if abs(u[2]) < 0.99 else [1.0, 0.0, 0.0]
            d[f"led_{b}_{k}"] = {
                "type": "disk",
                "to_world": mi.ScalarTransform4f().look_at(origin=p, target=[0, 0, 0], up=up)
                @ mi.ScalarTransform4f().scale([R_LED, R_LED, 1.0]),
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": L_LED}}}
            pos.append(p)
    scene = mi.load_dict(d)
    pos = np.array(pos)
    ids = []
    for em in scene.emitters():  # emitter index of each LED, in bank order
        c = np.array(em.get_shape().bbox().center()).reshape(3)
        ids.append(int(np.argmin(np.linalg.norm(pos - c, axis=1))))
    order = np.argsort(ids)  # LED k -> emitter order[k]
    sizes = [len(b) for b in banks]
    return scene, [int(i) for i in order], sizes, banks


def _analytic(banks):
    out = []
    for dirs in banks:
        cs = np.maximum(dirs[:, 2], 0.0)  # cosine at the plane (normal +z); LEDs face the centre
        out.append(RHO / np.pi * np.sum(L_LED * np.pi * R_LED**2 * cs / R_DOME**2))
    return np.array(out)


def _integrator(mi, ids, sizes, **kw):
    d = {"type": "vhr_olat", "emitter_ids": ",".join(map(str, ids)), "bank_sizes": ",".join(map(str, sizes))}
    d.update(kw)
    return mi.load_dict(d)


def _render(mi, scene, integ, seed=0, spp=64):
    img = np.asarray(mi.render(scene, integrator=integ, seed=seed, spp=spp), dtype=np.float64)
    C = len(integ.aov_names()) // 3
    return np.moveaxis(img[..., 3:].reshape(img.shape[0], img.shape[1], C, 3), 2, 0)


@pytest.mark.parametrize("led_sampling,mis", [("uniform", False), ("uniform", True), ("cosine", False),
                                              ("cosine", True)])
def test_known_answer_diffuse_plane(mi, led_sampling, mis):
    scene, ids, sizes, banks = _plane_scene(mi)
    integ = _integrator(mi, ids, sizes, led_sampling=led_sampling, mis=mis)
    img = _render(mi, scene, integ)
    want = _analytic(banks)
    assert want[0] > 0 and want[1] > 0 and want[2] == 0
    got = img.mean(axis=(1, 2, 3))
    rel = np.abs(got[:2] / want[:2] - 1.0)
    assert rel.max() < KNOWN_TOL, (got, want)
    assert img[2].max() == 0.0  # below the horizon: black
    assert np.isfinite(img).all() and img.min() >= 0.0
    # a wrong estimator (no division by the selection probability) fails the same check
    assert abs(got[0] / sizes[0] / want[0] - 1.0) > 10 * KNOWN_TOL


def test_cosine_lowers_variance_on_the_plane(mi):
    """A third of bank 0 is below the horizon: the cosine tables avoid those LEDs."""
    scene, ids, sizes, _ = _plane_scene(mi)
    var = {}
    for s in ("uniform", "cosine"):
        integ = _integrator(mi, ids, sizes, led_sampling=s, mis=False)
        a, b = (_render(mi, scene, integ, seed=k)[0] for k in (1, 2))
        var[s] = np.mean((a - b) ** 2)
    assert var["cosine"] < 0.7 * var["uniform"], var


def test_cosine_tables_chi_square(mi):
    import drjit as dr
    from scipy.stats import chisquare

    scene, ids, sizes, _ = _plane_scene(mi)
    defensive = 0.1
    integ = _integrator(mi, ids, sizes, led_sampling="cosine", defensive=defensive)
    pmf = integ.led_pmf_table(scene)
    assert pmf.shape == (3, 32 * 32, 16)
    np.testing.assert_allclose(pmf.sum(-1), 1.0, atol=1e-9)
    for c, s in enumerate(sizes):
        assert (pmf[c, :, :s] >= defensive / s - 1e-12).all()
        assert (pmf[c, :, s:] == 0).all()
    # bins where the tables are far from uniform: the bin of +z and one of -x
    from vhr.plugins.olat_integrator import _octahedral_bin

    cdf = integ._cdf(scene)
    rng = np.random.default_rng(3)
    n = 200_000
    for normal in ([0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]):
        nb = _octahedral_bin(mi.Vector3f(*normal), 32)
        u = mi.Float(rng.random(n).astype(np.float32))
        nbin = dr.gather(mi.UInt32, nb, mi.UInt32(np.zeros(n, np.uint32)))
        c = mi.UInt32(np.zeros(n, np.uint32))
        pick, size, p = integ._pick(c, u, nbin, cdf, mi.Bool(True))
        pick, p = np.asarray(pick), np.asarray(p)
        counts = np.bincount(pick, minlength=sizes[0])
        want = pmf[0, int(np.asarray(nb)[0]), :sizes[0]]
        # the probability returned with each pick is the table's (what the estimator divides by)
        np.testing.assert_allclose(p, want[pick], rtol=1e-5)
        assert counts.sum() == n and len(counts) == sizes[0]
        assert chisquare(counts, want * n).pvalue > 1e-3, (counts, want * n)
        # and pmf lookups by slot agree with the picks' probabilities
        slots = mi.UInt32(np.arange(sizes[0], dtype=np.uint32))
        q = integ._pmf(mi.UInt32(0), slots, mi.UInt32(sizes[0]), dr.gather(mi.UInt32, nb, mi.UInt32(0)), cdf,
                       mi.Bool(True))
        np.testing.assert_allclose(np.asarray(q), want, rtol=1e-5)
    # +z normal: the LED well below the horizon (-30 degrees; the margin for the 1 m plane
    # seen from 2 m is 21 degrees) gets the defensive share only
    below = np.flatnonzero(_led_dirs()[0][:, 2] < -0.45)
    assert len(below) == 1
    nb = int(np.asarray(_octahedral_bin(mi.Vector3f(0.0, 0.0, 1.0), 32))[0])
    np.testing.assert_allclose(pmf[0, nb, below], defensive / sizes[0], rtol=1e-9)


def test_shadow_rays_only_where_the_bsdf_is_non_zero(mi):
    import drjit as dr

    scene, ids, sizes, banks = _plane_scene(mi)
    integ = _integrator(mi, ids, sizes, led_sampling="uniform")
    sensor = scene.sensors()[0]
    n = 4096
    rng = np.random.default_rng(0)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, n)
    ray, _ = sensor.sample_ray_differential(0.0, 0.0, mi.Point2f(rng.random(n), rng.random(n)), mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    active = si.is_valid()
    assert dr.all(active)
    bsdf = si.bsdf(ray)
    nbin, cdf = integ.prepare(scene, si)
    frac = []
    for c in range(3):
        _, ok, val = integ.light_sample(scene, si, bsdf, sampler, mi.UInt32(c), nbin, cdf, active)
        ok, val = np.asarray(ok), np.asarray(val)
        assert (ok == (np.abs(val).max(axis=0) > 0)).all()
        frac.append(ok.mean())
    assert frac[2] == 0.0  # the bank below the horizon: no shadow rays
    assert frac[1] == 1.0  # a single LED above it: every sample
    z = banks[0][:, 2]
    above = (z > 1e-9).mean() + 0.5 * (np.abs(z) < 1e-9).mean()  # the LED at 0 degrees: half its disk
    assert abs(frac[0] - above) < 0.02, (frac[0], above)  # uniform picks: the LEDs above


def test_mis_unbiased_and_lower_variance_on_glossy(mi):
    scene_d = {"type": "scene",
               "ball": {"type": "sphere", "radius": 0.3,
                        "bsdf": {"type": "principled", "base_color": {"type": "rgb", "value": 0.3},
                                 "roughness": 0.08, "specular": 1.0}},
               "sensor": {"type": "perspective", "fov": 40.0,
                          "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 1.5], target=[0, 0, 0],
                                                                     up=[0, 1, 0]),
                          "film": {"type": "hdrfilm", "width": 24, "height": 24},
                          "sampler": {"type": "independent", "sample_count": 32}}}
    dirs = np.array([[0.2 * np.cos(a), 0.2 * np.sin(a), 1.0] for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for k, u in enumerate(dirs):
        scene_d[f"led{k}"] = {"type": "disk",
                              "to_world": mi.ScalarTransform4f().look_at(origin=(3.0 * u).tolist(), target=[0, 0, 0],
                                                                         up=[0, 1, 0])
                              @ mi.ScalarTransform4f().scale([0.1, 0.1, 1.0]),
                              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 20.0}}}
    scene = mi.load_dict(scene_d)
    ids, sizes = list(range(8)), [8]
    out = {}
    for mis in (False, True):
        integ = _integrator(mi, ids, sizes, led_sampling="uniform", mis=mis)
        out[mis] = [_render(mi, scene, integ, seed=s, spp=32)[0] for s in range(4)]
    m = {k: np.mean([x.mean() for x in v]) for k, v in out.items()}
    var = {k: np.mean([np.mean((v[i] - v[i + 1]) ** 2) / 2 for i in (0, 2)]) for k, v in out.items()}
    se = np.sqrt(sum(np.var([x.mean() for x in v], ddof=1) / len(v) for v in out.values()))
    assert abs(m[True] - m[False]) < 5 * se + 1e-3 * m[False], (m, se)
    assert var[True] < 0.8 * var[False], var


def test_bad_properties(mi):
    base = {"type": "vhr_olat", "emitter_ids": "0,1", "bank_sizes": "2"}
    with pytest.raises(Exception, match="led_sampling"):
        mi.load_dict(dict(base, led_sampling="bsdf"))
    with pytest.raises(Exception, match="normal_bins"):
        mi.load_dict(dict(base, normal_bins=0))
    with pytest.raises(Exception, match="defensive"):
        mi.load_dict(dict(base, defensive=0.0))


def test_analytic_disks_equal_the_emitter_calls(mi):
    """The analytic disk path (LEDs sampled from per-LED tables, the MIS ray a preliminary
    intersection) draws the same points as Mitsuba's disk emitters from the same random
    numbers: the images agree to float rounding, with and without MIS."""
    scene, ids, sizes, _ = _plane_scene(mi, res=8, spp=16)
    for mis in (False, True):
        img = {a: _render(mi, scene, _integrator(mi, ids, sizes, mis=mis, analytic_disks=a), seed=3, spp=16)
               for a in (True, False)}
        np.testing.assert_allclose(img[True], img[False], rtol=1e-4, atol=1e-6 * img[False].max())  # measured 3.5e-6
        assert img[True].max() > 0


def test_led_geometry_of_the_disks(mi):
    import drjit as dr

    scene, ids, sizes, banks = _plane_scene(mi, res=4, spp=1)
    integ = _integrator(mi, ids, sizes)
    g = integ._led_geometry(scene)
    assert g["disks"]
    dirs = np.concatenate(banks)
    np.testing.assert_allclose(g["pos"], R_DOME * dirs, atol=1e-5)
    np.testing.assert_allclose(g["nrm"], -dirs, atol=1e-5)  # facing the centre
    np.testing.assert_allclose(g["disk_area"], np.pi * R_LED**2, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(g["axis_u"], axis=1), R_LED, rtol=1e-5)
    np.testing.assert_allclose((g["axis_u"] * g["axis_v"]).sum(1), 0.0, atol=1e-7)
    np.testing.assert_allclose(g["radiance"], L_LED, rtol=1e-6)
    # not every LED a uniform area disk (here: one rectangle): the emitter calls
    d = {"type": "scene", "sensor": {"type": "perspective"},
         "led0": {"type": "disk", "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}},
         "led1": {"type": "rectangle", "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}}
    two = mi.load_dict(d)
    integ = _integrator(mi, [0, 1], [2])
    assert not integ._led_geometry(two)["disks"]
    si = dr.zeros(mi.SurfaceInteraction3f, 1)
    assert not integ.prepare(two, si)[1].disks
    assert not _integrator(mi, ids, sizes, analytic_disks=False).prepare(scene, si)[1].disks


def test_cosine_tables_are_reused(mi):
    from vhr.plugins import olat_integrator as P

    scene, ids, sizes, _ = _plane_scene(mi, res=4, spp=1)
    a = np.asarray(_integrator(mi, ids, sizes)._cdf(scene))
    n = len(P._CDF_CACHE)
    b = np.asarray(_integrator(mi, ids, sizes)._cdf(scene))  # a new integrator, same inputs: a hit
    assert len(P._CDF_CACHE) == n and np.array_equal(a, b)
    c = np.asarray(_integrator(mi, ids, sizes, defensive=0.5)._cdf(scene))
    assert not np.array_equal(a, c) and len(P._CDF_CACHE) == min(n + 1, P._CDF_CACHE_SIZE)
    pmf = _integrator(mi, ids, sizes, defensive=0.5).led_pmf_table(scene)
    cdf = np.cumsum(pmf, axis=-1)
    for k, s in enumerate(sizes):
        cdf[k, :, s - 1:] = 1.0
    np.testing.assert_allclose(c, cdf.astype(np.float32).ravel(), rtol=0, atol=0)


def _plane_tables(mi, scene, ids):
    """(to_world, radiance) of the plane scene's LEDs in bank order, as _plane_scene built them."""
    out = []
    for dirs in _led_dirs():
        for u in dirs:
            up = [0.0, 0.0, 1.0] if abs(u[2]) < 0.99 else [1.0, 0.0, 0.0]
            m = mi.ScalarTransform4f().look_at(origin=(R_DOME * u).tolist(), target=[0, 0, 0], up=up) \
                @ mi.ScalarTransform4f().scale([R_LED, R_LED, 1.0])
            out.append(np.asarray(m.matrix, dtype=np.float64))
    return np.stack(out), np.full((len(out), 3), L_LED)


@pytest.mark.parametrize("led_sampling,mis", [("cosine", True), ("uniform", False)])
def test_given_led_tables_equal_the_emitter_reads(mi, led_sampling, mis):
    """LED tables given at construction (set_led_tables, as render_olat does) hold the
    geometry read from the emitters and give the same image from the same samples; they
    are bound to their scene: another scene reads its own emitters."""
    scene, ids, sizes, _ = _plane_scene(mi, res=8, spp=16)
    integ = _integrator(mi, ids, sizes, led_sampling=led_sampling, mis=mis)
    read = _render(mi, scene, integ, seed=3, spp=16)
    g_read = integ._led_geometry(scene)
    m, rad = _plane_tables(mi, scene, ids)
    integ.set_led_tables(scene, m, rad)
    g = integ._given_geometry(scene)
    assert g is not None and g["disks"]
    for k in ("pos", "nrm", "area", "power", "axis_u", "axis_v", "disk_area", "radiance"):
        np.testing.assert_allclose(g[k], g_read[k], rtol=1e-5, atol=1e-6, err_msg=k)
    assert np.array_equal(g["shape_reg"], g_read["shape_reg"])
    given = _render(mi, scene, integ, seed=3, spp=16)
    np.testing.assert_allclose(given, read, rtol=1e-4, atol=1e-5 * read.max())
    assert read.max() > 0
    # the kept tables again (to float rounding: the film's threads add in any order)
    np.testing.assert_allclose(_render(mi, scene, integ, seed=3, spp=16), given, rtol=1e-5, atol=1e-7 * read.max())
    # another scene of the same layout: not bound, its own emitters are read
    other, ids2, _, _ = _plane_scene(mi, res=8, spp=16)
    assert integ._given_geometry(other) is None
    fresh = _integrator(mi, ids2, sizes, led_sampling=led_sampling, mis=mis)
    np.testing.assert_allclose(_render(mi, other, integ, seed=4, spp=16), _render(mi, other, fresh, seed=4, spp=16),
                               rtol=1e-5, atol=1e-7 * read.max())


def test_set_led_tables_bad_input_and_non_disks(mi):
    import drjit as dr

    scene, ids, sizes, _ = _plane_scene(mi, res=4, spp=1)
    integ = _integrator(mi, ids, sizes)
    m, rad = _plane_tables(mi, scene, ids)
    with pytest.raises(ValueError, match="to_world"):
        integ.set_led_tables(scene, m[:-1], rad[:-1])
    with pytest.raises(ValueError, match="radiance"):
        integ.set_led_tables(scene, m, rad[:, :2])
    moved = m.copy()
    moved[3, :3, 3] += 0.01  # one LED 1 cm off: not this scene's disks
    with pytest.raises(ValueError, match="LED 3"):
        integ.set_led_tables(scene, moved, rad)
    off = _integrator(mi, ids, sizes, analytic_disks=False)
    off.set_led_tables(scene, m, rad)  # the emitters' calls were asked for: tables not used
    assert off._given_geometry(scene) is None
    d = {"type": "scene", "sensor": {"type": "perspective"},
         "led0": {"type": "disk", "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}},
         "led1": {"type": "rectangle", "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}}
    two = mi.load_dict(d)
    integ = _integrator(mi, [0, 1], [2])
    integ.set_led_tables(two, np.stack([np.eye(4)] * 2), np.ones((2, 3)))  # a rectangle: not a disk table
    assert integ._given_geometry(two) is None
    assert not integ.prepare(two, dr.zeros(mi.SurfaceInteraction3f, 1))[1].disks
