"""The differentiable relighting renderer (eq. 5.3): Dr.Jit (dr.wrap) vs Torch vs finite differences."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.render_layer import RelightRenderer, relight_drjit, relight_torch  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _jacobian_fresh(fn, inputs, which):
    """Full Jacobian d out / d inputs[which] by reverse mode, one fresh forward per row.

    (dr.wrap consumes its AD graph on the first backward, so rows cannot share a forward.)
    """
    rows = []
    n_out = fn(*inputs).numel()
    for k in range(n_out):
        xs = [x.detach().clone().requires_grad_(True) for x in inputs]
        out = fn(*xs).reshape(-1)
        g, = torch.autograd.grad(out[k], xs[which])
        rows.append(g.reshape(-1))
    return torch.stack(rows)


def _jacobian_central(fn, inputs, which, eps=1e-6):
    """Full Jacobian by central differences of ``fn`` (float64)."""
    x0 = inputs[which].detach()
    cols = []
    for i in range(x0.numel()):
        d = torch.zeros_like(x0).reshape(-1)
        d[i] = eps
        d = d.reshape(x0.shape)
        xp = list(inputs)
        xm = list(inputs)
        xp[which] = x0 + d
        xm[which] = x0 - d
        cols.append(((fn(*xp) - fn(*xm)) / (2 * eps)).reshape(-1).detach())
    return torch.stack(cols, dim=1)


@pytest.mark.parametrize("wshape", ["per_channel", "scalar"])
def test_drjit_gradients_match_finite_differences_and_torch(wshape):
    g = torch.Generator().manual_seed(0)
    olat = torch.rand(1, 3, 3, 2, 2, dtype=torch.float64, generator=g)
    w = torch.rand((3, 3) if wshape == "per_channel" else (3,), dtype=torch.float64, generator=g)
    worst = 0.0
    for which in (0, 1):
        jd = _jacobian_fresh(relight_drjit, (olat, w), which)
        jfd = _jacobian_central(relight_drjit, (olat, w), which)
        jt = _jacobian_fresh(relight_torch, (olat, w), which)
        assert jd.abs().max() > 0.01          # the Jacobian is not trivially zero
        err = (jd - jfd).abs().max().item()
        worst = max(worst, err)
        assert err < 1e-8, (which, err)       # float64, eps 1e-6: truncation ~1e-12
        assert (jd - jt).abs().max().item() < 1e-12
    print(f"max |J_drjit - J_central| = {worst:.3e}")


def test_torch_reference_gradcheck():
    g = torch.Generator().manual_seed(1)
    olat = torch.rand(2, 4, 3, 3, 2, dtype=torch.float64, generator=g, requires_grad=True)
    w = torch.rand(4, 3, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(relight_torch, (olat, w), eps=1e-6, atol=1e-9)


def test_forward_and_vjp_agree_float32():
    g = torch.Generator().manual_seed(2)
    olat = torch.rand(2, 41, 3, 8, 8, generator=g)
    w = torch.rand(41, 3, generator=g) / 41.0
    cot = torch.rand(2, 3, 8, 8, generator=g)
    res = {}
    for name, fn in (("drjit", relight_drjit), ("torch", relight_torch)):
        o = olat.clone().requires_grad_(True)
        ww = w.clone().requires_grad_(True)
        y = fn(o, ww)
        go, gw = torch.autograd.grad(y, (o, ww), cot)
        res[name] = (y.detach(), go, gw)
    for name, a, b in zip(("relit", "d/d olat", "d/d weights"), res["drjit"], res["torch"]):
        # float32: 1e-6 relative to the magnitude (d/d weights sums 128 pixels, ~30)
        rel = (a - b).abs().max().item() / max(1.0, b.abs().max().item())
        assert rel < 1e-6, (name, rel)
    # against an independent float64 tensordot
    ref = torch.einsum("ck,bckhw->bkhw", w.double(), olat.double())
    assert (res["drjit"][0].double() - ref).abs().max().item() < 1e-6


def test_module_backends_and_errors():
    w = torch.linspace(0.0, 1.0, 5)
    olat = torch.rand(1, 5, 3, 4, 4, generator=torch.Generator().manual_seed(3))
    a = RelightRenderer(w, backend="drjit")(olat)
    b = RelightRenderer(w, backend="torch")(olat)
    assert a.shape == (1, 3, 4, 4)
    assert (a - b).abs().max().item() < 1e-6
    with pytest.raises(InputError, match="'backend'"):
        RelightRenderer(w, backend="numpy")
    with pytest.raises(InputError, match="'weights'"):
        RelightRenderer(w[:4])(olat)
    with pytest.raises(InputError, match="'olat'"):
        relight_drjit(olat[0], w)
