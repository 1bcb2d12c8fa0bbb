"""Texture2Disp (seed 4.4), the x4 sub-pixel SR network (4.5) and full inference (Fig. 4.1)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.meso import infer, superres  # noqa: E402
from vhr.meso import texture2disp as t2d  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    torch.manual_seed(0)


@pytest.fixture
def np_rng():
    return np.random.default_rng(5)


def test_unet_and_patchgan_structure():
    cfg = t2d.T2DConfig.small()
    net = t2d.build(cfg)
    assert len(net.gen_low.down) == 4 and len(net.gen_low.up) == 4
    x = torch.rand(2, 3, 128, 128) * 2 - 1
    with torch.no_grad():
        lo, hi = net(x)
    assert lo.shape == hi.shape == (2, 1, 128, 128)
    assert 0 < float(lo.min()) and float(lo.max()) < 1          # sigmoid: the D_L encoding's range
    assert float(hi.min()) < 0 < float(hi.max())                 # linear: 64 D_H is unbounded
    assert net.disc_low(x, lo).shape == (2, 1, 30, 30)           # a grid of patch decisions
    # the skips carry detail: a one-texel change of the input changes the output most there
    # (instance norm and the deep levels spread a little of it everywhere)
    x2 = x.clone()
    x2[:, :, 64, 64] += 1.0
    with torch.no_grad():
        d = (net(x2)[1] - hi).abs()[0, 0]
    assert float(d[64, 64]) > 10 * float(d[:32].max()) and float(d[64, 64]) > 50 * float(d.median())
    # the full-size generator is pix2pix's (54.4 M parameters per branch)
    full = t2d.T2DConfig()
    assert full.depth == 8 and full.ngf == 64 and full.multiple == 256
    with pytest.raises(InputError, match="'norm' must be"):
        t2d.T2DConfig(norm="group")


def test_predict_pads_and_decodes(np_rng):
    net = t2d.build(t2d.T2DConfig.small(), seed=1)
    tex = np_rng.uniform(0, 1, (40, 56, 3)).astype(np.float32)
    low, high = t2d.predict(net, tex)
    assert low.shape == high.shape == (40, 56) and low.dtype == np.float32
    x = t2d.texture_to_tensor(np.pad(tex, ((0, 8), (0, 8), (0, 0)), mode="symmetric"))
    with torch.no_grad():
        e_lo, e_hi = net.eval()(x)
    np.testing.assert_allclose(high, e_hi[0, 0, :40, :56].numpy() / 64.0, rtol=1e-6)
    np.testing.assert_allclose(low, np.log(e_lo[0, 0, :40, :56].numpy() / (1 - e_lo[0, 0, :40, :56].numpy())),
                               atol=1e-4)
    net.train()
    t2d.predict(net, tex)
    assert net.training                      # predict restores the mode it found
    with pytest.raises(InputError, match="'texture' must be an \\(H, W, 3\\) image"):
        t2d.predict(net, tex[..., 0])


def test_flip_average_is_the_mean_with_the_mirrored_prediction(np_rng):
    net = t2d.build(t2d.T2DConfig.small(), seed=2)
    tex = np_rng.uniform(0, 1, (32, 48, 3)).astype(np.float32)
    plain, mirrored = t2d.predict(net, tex), t2d.predict(net, np.ascontiguousarray(tex[:, ::-1]))
    avg = t2d.predict(net, tex, flip_average=True)
    for a, p, m in zip(avg, plain, mirrored):
        assert a.shape == (32, 48) and a.dtype == np.float32
        np.testing.assert_allclose(a, 0.5 * (p + m[:, ::-1]), rtol=1e-5, atol=1e-7)
        assert np.abs(a - p).max() > 1e-4             # the mirrored pass does change the answer
    sym = np.concatenate([tex[:, :24], tex[:, :24][:, ::-1]], axis=1)
    for a in t2d.predict(net, sym, flip_average=True):   # a mirror-symmetric texture, a symmetric map
        np.testing.assert_allclose(a, a[:, ::-1], rtol=1e-5, atol=1e-7)
    low, high = t2d.predict(net, tex[:, :40], flip_average=True)   # padded widths keep their shape
    assert low.shape == high.shape == (32, 40) and np.isfinite(low).all()


def test_checkpoints_carry_their_config(tmp_path, np_rng):
    cfg = t2d.T2DConfig(depth=3, ngf=4, max_width=16, ndf=4, n_disc_layers=1)
    net = t2d.build(cfg, seed=2)
    path = tmp_path / "t2d.pt"
    t2d.save(net, path)
    back = t2d.load(path)
    assert back.cfg == cfg
    tex = np_rng.uniform(0, 1, (16, 16, 3)).astype(np.float32)
    for a, b in zip(t2d.predict(net, tex), t2d.predict(back, tex)):
        np.testing.assert_array_equal(a, b)
    assert t2d.load(path, config=cfg).cfg == cfg
    with pytest.raises(InputError, match="'config' must match the checkpoint's architecture.*ngf"):
        t2d.load(path, config=t2d.T2DConfig(depth=3, ngf=8, max_width=16, ndf=4, n_disc_layers=1))
    # an SR checkpoint is not a Texture2Disp one, and the other way round
    sp = tmp_path / "sr.pt"
    superres.save(superres.build(superres.SRConfig.small()), sp)
    with pytest.raises(InputError, match="must be a vhr.meso.Texture2Disp checkpoint, got 'vhr.meso.SuperRes'"):
        t2d.load(sp)
    with pytest.raises(InputError, match="must be a vhr.meso.SuperRes checkpoint"):
        superres.load(path)
    # a state of another architecture under a Texture2Disp header
    bad = tmp_path / "bad.pt"
    other = t2d.build(t2d.T2DConfig(depth=3, ngf=8, max_width=16, ndf=4, n_disc_layers=1))
    torch.save({"kind": t2d.KIND, "config": {**cfg.__dict__}, "state": other.state_dict()}, bad)
    with pytest.raises(InputError, match="'state' must fit the network's architecture"):
        t2d.load(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="'path' must be a vhr checkpoint"):
        t2d.load(junk)
    with pytest.raises(InputError, match="'path' must be an existing checkpoint file"):
        t2d.load(tmp_path / "missing.pt")


def test_missing_torch_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(ImportError, match=r"vhr\[torch\]"):
        t2d._torch()
    # without torch every meso module still imports; building a network names the extra
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import vhr.meso, vhr.meso.separation, vhr.meso.quilting, vhr.meso.emboss, vhr.meso.darkdeep\n"
        "import vhr.meso.texture2disp as t, vhr.meso.superres as s, vhr.meso.train\n"
        "for f in (t.build, s.build):\n"
        "    try:\n"
        "        f()\n"
        "    except ImportError as e:\n"
        "        assert 'vhr[torch]' in str(e), e\n"
        "    else:\n"
        "        raise SystemExit('no ImportError')\n"
        "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_espcn_shapes_and_bicubic_start(np_rng):
    cfg = superres.SRConfig()
    net = superres.build(cfg)
    kinds = [type(m).__name__ for m in net.net]
    assert kinds == ["Conv2d", "Tanh", "Conv2d", "Tanh", "Conv2d", "PixelShuffle"]
    assert [m.kernel_size[0] for m in net.net if hasattr(m, "kernel_size")] == [5, 3, 3]
    assert net.net[4].out_channels == 16
    x = torch.from_numpy(np_rng.standard_normal((2, 1, 64, 64)).astype(np.float32))
    with torch.no_grad():
        y = net(x)
        bic = torch.nn.functional.interpolate(x, scale_factor=4, mode="bicubic", align_corners=False)
    assert y.shape == (2, 1, 256, 256)
    # residual ESPCN starts near the bicubic upsampling
    assert float((y - bic).abs().mean()) < 0.05 * float(bic.abs().mean())
    hr = np_rng.standard_normal((64, 64)).astype(np.float32)
    lr = superres.downsample(hr, 4)
    np.testing.assert_allclose(lr[1, 2], hr[4:8, 8:12].mean(), atol=1e-6)
    lo, hi = superres.sample_pairs(hr, 3, superres.SRConfig.small(), torch.Generator().manual_seed(0))
    assert lo.shape == (3, 1, 16, 16) and hi.shape == (3, 1, 64, 64)
    for k in range(3):   # each pair is a patch and its 4x counterpart
        np.testing.assert_allclose(superres.downsample(hi[k, 0].numpy()), lo[k, 0].numpy(), atol=1e-6)
    # the seed's sizes: 64x64 inputs, 256x256 targets
    lo, hi = superres.sample_pairs(np.zeros((512, 512), np.float32), 2, cfg, torch.Generator().manual_seed(0))
    assert lo.shape == (2, 1, 64, 64) and hi.shape == (2, 1, 256, 256)


def test_upscale_grid_and_quilting(np_rng):
    cfg = superres.SRConfig.small()
    net = superres.build(cfg, seed=3)
    lr = np_rng.standard_normal((40, 52)).astype(np.float32)
    up = superres.upscale(net, lr)
    assert up.image.shape == (160, 208) and up.n_patches == 3 * 4
    avg = superres.upscale(net, lr, stitch="average")
    # both stitchings agree away from the overlaps (one patch covers those texels)
    np.testing.assert_allclose(up.image[:48, :48], avg.image[:48, :48], atol=1e-6)
    # a "network" whose patches agree in the overlaps (nearest upsampling) stitches exactly
    class Nearest(torch.nn.Module):
        cfg = superres.SRConfig(widths=(1,), kernels=(1, 1), patch=16, overlap=4)

        def forward(self, x):
            return torch.nn.functional.interpolate(x, scale_factor=4, mode="nearest")

    exact = superres.upscale(Nearest(), lr)
    np.testing.assert_array_equal(exact.image, np.kron(lr, np.ones((4, 4), np.float32)))


def test_infer_sizes_and_sum(np_rng):
    tnet = t2d.build(t2d.T2DConfig(depth=3, ngf=4, max_width=16, ndf=4, n_disc_layers=1), seed=0)
    snet = superres.build(superres.SRConfig.small(), seed=0)
    tex = np_rng.uniform(0, 1, (32, 32, 3)).astype(np.float32)
    tm: dict = {}
    out = infer(tex, tnet, snet, timings=tm)
    assert set(out) == {"total", "medium", "high"}
    assert out["total"].shape == (128, 128)
    np.testing.assert_allclose(out["total"], out["medium"] + out["high"], atol=1e-6)
    assert set(tm) >= {"texture2disp", "sr_net", "quilting", "total"} and tm["total"] >= tm["quilting"]
    low, high = t2d.predict(tnet, tex)
    import cv2
    np.testing.assert_allclose(out["medium"], cv2.resize(low, (128, 128), interpolation=cv2.INTER_CUBIC), atol=1e-6)
    # the high band is the SR of the encoded D_H, decoded
    up = superres.upscale(snet, high * 64.0).image / 64.0
    np.testing.assert_allclose(out["high"], up, atol=1e-6)
    for size in (64, 256, 32):
        o = infer(tex, tnet, snet, out_size=size)
        assert o["total"].shape == (size, size)
    with pytest.raises(InputError, match="'out_size' must be a power of two"):
        infer(tex, tnet, snet, out_size=100)
    with pytest.raises(InputError, match="'texture' must be a square"):
        infer(tex[:, :24], tnet, snet)
