"""dr.wrap hand-over of a network's displacement (torch) to Dr.Jit: normal maps, gradients
checked against finite differences and against the torch version (seed 4.7's normal maps)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vhr.meso import emboss as em  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def backend():
    from vhr import backend as b

    return b.init()


def _disp(dtype=torch.float64, H=6, W=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (0.2 * torch.randn(H, W, generator=g, dtype=dtype)).requires_grad_(True)


def test_forward_matches_torch_and_numpy(backend):
    d = _disp()
    n_dr = em.normal_map_drjit(d, 0.25)
    n_t = em.normal_map_torch(d, 0.25)
    assert isinstance(n_dr, torch.Tensor) and n_dr.shape == (6, 7, 3) and n_dr.dtype == torch.float64
    assert float((n_dr - n_t).detach().abs().max()) < 1e-14
    np.testing.assert_allclose(n_t.detach().numpy(), em.normal_map(d.detach().numpy(), 0.25, encoded=False),
                               atol=1e-6)


def test_gradients_match_torch_and_finite_differences(backend):
    d = _disp()
    w = torch.randn(6, 7, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    (em.normal_map_drjit(d, 0.25) * w).sum().backward()
    g_dr = d.grad.clone()
    d.grad = None
    (em.normal_map_torch(d, 0.25) * w).sum().backward()
    g_t = d.grad.clone()
    assert float(g_dr.abs().max()) > 0.1
    assert float((g_dr - g_t).abs().max()) < 1e-12
    # central finite differences of the Dr.Jit forward, every texel
    x = d.detach()
    f = lambda z: float((em.normal_map_drjit(z, 0.25) * w).sum())  # noqa: E731
    eps = 1e-6
    fd = torch.zeros_like(x)
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            e = torch.zeros_like(x)
            e[i, j] = eps
            fd[i, j] = (f(x + e) - f(x - e)) / (2 * eps)
    err = float((fd - g_dr).abs().max() / g_dr.abs().max())
    assert err < 1e-7, err
    # torch's own check of the torch version
    assert torch.autograd.gradcheck(lambda z: em.normal_map_torch(z, 0.5), (_disp(H=4, W=5, seed=2),),
                                    eps=1e-6, atol=1e-8)


def test_float32_network_output(backend):
    net = torch.nn.Conv2d(1, 1, 3, padding=1)
    x = torch.rand(1, 1, 8, 8)
    d = net(x)[0, 0]
    w = torch.rand(8, 8, 3)
    (em.normal_map_drjit(d, 0.5) * w).sum().backward()
    g_dr = net.weight.grad.clone()
    net.zero_grad()
    (em.normal_map_torch(net(x)[0, 0], 0.5) * w).sum().backward()
    assert torch.allclose(g_dr, net.weight.grad, rtol=1e-5, atol=1e-6)
    assert float(g_dr.abs().max()) > 0
