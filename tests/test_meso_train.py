"""Resumable training loops for Texture2Disp and SR (vhr.meso.train)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.meso import superres, train  # noqa: E402
from vhr.meso import texture2disp as t2d  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")
    torch.set_num_threads(1)
    torch.manual_seed(0)


def _pairs(n=3, s=32, seed=0):
    """Textures whose darkening follows a displacement with medium and high bands."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:s, 0:s] / s
    disps, texs = [], []
    for k in range(n):
        med = 1.5 * np.sin(2 * np.pi * (x + 0.3 * k))
        high = 0.05 * rng.standard_normal((s, s))
        d = med + high
        tex = np.clip(0.5 + 0.05 * med + 2.0 * high, 0, 1)[..., None] * np.array([1.0, 0.8, 0.7])
        disps.append(d.astype(np.float32))
        texs.append(tex.astype(np.float32))
    return np.stack(texs), np.stack(disps)


TINY = t2d.T2DConfig(depth=3, ngf=4, max_width=16, ndf=4, n_disc_layers=1, dropout=0.5, n_dropout=1)


def _params(net):
    return {k: v.clone() for k, v in net.state_dict().items()}


def test_texture2disp_resume_equals_uninterrupted(tmp_path):
    texs, disps = _pairs()
    cfg = train.T2DTrainConfig(epochs=3, batch_size=2, seed=4)
    a = t2d.build(TINY, seed=1)
    hist_a = train.train_texture2disp(a, texs, disps, cfg, checkpoint=tmp_path / "a.pt")
    b = t2d.build(TINY, seed=1)
    train.train_texture2disp(b, texs, disps, cfg, checkpoint=tmp_path / "b.pt", stop_after=1)
    state = torch.random.get_rng_state()
    b2 = t2d.build(TINY, seed=99)            # a fresh process: other weights, other global RNG
    torch.manual_seed(12345)
    hist_b = train.train_texture2disp(b2, texs, disps, cfg, checkpoint=tmp_path / "b.pt")
    pa, pb = _params(a), _params(b2)
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    assert hist_a == hist_b and [h["epoch"] for h in hist_a] == [1, 2, 3]
    # the caller's RNG is untouched by training (fork_rng)
    torch.random.set_rng_state(state)
    s0 = torch.random.get_rng_state()
    train.train_texture2disp(t2d.build(TINY), texs, disps, train.T2DTrainConfig(epochs=1, batch_size=3))
    assert torch.equal(s0, torch.random.get_rng_state())
    # a different seed gives a different run (the test can fail)
    c = t2d.build(TINY, seed=1)
    train.train_texture2disp(c, texs, disps, train.T2DTrainConfig(epochs=3, batch_size=2, seed=5))
    assert any(not torch.equal(pa[k], v) for k, v in _params(c).items())


def test_weight_average_resumes_and_is_the_running_mean(tmp_path):
    texs, disps = _pairs()
    cfg = train.T2DTrainConfig(epochs=3, batch_size=2, seed=4, ema=0.9)
    a = t2d.build(TINY, seed=1)
    train.train_texture2disp(a, texs, disps, cfg, checkpoint=tmp_path / "a.pt")
    b = t2d.build(TINY, seed=1)
    train.train_texture2disp(b, texs, disps, cfg, checkpoint=tmp_path / "b.pt", stop_after=2)
    b2 = t2d.build(TINY, seed=99)
    train.train_texture2disp(b2, texs, disps, cfg, checkpoint=tmp_path / "b.pt")
    for k, v in _params(a).items():
        assert torch.equal(v, _params(b2)[k]), k             # the average resumes exactly too
    ck = torch.load(tmp_path / "a.pt", weights_only=True)
    raw = t2d.build(TINY)
    raw.load_state_dict(ck["model"])
    gen = [p for p in a.generators()]
    assert all(torch.equal(s, p.detach()) for s, p in zip(ck["ema_g"]["shadow"], gen))
    assert any(not torch.equal(p.detach(), q.detach()) for p, q in zip(gen, raw.generators()))
    # the discriminators are not averaged
    assert all(torch.equal(p.detach(), q.detach()) for p, q in zip(a.discriminators(), raw.discriminators()))
    # a decay near 0 keeps the last step's weights: the average is the raw end point
    c = t2d.build(TINY, seed=1)
    train.train_texture2disp(c, texs, disps, train.T2DTrainConfig(epochs=3, batch_size=2, seed=4, ema=1e-9))
    for p, q in zip(c.generators(), raw.generators()):
        torch.testing.assert_close(p.detach(), q.detach(), rtol=1e-6, atol=1e-8)
    with pytest.raises(InputError, match="'ema' must be in"):
        train.T2DTrainConfig(ema=1.0)


