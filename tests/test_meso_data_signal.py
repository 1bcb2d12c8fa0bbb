"""The data side of vhr.meso that makes the flat-lit texture carry detail: the stage light
(no light from below), the L1-fitted dark-is-deep baseline, pix2pix's random jitter."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.meso import darkdeep as mdd
from vhr.meso import dataset as mds


def _irradiance(env, n):
    from vhr.render.envmap import latlong_directions

    d, sa = latlong_directions(env.shape[0])
    return float(np.sum(env[..., 0] * sa * np.maximum(d @ np.asarray(n, float), 0.0)))


def test_stage_environment_lights_from_above_and_is_normalized():
    env = mds.stage_environment()
    assert env.shape == (64, 128, 3) and env.dtype == np.float32 and (env >= 0).all()
    assert np.allclose(env[..., 0], env[..., 2])                        # white
    # a surface facing the horizon gets the unit uniform environment's irradiance (pi) ...
    for n in ([0, 0, 1], [1, 0, 0], [0, 0, -1]):
        assert _irradiance(env, n) == pytest.approx(np.pi, rel=1e-6)
    # ... one facing up more, down (the body's, the floor's shadow) much less
    up, down = _irradiance(env, [0, 1, 0]), _irradiance(env, [0, -1, 0])
    assert up > 1.8 * np.pi and down < 0.1 * np.pi
    # the irradiance depends on the normal's tilt (what shows the displacement's slopes)
    t = np.radians(10)
    tilt = _irradiance(env, [0, np.sin(t), np.cos(t)]) / np.pi - 1
    assert 0.1 < tilt < 0.25
    # rows: elevation decreases down the map; zero below zero_deg, constant above full_deg
    assert env[0, 0, 0] == env[5, 0, 0] and env[-1, 0, 0] == 0 and env[20, 0, 0] > env[35, 0, 0]
    with pytest.raises(InputError):
        mds.stage_environment(zero_deg=40.0, full_deg=30.0)


def test_dataset_config_light_and_sampler():
    cfg = mds.DatasetConfig()
    assert cfg.light == "stage" and cfg.sampler == "multijitter"
    assert mds.DatasetConfig(light="uniform").sample_key() != cfg.sample_key()
    with pytest.raises(InputError, match="light"):
        mds.DatasetConfig(light="sun")
    with pytest.raises(InputError, match="sampler"):
        mds.DatasetConfig(sampler="sobol2")


def test_weighted_median():
    assert mdd.weighted_median([1.0, 2.0, 3.0], [1, 1, 1]) == 2.0
    assert mdd.weighted_median([1.0, 2.0, 3.0], [1, 1, 5]) == 3.0
    with pytest.raises(InputError):
        mdd.weighted_median([1.0], [0.0])


def _split(rng, scale, n=3, side=64, sc=2):
    """A load_split-like dict whose displacement is dark-is-deep of its input plus noise."""
    import cv2

    from vhr.meso import darkdeep, resize

    tex_in, total = [], []
    for _ in range(n):
        t = np.clip(0.5 + 0.1 * cv2.GaussianBlur(rng.standard_normal((side // sc, side // sc, 3)), (0, 0), 1.0),
                    0, 1).astype(np.float32)
        d = resize(darkdeep.dark_is_deep(t, scale, 7), side) + 0.002 * rng.laplace(size=(side, side))
        tex_in.append(t)
        total.append(d.astype(np.float32))
    ev = np.ones((n, side, side), bool)
    return {"tex_in": np.stack(tex_in), "total": np.stack(total), "eval": ev}


def test_dark_is_deep_fit_is_l1_optimal_on_the_training_set():
    from vhr.meso import darkdeep, resize

    rng = np.random.default_rng(3)
    data = _split(rng, -0.4)
    fit = mdd.fit_dark_is_deep(data, sizes=(5, 7, 9))
    assert fit.size == 7 and fit.scale == pytest.approx(-0.4, rel=0.02)

    def train_l1(scale, size):
        return np.mean([np.abs(resize(darkdeep.dark_is_deep(x, scale, size), 64) - d)
                        for x, d in zip(data["tex_in"], data["total"])])

    assert fit.rms_mm == pytest.approx(train_l1(fit.scale, fit.size), rel=1e-4)
    for f in (0.9, 1.1):                      # no other scale does better on the training L1
        assert train_l1(fit.scale * f, fit.size) >= fit.rms_mm
    ls = mdd.fit_dark_is_deep(data, sizes=(5, 7, 9), criterion="ls")
    assert ls.size == 7 and ls.scale == pytest.approx(-0.4, rel=0.05)
    with pytest.raises(InputError):
        mdd.fit_dark_is_deep(data, criterion="l2")


def test_texture2disp_random_jitter_trains_on_crops_and_resumes(tmp_path):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from vhr.meso import texture2disp as t2d
    from vhr.meso import train

    rng = np.random.default_rng(0)
    texs = rng.uniform(0.3, 0.7, (2, 16, 16, 3)).astype(np.float32)
    disps = (0.1 * rng.standard_normal((2, 16, 16))).astype(np.float32)
    net_cfg = t2d.T2DConfig(depth=2, ngf=4, max_width=8, ndf=4, n_disc_layers=1, dropout=0.0)
    cfg = train.T2DTrainConfig(epochs=2, batch_size=2, seed=1, crop=8, flip=True)
    a = t2d.build(net_cfg, seed=0)
    hist = train.train_texture2disp(a, texs, disps, cfg, checkpoint=tmp_path / "a.pt")
    assert len(hist) == 2 and all(np.isfinite(h["l1_low"]) for h in hist)
    b = t2d.build(net_cfg, seed=0)
    train.train_texture2disp(b, texs, disps, cfg, checkpoint=tmp_path / "b.pt", stop_after=1)
    b2 = t2d.build(net_cfg, seed=5)
    train.train_texture2disp(b2, texs, disps, cfg, checkpoint=tmp_path / "b.pt")
    for k, v in a.state_dict().items():
        assert torch.equal(v, b2.state_dict()[k]), k
    # another jitter is another training run: resuming with it is refused
    with pytest.raises(InputError, match="crop"):
        train.train_texture2disp(t2d.build(net_cfg), texs, disps,
                                 train.T2DTrainConfig(epochs=3, batch_size=2, seed=1, crop=12, flip=True),
                                 checkpoint=tmp_path / "b.pt")
    with pytest.raises(InputError, match="multiple"):
        train.train_texture2disp(t2d.build(net_cfg), texs, disps,
                                 train.T2DTrainConfig(epochs=1, crop=6))
    with pytest.raises(InputError):
        train.T2DTrainConfig(crop=0)
