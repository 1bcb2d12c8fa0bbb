"""Losses of section 5.2.3 (eq. 5.2, 5.4, 5.5) with the frozen ImageNet feature network."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.losses import (  # noqa: E402
    EfficientNetFeatures,
    RelightLoss,
    VGG16Features,
    efficientnet_lite0_weights_path,
)
from vhr.relight.render_layer import RelightRenderer, relight_torch  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def extractor():
    return EfficientNetFeatures()


def _scene(c=6, h=32, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    gt = torch.rand(2, c, 3, h, w, generator=g)
    weights = torch.rand(c, 3, generator=g) / c
    mask = torch.zeros(2, h, w)
    mask[:, h // 5:-(h // 5), w // 4:-(w // 4)] = 1.0
    image = relight_torch(gt, weights)
    return gt, weights, mask, image, g


def test_extractor_uses_the_packaged_imagenet_weights(extractor):
    state = torch.load(efficientnet_lite0_weights_path(), weights_only=True)
    assert torch.equal(extractor.stem[0].weight, state["_conv_stem.weight"])
    assert torch.equal(extractor.blocks[4]._project_conv.weight,
                       state["_blocks.4._project_conv.weight"])
    assert all(not p.requires_grad for p in extractor.parameters())
    extractor.train()                      # a parent's .train() must not unfreeze BN
    assert not extractor.training
    feats = extractor(torch.rand(1, 3, 32, 32))
    assert [f.shape[1] for f in feats] == [16, 24, 40, 80]
    assert [f.shape[-1] for f in feats] == [16, 8, 4, 2]


def test_loss_zero_at_truth_and_masked(extractor):
    gt, weights, mask, image, g = _scene()
    loss = RelightLoss(RelightRenderer(weights, backend="torch"), extractor)
    t = loss(gt, image, mask, gt)
    assert t.total.item() == 0.0
    pred = gt.clone()
    pred[:, :, :, mask[0] == 0] = torch.rand(pred[:, :, :, mask[0] == 0].shape, generator=g)
    img2 = image.clone()
    img2[:, :, mask[0] == 0] = 5.0
    # background changes: the masked images are identical, so the loss is exactly 0
    assert loss(pred, img2, mask, gt).total.item() == 0.0
    pred[:, 0, :, 16, 16] += 0.3           # foreground change: seen by both terms
    t = loss(pred, image, mask, gt)
    assert t.rec.item() > 0 and t.render.item() > 0
    assert abs(t.total.item() - (t.rec.item() + t.render.item())) < 1e-6
    # video epochs: rendering loss only
    v = loss(pred, image, mask)
    assert v.rec is None and v.total.item() == pytest.approx(t.render.item())


def test_loss_gradient_matches_central_differences(extractor):
    """float64 loss (features + L1, Dr.Jit renderer) vs central differences along a direction."""
    ext = EfficientNetFeatures(layers=(0, 2)).double()
    gt, weights, mask, image, g = _scene(c=3, h=16, w=16, seed=4)
    gt, weights, mask, image = gt.double(), weights.double(), mask.double(), image.double()
    pred = (gt + 0.1 * torch.rand(gt.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    loss = RelightLoss(RelightRenderer(weights.float(), backend="drjit"), ext,
                       lambda_rec=0.7, lambda_render=1.3)
    loss.renderer.weights = weights        # float64 buffer for the check
    x = pred.clone().requires_grad_(True)
    loss(x, image, mask, gt).total.backward()
    d = torch.randn(gt.shape, generator=g, dtype=torch.float64) * mask[:, None, None]
    eps = 1e-5
    with torch.no_grad():
        fd = (loss(pred + eps * d, image, mask, gt).total
              - loss(pred - eps * d, image, mask, gt).total) / (2 * eps)
    an = (x.grad * d).sum()
    assert abs(fd.item()) > 1e-3
    rel = abs(fd.item() - an.item()) / abs(fd.item())
    print(f"loss directional derivative: central {fd.item():.8e} autograd {an.item():.8e} rel {rel:.2e}")
    assert rel < 1e-7, (fd.item(), an.item(), rel)    # measured 1.4e-11


def test_vgg16_from_a_weights_file(tmp_path):
    feats = VGG16Features.__new__(VGG16Features)   # build the layout to save random weights
    torch.nn.Module.__init__(feats)
    mods, c = [], 3
    for v in (64, 64, "M", 128, 128, "M", 256, 256, 256):
        if v == "M":
            mods.append(torch.nn.MaxPool2d(2))
        else:
            mods += [torch.nn.Conv2d(c, v, 3, padding=1), torch.nn.ReLU()]
            c = v
    seq = torch.nn.Sequential(*mods)
    torch.save({f"features.{k}": v for k, v in seq.state_dict().items()}, tmp_path / "vgg.pth")
    vgg = VGG16Features(tmp_path / "vgg.pth", layers=("relu1_2", "relu2_2", "relu3_3"))
    out = vgg(torch.rand(1, 3, 16, 16))
    assert [o.shape[1] for o in out] == [64, 128, 256]
    assert torch.equal(vgg.features[0].weight, seq[0].weight)
    with pytest.raises(InputError, match="missing"):
        VGG16Features(tmp_path / "vgg.pth", layers=("relu4_3",))
    with pytest.raises(InputError, match="'weights_path'"):
        VGG16Features(tmp_path / "none.pth")


def test_relighting_term_is_the_relit_images_l1():
    """The relighting term (off by default): the masked L1 of pred and gt relit under each
    training lighting, mean over lightings and batch; zero at the truth; (L, C) weights are
    grey; refused without lightings."""
    gt, weights, mask, image, g = _scene()
    lw = torch.rand(3, gt.shape[1], 3, generator=g)
    base = RelightLoss(RelightRenderer(weights, backend="torch"), False)
    loss = RelightLoss(RelightRenderer(weights, backend="torch"), False, lambda_relit=2.0, relit_weights=lw)
    assert loss(gt, image, mask, gt).total.item() == 0.0
    pred = gt + 0.05 * torch.rand(gt.shape, generator=g)
    t, t0 = loss(pred, image, mask, gt), base(pred, image, mask, gt)
    m = mask[:, None]
    want = torch.stack([((relight_torch(pred, w) - relight_torch(gt, w)).abs() * m).sum((1, 2, 3))
                        / (3 * m.sum((1, 2, 3))) for w in lw]).mean()
    assert t.rec.item() == pytest.approx(t0.rec.item()) and t.render.item() == pytest.approx(t0.render.item())
    assert t.total.item() == pytest.approx(t0.total.item() + 2.0 * want.item(), rel=1e-5)
    grey = RelightLoss(RelightRenderer(weights, backend="torch"), False, lambda_relit=1.0,
                       relit_weights=lw[:, :, 0])
    assert torch.equal(grey.relit_weights, lw[:, :, :1].expand(-1, -1, 3))
    with pytest.raises(InputError, match="relit_weights"):
        RelightLoss(RelightRenderer(weights, backend="torch"), False, lambda_relit=1.0)
    with pytest.raises(InputError, match="relit_weights"):
        RelightLoss(RelightRenderer(weights, backend="torch"), False, lambda_relit=1.0,
                    relit_weights=torch.rand(2, 5, 3))(pred, image, mask, gt)