def test_texture2disp_resume_refuses_other_settings(tmp_path):
    texs, disps = _pairs(2, 16)
    ck = tmp_path / "c.pt"
    train.train_texture2disp(t2d.build(TINY), texs, disps, train.T2DTrainConfig(epochs=1), checkpoint=ck)
    other = t2d.T2DConfig(depth=3, ngf=8, max_width=16, ndf=4, n_disc_layers=1)
    with pytest.raises(InputError, match="'net' must have the checkpoint's architecture"):
        train.train_texture2disp(t2d.build(other), texs, disps, train.T2DTrainConfig(epochs=2), checkpoint=ck)
    with pytest.raises(InputError, match="'cfg' must match the checkpoint's training settings.*lr"):
        train.train_texture2disp(t2d.build(TINY), texs, disps, train.T2DTrainConfig(epochs=2, lr=1e-3),
                                 checkpoint=ck)
    with pytest.raises(InputError, match="must be a vhr.meso.train.SuperRes checkpoint"):
        train.train_superres(superres.build(superres.SRConfig.small()), [np.zeros((64, 64))], checkpoint=ck)
    # other data (here: other targets, as another atlas prior gives) is refused, the same data resumes
    with pytest.raises(InputError, match="'checkpoint' .* was trained on other data"):
        train.train_texture2disp(t2d.build(TINY), texs, disps - 0.1, train.T2DTrainConfig(epochs=2), checkpoint=ck)
    assert len(train.train_texture2disp(t2d.build(TINY), texs, disps, train.T2DTrainConfig(epochs=2),
                                        checkpoint=ck)) == 2
    sr_ck = tmp_path / "sr.pt"
    train.train_superres(superres.build(superres.SRConfig.small()), [np.zeros((64, 64))],
                         train.SRTrainConfig(epochs=1, steps_per_epoch=1, batch_size=2), checkpoint=sr_ck)
    with pytest.raises(InputError, match="was trained on other data"):
        train.train_superres(superres.build(superres.SRConfig.small()), [np.ones((64, 64))],
                             train.SRTrainConfig(epochs=2, steps_per_epoch=1, batch_size=2), checkpoint=sr_ck)


def test_checkpoints_from_before_the_data_digest_still_resume(tmp_path):
    texs, disps = _pairs(2, 16)
    ck = tmp_path / "c.pt"
    train.train_texture2disp(t2d.build(TINY), texs, disps, train.T2DTrainConfig(epochs=1), checkpoint=ck)
    old = torch.load(ck, weights_only=True)
    del old["data_digest"]
    torch.save(old, ck)
    assert len(train.train_texture2disp(t2d.build(TINY), texs, disps - 0.1, train.T2DTrainConfig(epochs=2),
                                        checkpoint=ck)) == 2


def test_texture2disp_learns_both_bands():
    texs, disps = _pairs(2, 32)
    net = t2d.build(t2d.T2DConfig(depth=3, ngf=8, max_width=32, ndf=4, n_disc_layers=1, dropout=0.0), seed=0)
    hist = train.train_texture2disp(net, texs, disps, train.T2DTrainConfig(epochs=30, batch_size=2, lr=5e-3))
    assert hist[-1]["l1_low"] < 0.4 * hist[0]["l1_low"]
    assert hist[-1]["l1_high"] < 0.6 * hist[0]["l1_high"]


