"""The reflectance-field U-Net of section 5.2.2."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.unet import BlurPool2d, UNet, UNetConfig, load_unet, save_unet  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    torch.manual_seed(0)


def test_shapes_and_blocks_depth5():
    cfg = UNetConfig(depth=5, base_width=4, max_width=16, out_conditions=41)
    net = UNet(cfg)
    assert cfg.widths == (4, 8, 16, 16, 16) and cfg.multiple == 16
    # first block: 7x7, no batch norm; the others 3x3 + BN + leaky ReLU + blur pool
    first = net.encoder[0]
    assert first[0].kernel_size == (7, 7)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in first.modules())
    for blk in net.encoder[1:]:
        kinds = [type(m) for m in blk]
        assert kinds == [torch.nn.Conv2d, torch.nn.BatchNorm2d, torch.nn.LeakyReLU, BlurPool2d]
        assert blk[0].kernel_size == (3, 3)
    assert len(net.encoder) == 5 and len(net.decoder) + 1 == 5
    x = torch.rand(2, 3, 32, 48)
    y = net(x)
    assert y.shape == (2, 41, 3, 32, 48)
    assert float(y.detach().min()) > 0.0 and float(y.detach().max()) < 1.0    # sigmoid output
    # gradients reach the first layer through every skip
    y.mean().backward()
    assert net.encoder[0][0].weight.grad.abs().sum() > 0


def test_seed_depth_reaches_1x1_at_512():
    cfg = UNetConfig()                      # depth 10 as in the seed
    assert cfg.depth == 10 and 512 // cfg.multiple == 1


def test_input_size_must_match_depth():
    net = UNet(UNetConfig(depth=4, base_width=2, max_width=4, out_conditions=2))
    with pytest.raises(InputError, match="divisible by output_stride \\* 2\\^\\(depth-1\\) = 8"):
        net(torch.rand(1, 3, 20, 16))
    with pytest.raises(InputError, match="'x'"):
        net(torch.rand(1, 4, 16, 16))
    with pytest.raises(InputError, match="'depth'"):
        UNetConfig(depth=0)


def test_blur_pool_is_antialiased():
    """A Nyquist checkerboard: naive stride-2 subsampling aliases it to a constant 1 (or 0),
    the binomial blur pool removes it (output 0.5 everywhere in the interior)."""
    x = (torch.arange(8)[:, None] + torch.arange(8)[None, :]) % 2
    x = x.float()[None, None]
    y = BlurPool2d(1)(x)
    assert y.shape == (1, 1, 4, 4)
    assert torch.allclose(y[..., 1:, 1:], torch.full((3, 3), 0.5), atol=1e-6)
    assert x[..., ::2, ::2].std() == 0 and x[..., ::2, ::2].mean() in (0.0, 1.0)


def test_checkpoint_roundtrip_and_architecture_mismatch(tmp_path):
    cfg = UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=5)
    net = UNet(cfg).eval()
    path = tmp_path / "net.pt"
    save_unet(net, path)
    back = load_unet(path).eval()
    assert back.config == cfg
    x = torch.rand(1, 3, 8, 8)
    assert torch.equal(net(x), back(x))
    with pytest.raises(InputError, match="base_width"):
        load_unet(path, UNetConfig(depth=3, base_width=8, max_width=8, out_conditions=5))
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="vhr U-Net checkpoint"):
        load_unet(tmp_path / "other.pt")
    with pytest.raises(InputError, match="'path'"):
        load_unet(tmp_path / "missing.pt")


def test_ratio_head_multiplies_the_input():
    cfg = UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=5, output="ratio", ratio_max=3.0)
    net = UNet(cfg).eval()
    x = torch.rand(2, 3, 16, 16)
    with torch.no_grad():
        y = net(x)
    assert y.shape == (2, 5, 3, 16, 16)
    q = y / x[:, None]
    assert float(q.min()) > 0 and float(q.max()) < 3.0
    # OLAT = ratio_max * sigmoid * frame: a black input pixel is black in every condition
    x0 = x.clone()
    x0[..., 5, 5] = 0
    assert torch.all(net(x0)[..., 5, 5] == 0)


def test_ratio_head_config_errors():
    with pytest.raises(InputError, match="output"):
        UNetConfig(output="bogus")
    with pytest.raises(InputError, match="ratio_max"):
        UNetConfig(output="ratio", ratio_max=0.0)
    with pytest.raises(InputError, match="in_conditions"):
        UNetConfig(output="ratio", in_conditions=2)
    with pytest.raises(InputError, match="head_kernel"):
        UNetConfig(head_kernel=2)


def test_head_kernel_one_is_cheaper_and_loads_back(tmp_path):
    a, b = UNet(UNetConfig(depth=3, base_width=4, max_width=8)), UNet(UNetConfig(depth=3, base_width=4,
                                                                                  max_width=8, head_kernel=1))
    assert b.head.weight.shape[-1] == 1 and a.head.weight.shape[-1] == 3
    save_unet(b, tmp_path / "b.pt")
    assert load_unet(tmp_path / "b.pt").config.head_kernel == 1
    with pytest.raises(InputError, match="head_kernel"):
        load_unet(tmp_path / "b.pt", config=a.config)


@pytest.mark.parametrize("output,stride", [("olat", 1), ("ratio", 1), ("ratio", 2), ("ratio", 4)])
def test_relit_and_inference_copy_equal_the_network(output, stride):
    """UNet.relit is the weighted sum of forward's OLAT set (shared and per-image weights; at an
    output stride > 1 the sum is upsampled once instead of every map), and inference_copy
    (batch norm folded, channels-last) computes the same function."""
    from vhr.relight.unet import inference_copy

    torch.manual_seed(1)
    net = UNet(UNetConfig(depth=3, base_width=4, max_width=8, output=output, ratio_max=1.5, output_stride=stride))
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.3, 0.3)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    x = torch.rand(2, 3, 16, 48)
    w = torch.rand(2, 41, 3)
    fast = inference_copy(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    assert all(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules() if "BatchNorm" in type(m).__name__)
    with torch.inference_mode():
        olat = net(x)
        ref = torch.einsum("bik,bikhw->bkhw", w, olat)
        torch.testing.assert_close(net.relit(x, w), ref, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(net.relit(x, w[0]), torch.einsum("ik,bikhw->bkhw", w[0], olat), rtol=1e-5,
                                   atol=1e-6)
        xc = x.contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(fast(xc), olat, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(fast.relit(xc, w), ref, rtol=1e-5, atol=1e-6)
    with pytest.raises(InputError, match="weights"):
        net.relit(x, torch.rand(40, 3))


def test_relighter_relit_frames_equals_predict_then_sum():
    from vhr.relight.infer import Relighter

    torch.manual_seed(2)
    rl = Relighter(UNet(UNetConfig(depth=3, base_width=4, max_width=8, output="ratio")).eval(), None)
    rng = np.random.default_rng(0)
    f = rng.uniform(0, 1, (3, 16, 16, 3)).astype(np.float32)
    m = (rng.uniform(size=(3, 16, 16)) > 0.3).astype(np.float32)
    w = rng.uniform(0, 0.05, (3, 41, 3)).astype(np.float32)
    ref = np.einsum("tck,tchwk->thwk", w, rl.predict(f, m, batch=2))
    np.testing.assert_allclose(rl.relit_frames(f, m, w), ref, rtol=1e-5, atol=1e-7)
    out16 = rl.relit_frames(f, m, w, bf16=True)
    assert out16.dtype == np.float32
    np.testing.assert_allclose(out16, ref, rtol=0, atol=3e-2 * np.abs(ref).max())


def test_relit_frames_onnx_backend_matches_torch(monkeypatch):
    """The ONNX Runtime backend (vhr[onnx]) computes what the torch path computes, at any batch size;
    without the extra the error names it."""
    import sys

    from vhr.relight.infer import Relighter

    torch.manual_seed(3)
    rl = Relighter(UNet(UNetConfig(depth=3, base_width=4, max_width=8, output="ratio", ratio_max=1.3)).eval(), None)
    rng = np.random.default_rng(1)
    f = rng.uniform(0, 1, (3, 16, 16, 3)).astype(np.float32)
    m = np.ones((3, 16, 16), np.float32)
    w = rng.uniform(0, 0.05, (3, 41, 3)).astype(np.float32)
    ref = rl.relit_frames(f, m, w)
    with pytest.raises(InputError, match="torch backend"):
        rl.relit_frames(f, m, w, bf16=True, backend="onnx")
    with monkeypatch.context() as mp:
        mp.setitem(sys.modules, "onnxruntime", None)
        with pytest.raises(InputError, match=r"pip install 'vhr\[onnx\]'"):
            rl.relit_frames(f, m, w, backend="onnx")
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    np.testing.assert_allclose(rl.relit_frames(f, m, w, backend="onnx"), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(rl.relit_frames(f[:1], m[:1], w[0], backend="onnx"), ref[:1], rtol=1e-5, atol=1e-6)


def test_output_stride_predicts_quotients_at_a_coarser_grid(tmp_path):
    """output_stride 2: the network runs on the frame folded into 12 channels at half
    resolution; the OLAT set has the frame's size, its quotient maps OLAT_i / frame are the
    bilinear upsampling of half-resolution maps, every input pixel reaches the network, and
    the setting is checked and saved with the weights."""
    torch.manual_seed(3)
    cfg = UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=5, output="ratio", ratio_max=2.0,
                     output_stride=2)
    net = UNet(cfg).eval()
    assert net.encoder[0][0].in_channels == 12 and cfg.multiple == 8
    x = torch.rand(1, 3, 16, 24)
    with torch.no_grad():
        y = net(x)
        q = y / x[:, None]                                               # (1, 5, 3, 16, 24) quotients
        coarse = torch.sigmoid(net.head(net._decode(x))) * 2.0          # (1, 15, 8, 12)
        up = torch.nn.functional.interpolate(coarse, size=(16, 24), mode="bilinear", align_corners=False)
        torch.testing.assert_close(q, up.reshape(1, 5, 3, 16, 24), rtol=1e-4, atol=1e-5)
        x1 = x.clone()
        x1[..., 3, 5] += 0.5                                             # an odd pixel: the fold keeps it
        assert not torch.allclose(net(x1)[..., 0, 0], y[..., 0, 0])
    with pytest.raises(InputError, match="divisible by output_stride"):
        net(torch.rand(1, 3, 16, 20))
    with pytest.raises(InputError, match="output_stride"):
        UNetConfig(output_stride=3, output="ratio")
    with pytest.raises(InputError, match="output_stride"):
        UNetConfig(output_stride=2, output="olat")
    save_unet(net, tmp_path / "s2.pt")
    assert load_unet(tmp_path / "s2.pt").config.output_stride == 2
    ckpt = torch.load(tmp_path / "s2.pt", weights_only=True)             # a checkpoint from before the field
    del ckpt["config"]["output_stride"]
    ckpt["config"]["output_stride"] = 1
    ckpt["state_dict"] = UNet(UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=5, output="ratio",
                                         ratio_max=2.0)).state_dict()
    legacy = {**ckpt, "config": {k: v for k, v in ckpt["config"].items() if k != "output_stride"}}
    torch.save(legacy, tmp_path / "old.pt")
    assert load_unet(tmp_path / "old.pt").config.output_stride == 1
