"""The reflectance-field U-Net of section 5.2.2."""

from __future__ import annotations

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
    with pytest.raises(InputError, match="divisible by 2\\^\\(depth-1\\) = 8"):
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
