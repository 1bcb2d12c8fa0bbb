"""``vhr_olat``'s own film (plugins/olat_film.py) against Mitsuba's: same seed, same samples,
so the same image to float rounding, for each pixel filter, with alpha, with a crop; and
Mitsuba's film where the own film does not apply."""

from __future__ import annotations

import numpy as np
import pytest

R_DOME, R_LED, L_LED = 2.0, 0.08, 40.0


@pytest.fixture(scope="module")
def mi():
    from vhr import backend

    return backend.init()


def _scene(mi, rfilter="gaussian", pixel_format="rgb", crop=None, sensor="perspective", spp=8, sampler="independent"):
    """A diffuse plane under a glossy occluding sphere (MIS hits, shadows), three banks of disk LEDs."""
    film = {"type": "hdrfilm", "width": 24, "height": 20, "rfilter": {"type": rfilter}, "pixel_format": pixel_format}
    if crop:
        film.update(crop_offset_x=crop[0], crop_offset_y=crop[1], crop_width=crop[2], crop_height=crop[3])
    cam = {"type": sensor, "fov": 40.0, "film": film, "sampler": {"type": sampler, "sample_count": spp},
           "to_world": mi.ScalarTransform4f().look_at(origin=[0, -1.2, 1.6], target=[0, 0, 0.1], up=[0, 0, 1])}
    if sensor == "thinlens":
        cam.update(aperture_radius=0.02, focus_distance=2.0)
    d = {"type": "scene", "sensor": cam,
         "plane": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
         "ball": {"type": "sphere", "center": [0.1, 0.0, 0.35], "radius": 0.2,
                  "bsdf": {"type": "roughplastic", "alpha": 0.08}}}
    rng = np.random.default_rng(3)
    sizes = [4, 3, 5]
    k = 0
    for b, n in enumerate(sizes):
        for _ in range(n):
            u = rng.normal(size=3)
            u[2] = abs(u[2]) + 0.3 * b
            u /= np.linalg.norm(u)
            up = [0.0, 0.0, 1.0] if abs(u[2]) < 0.99 else [1.0, 0.0, 0.0]
            d[f"led_{k:02d}"] = {
                "type": "disk",
                "to_world": mi.ScalarTransform4f().look_at(origin=(R_DOME * u).tolist(), target=[0, 0, 0], up=up)
                @ mi.ScalarTransform4f().scale([R_LED, R_LED, 1.0]),
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": L_LED}}}
            k += 1
    scene = mi.load_dict(d)
    return scene, ",".join(str(i) for i in range(k)), ",".join(map(str, sizes))


def _pair(mi, spp=8, seed=3, **kw):
    scene, ids, sizes = _scene(mi, spp=spp, **kw)
    out = []
    for own in (False, True):
        integ = mi.load_dict({"type": "vhr_olat", "emitter_ids": ids, "bank_sizes": sizes, "own_film": own})
        out.append(np.asarray(mi.render(scene, integrator=integ, seed=seed, spp=spp), dtype=np.float64))
    return out


@pytest.mark.parametrize("rfilter", ["gaussian", "box", "tent", "lanczos"])
def test_own_film_equals_mitsubas_film_for_the_same_samples(mi, rfilter):
    ref, own = _pair(mi, rfilter=rfilter)
    assert ref.shape == own.shape == (20, 24, 3 + 3 * 3)
    scale = np.abs(ref).max()
    assert scale > 0.01 and np.count_nonzero(ref[..., 3:]) > 0.5 * ref[..., 3:].size
    assert np.abs(own - ref).max() <= 1e-5 * scale
    # R, G, B: the sum over the conditions, as Mitsuba's film gets it from ``sample``
    assert np.allclose(own[..., :3], own[..., 3:].reshape(20, 24, 3, 3).sum(2), rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.parametrize("sampler", ["multijitter", "stratified"])
def test_own_film_draws_the_samples_of_any_sampler_as_mitsuba_does(mi, sampler):
    ref, own = _pair(mi, spp=9, sampler=sampler)  # strata from the lane's index within its pixel
    assert np.abs(own - ref).max() <= 1e-5 * np.abs(ref).max()


def test_own_film_with_alpha_and_a_crop(mi):
    ref, own = _pair(mi, pixel_format="rgba", crop=(5, 3, 14, 11))
    assert ref.shape == own.shape == (11, 14, 4 + 3 * 3)
    assert 0.0 < ref[..., 3].mean() <= 1.0
    assert np.abs(own - ref).max() <= 1e-5 * np.abs(ref).max()


def test_own_film_differs_only_by_noise_for_another_seed(mi):
    ref, _ = _pair(mi, seed=3)
    _, own = _pair(mi, seed=4)
    assert np.abs(own - ref).max() > 1e-4  # a different seed: other samples (the test above can fail)
    assert abs(own[..., 3:].mean() / ref[..., 3:].mean() - 1.0) < 0.1


def test_sensors_the_own_film_does_not_handle_use_mitsubas(mi, monkeypatch):
    from vhr.plugins import olat_film

    scene, ids, sizes = _scene(mi, sensor="thinlens")
    assert "ThinLensCamera" in olat_film.supported(scene.sensors()[0], 8)
    assert olat_film.supported(_scene(mi)[0].sensors()[0], 8) is None

    def refuse(*a, **k):
        raise AssertionError("the own film was used for a thin-lens camera")

    monkeypatch.setattr(olat_film, "render", refuse)
    ref, own = _pair(mi, sensor="thinlens")  # both through Mitsuba's film (atomic adds: float order differs)
    assert np.abs(own - ref).max() <= 1e-5 * np.abs(ref).max()