def test_small_texture2disp_trains_at_128():
    texs, disps = _pairs(1, 128)
    net = t2d.build(t2d.T2DConfig.small())
    before = t2d.predict(net, texs[0])[1]
    hist = train.train_texture2disp(net, texs, disps, train.T2DTrainConfig(epochs=2, lr=1e-3))
    assert all(np.isfinite(v) for h in hist for v in h.values())
    assert not np.array_equal(before, t2d.predict(net, texs[0])[1])


def test_superres_resume_equals_uninterrupted_and_learns(tmp_path):
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:128, 0:128] / 128
    maps = [np.sin(2 * np.pi * (6 * x + 3 * y + k)) + 0.1 * rng.standard_normal((128, 128)) for k in range(2)]
    cfg = train.SRTrainConfig(epochs=4, steps_per_epoch=5, batch_size=4, seed=2)
    small = superres.SRConfig.small()
    a = superres.build(small, seed=0)
    ha = train.train_superres(a, maps, cfg, checkpoint=tmp_path / "a.pt")
    b = superres.build(small, seed=0)
    train.train_superres(b, maps, cfg, checkpoint=tmp_path / "b.pt", stop_after=2)
    b2 = superres.build(small, seed=7)
    hb = train.train_superres(b2, maps, cfg, checkpoint=tmp_path / "b.pt")
    for k, v in a.state_dict().items():
        assert torch.equal(v, b2.state_dict()[k]), k
    assert ha == hb and len(ha) == 4
    # more epochs continue from the checkpoint (epochs may grow) and the loss goes down
    more = train.SRTrainConfig(epochs=12, steps_per_epoch=5, batch_size=4, seed=2)
    h = train.train_superres(b2, maps, more, checkpoint=tmp_path / "b.pt")
    assert len(h) == 12 and h[-1]["mse"] < h[0]["mse"]


def _pores(n, seed):
    """Sparse dark pits (-3 at most), blurred: sub-texel detail that bicubic cannot restore."""
    import cv2

    r = np.random.default_rng(seed)
    img = np.zeros((n, n))
    ys, xs = r.integers(0, n, (2, n * n // 40))
    img[ys, xs] = -1.0
    img = cv2.GaussianBlur(img, (0, 0), 1.5)
    return (img / np.abs(img).max() * 3).astype(np.float32)


def test_trained_superres_beats_bicubic_on_a_held_out_map():
    net = superres.build(superres.SRConfig.small())
    train.train_superres(net, [_pores(128, 0)], train.SRTrainConfig(epochs=4, steps_per_epoch=10, batch_size=8,
                                                                     lr=3e-3))
    test = _pores(128, 1)
    lr = superres.downsample(test)
    up = superres.upscale(net, lr).image                       # grid of patches + quilting
    bic = torch.nn.functional.interpolate(torch.from_numpy(lr)[None, None], scale_factor=4,
                                          mode="bicubic").numpy()[0, 0]
    assert np.mean((up - test) ** 2) < 0.95 * np.mean((bic - test) ** 2)


def test_atlas_prior_is_the_low_passed_statistic():
    rng = np.random.default_rng(3)
    maps = rng.normal(0, 0.05, (5, 48, 48)).astype(np.float32)
    maps[:2, 20:28] -= 1.0                   # a deep fold in two of five maps: in the mean, not the median
    mean, median = train.atlas_prior(maps, 4), train.atlas_prior(maps, 4, "median")
    assert mean.shape == median.shape == (48, 48)
    assert mean[24, 24] < -0.3 and abs(median[24, 24]) < 0.1
    np.testing.assert_allclose(train.input_targets(maps, mean, 4).shape, (5, 12, 12))
    with pytest.raises(InputError, match="'stat' must be"):
        train.atlas_prior(maps, 4, "mode")


def test_settings_prior_stat():
    from vhr.meso.settings import Settings

    assert Settings().prior_stat == "mean" and Settings.evaluation().prior_stat == "median"
    with pytest.raises(InputError, match="'prior_stat' must be 'mean' or 'median'"):
        Settings(prior_stat="mode")
